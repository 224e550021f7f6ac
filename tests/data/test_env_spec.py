"""The one env resolver: every spec form builds the env; every mistake is one line."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest

from rehearsal_data.data.env_spec import EnvMaker, episode_limit, make_env, resolve_env
from rehearsal_data.errors import InputError, RehearsalError
from tests import own_envs


@pytest.mark.parametrize(
    ("spec", "kind"),
    [
        ("Pendulum-v1", "registered"),
        ("tests.own_envs:Drift-v0", "registered"),
        ("tests.own_envs:Drift", "class"),
        ("tests.own_envs:make_drift", "factory"),
    ],
)
def test_every_form_builds_an_env_that_steps(spec: str, kind: str) -> None:
    maker = resolve_env(spec)
    assert maker.kind == kind and maker.label == spec
    env = maker.make()
    try:
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        env.step(env.action_space.sample())
    finally:
        env.close()


def test_the_three_forms_of_the_own_env_are_the_same_env() -> None:
    firsts = []
    for spec in ("tests.own_envs:Drift-v0", "tests.own_envs:Drift", "tests.own_envs:make_drift"):
        env = make_env(spec)
        firsts.append(env.reset(seed=3)[0])
        assert isinstance(env.unwrapped, own_envs.Drift)
        env.close()
    np.testing.assert_array_equal(firsts[0], firsts[1])
    np.testing.assert_array_equal(firsts[1], firsts[2])


def test_resolving_builds_nothing_and_each_make_builds_one() -> None:
    before = own_envs.Drift.made
    maker = resolve_env("tests.own_envs:Drift")
    assert own_envs.Drift.made == before
    a, b = maker.make(), maker()
    assert own_envs.Drift.made == before + 2 and a is not b


def test_a_factory_object_is_taken_as_it_is() -> None:
    maker = resolve_env(own_envs.make_drift)
    assert maker.kind == "factory" and maker.label == "tests.own_envs:make_drift"
    assert isinstance(maker.make(), own_envs.Drift)
    assert resolve_env(own_envs.Drift).kind == "class"


def test_episode_limit_is_the_registered_one_and_builds_no_env() -> None:
    assert episode_limit("Pendulum-v1") == gym.spec("Pendulum-v1").max_episode_steps
    assert episode_limit("tests.own_envs:Drift-v0") == own_envs.EPISODE
    before = own_envs.Drift.made
    # The class is the entry point of Drift-v0: it has that id's limit.
    assert episode_limit("tests.own_envs:Drift") == own_envs.EPISODE
    assert own_envs.Drift.made == before
    # A factory registered under no id has none: its env ends its own episodes.
    assert episode_limit("tests.own_envs:make_drift") is None
    assert episode_limit("no_such_module_here:Env") is None  # made on another machine
    assert episode_limit(None) is None


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("NoSuchEnv-v0", "--env NoSuchEnv-v0: unknown or unavailable env id (NameNotFound"),
        (
            "no_such_module_here:Env",
            "--env no_such_module_here:Env: cannot import module 'no_such_module_here' "
            "(ModuleNotFoundError: No module named 'no_such_module_here')",
        ),
        (
            "tests.own_envs:Nope",
            "--env tests.own_envs:Nope: module 'tests.own_envs' has no attribute 'Nope' and "
            "registers no env id 'Nope'",
        ),
        (
            "tests.own_envs:NotAnEnv",
            "--env tests.own_envs:NotAnEnv: NotAnEnv is a class but not a gymnasium.Env subclass",
        ),
        (
            "tests.own_envs:SETTINGS",
            "--env tests.own_envs:SETTINGS: a dict, neither a gymnasium.Env class nor a factory",
        ),
        (
            "tests.own_envs:INSTANCE",
            "--env tests.own_envs:INSTANCE: an env instance, not a class or factory",
        ),
        (
            "tests.own_envs:NeedsPort",
            "--env tests.own_envs:NeedsPort: its constructor needs port; rehearsal calls it "
            "with no arguments",
        ),
        ("tests.own_envs:", "--env tests.own_envs:: expected module:NAME (both parts)"),
        ("  ", "--env '  ': no env given; expected a registered Gymnasium id"),
    ],
)
def test_a_spec_that_names_no_usable_env_is_bad_input(spec: str, message: str) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        resolve_env(spec)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (
            "tests.own_envs:make_nothing",
            "gym:tests.own_envs:make_nothing: the factory returned a str, not a gymnasium.Env",
        ),
        (
            "tests.own_envs:DictObs",
            "gym:tests.own_envs:DictObs: rehearsal needs a Box observation space, got Dict",
        ),
    ],
)
def test_what_the_env_turns_out_to_be_is_checked_when_made(spec: str, message: str) -> None:
    maker = resolve_env(spec, flag="gym:")
    with pytest.raises(InputError, match=re.escape(message)):
        maker.make()


def test_a_constructor_that_raises_is_a_failure_at_run_time() -> None:
    maker = resolve_env("tests.own_envs:Busy")
    with pytest.raises(
        RehearsalError,
        match=re.escape(
            "--env tests.own_envs:Busy: making the env failed (OSError: the serial port is busy)"
        ),
    ) as caught:
        maker.make()
    assert not isinstance(caught.value, InputError)


def test_a_maker_is_a_plain_frozen_value() -> None:
    maker = resolve_env("Pendulum-v1")
    assert maker == EnvMaker("Pendulum-v1", "registered", "Pendulum-v1", "--env ")
    assert maker.registered_id == "Pendulum-v1"
    assert resolve_env("tests.own_envs:Drift").registered_id is None
