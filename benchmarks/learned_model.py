"""A learned model of the data: an MBPO-style ensemble of MLPs (torch).

What MBPO (Janner et al., 2019) uses as its model, at a small size: ``members`` MLPs, each
predicting a Gaussian over the reward and the change of the observation, ``(r, o' − o)``,
from ``(o, a)``, plus a termination logit. Inputs and targets are standardized on the
training split; each member trains on its own bootstrap of it with the Gaussian negative
log-likelihood (log-variance softly bounded, as MBPO does) plus the termination's binary
cross-entropy, and stops early on a held-out split (10 % of the transitions, shared by
the members): each member keeps its best epoch by held-out mean squared error, and
training stops when no member improved by 1 % for ``patience`` epochs.

The prediction is the mean over members of their means (reward, change), and the mean
of their termination probabilities above 0.5; for measuring errors against held-out
data the mean is the model's best guess. MBPO samples a member and its Gaussian
instead; ``predict(..., member=...)`` and ``EnsemblePredictor(member="random")`` take
one member's mean.

As the branched rollouts' model (:class:`EnsemblePredictor`, for
``benchmarks/rollout_sources.py --source ensemble``) the ensemble answers each step's
reward and change of the observation at the proposed action, from the artifact's scaled
observation and action; the nearest stored transition is still the step's row (its
provenance, uncertainty and stored termination), and with ``k >= 2`` the answer is
clipped to the range of the ``k`` nearest stored answers. It is fitted on each artifact
a run compiles, once, starting from the last fit's weights (:data:`WARM_EPOCHS`), as
MBPO retrains its model on the grown data.

``benchmarks/lookup_fidelity.py`` measures it against the lookups (``docs/benchmarks.md``,
"Lookups that interpolate"); ``rollout_sources.py`` in training. It is not a simulator
option: in training on Reacher-v5 it lost to the linear fit (``docs/benchmarks.md``,
"What the simulated half of the batch is worth").

Example::

    model = EnsembleModel.fit(obs, action, reward, next_obs, terminated, seed=0)
    reward, change, terminated = model.predict(obs, action)
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from rehearsal_data.sim.dynamics import SimDynamics
from rehearsal_data.sim.interpolate import Prediction, clip_to_neighbours, nearest_k
from rehearsal_data.sim.tables import SimTables

__all__ = [
    "FIRST_EPOCHS",
    "SIM_ENSEMBLE",
    "WARM_EPOCHS",
    "EnsembleModel",
    "EnsemblePredictor",
    "FitReport",
    "ensemble_dynamics",
]

#: The rollouts' ensemble: smaller than MBPO's 7 × (4 × 200),
#: so that a fit is a few seconds an epoch on one core at 20k transitions.
SIM_ENSEMBLE: dict[str, int] = {"members": 5, "hidden": 128, "layers": 3}
#: Epochs of the first fit of a process (early stopping usually ends it sooner).
FIRST_EPOCHS = 60
#: Epochs of a fit warm-started from the last one (a recompile's grown data).
WARM_EPOCHS = 8


class _EnsembleLinear(nn.Module):
    """``members`` independent linear layers applied as one batched matmul."""

    def __init__(self, members: int, n_in: int, n_out: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, n_in, n_out))
        self.bias = nn.Parameter(torch.zeros(members, 1, n_out))
        for w in self.weight:
            nn.init.trunc_normal_(w, std=1 / (2 * np.sqrt(n_in)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (members, batch, n_in)
        return torch.baddbmm(self.bias, x, self.weight)


class _Ensemble(nn.Module):
    def __init__(self, members: int, n_in: int, n_out: int, hidden: int, layers: int) -> None:
        super().__init__()
        sizes = [n_in] + [hidden] * layers
        self.hidden = nn.ModuleList(
            _EnsembleLinear(members, a, b) for a, b in itertools.pairwise(sizes)
        )
        # mean and log-variance of each target, and one termination logit
        self.head = _EnsembleLinear(members, hidden, 2 * n_out + 1)
        self.n_out = n_out
        self.max_logvar = nn.Parameter(torch.full((1, 1, n_out), 0.5))
        self.min_logvar = nn.Parameter(torch.full((1, 1, n_out), -10.0))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        for layer in self.hidden:
            x = nn.functional.silu(layer(x))
        out = self.head(x)
        mean, logvar = out[..., : self.n_out], out[..., self.n_out : 2 * self.n_out]
        # MBPO's soft bounds: the variance stays within learned limits, smoothly.
        logvar = self.max_logvar - nn.functional.softplus(self.max_logvar - logvar)
        logvar = self.min_logvar + nn.functional.softplus(logvar - self.min_logvar)
        return mean, logvar, out[..., -1]


@dataclass(frozen=True)
class FitReport:
    """How the fit went.

    Attributes:
        seconds: wall time of the fit.
        epochs: epochs run (the last improvement plus the patience).
        best_epochs: each member's kept epoch.
        holdout_mse: each member's held-out mean squared error (standardized targets).
        train_transitions, holdout_transitions: the split.
    """

    seconds: float
    epochs: int
    best_epochs: list[int]
    holdout_mse: list[float]
    train_transitions: int
    holdout_transitions: int


class EnsembleModel:
    """The fitted ensemble; build it with :meth:`fit`."""

    def __init__(
        self,
        net: _Ensemble,
        stats: dict[str, np.ndarray],
        report: FitReport,
        holdout: np.ndarray | None = None,
    ) -> None:
        self.net = net.eval()
        self.stats = stats
        self.report = report
        #: The rows of the fit's transitions held out of every member's training.
        self.holdout = np.zeros(0, dtype=np.int64) if holdout is None else holdout

    @classmethod
    def fit(
        cls,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        *,
        members: int = 5,
        hidden: int = 200,
        layers: int = 4,
        batch_size: int = 256,
        lr: float = 1e-3,
        weight_decay: float = 5e-5,
        holdout_share: float = 0.1,
        patience: int = 5,
        max_epochs: int = 200,
        seed: int = 0,
        init: EnsembleModel | None = None,
        obs_target: np.ndarray | None = None,
    ) -> EnsembleModel:
        """Fit on transitions.

        Args:
            obs: (n, obs_dim) float. action: (n, act_dim) float. reward: (n,).
            next_obs: (n, obs_dim). terminated: (n,) bool.
            members, hidden, layers: the ensemble's size (MBPO: 7 members of 4 × 200).
            batch_size, lr, weight_decay: Adam's.
            holdout_share: share of the transitions held out for early stopping.
            patience: epochs without a 1 % improvement of any member before stopping.
            max_epochs: an upper bound on epochs.
            seed: seeds the split, the bootstraps, the initialization and the batches.
            init: a fitted ensemble of the same shape to start from (its weights; the
                standardization is this data's own).
            obs_target: the raw observations the change ``next_obs - obs_target`` is
                measured from, when ``obs`` are scaled inputs (None: ``obs``).
        """
        start = time.perf_counter()
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        x = np.hstack([obs, action]).astype(np.float64)
        base = obs if obs_target is None else obs_target
        y = np.column_stack([reward, next_obs - base]).astype(np.float64)
        done = np.asarray(terminated, dtype=np.float64)
        order = rng.permutation(len(x))
        n_hold = max(1, int(holdout_share * len(x)))
        hold, train = order[:n_hold], order[n_hold:]
        stats = {
            "x_mean": x[train].mean(0),
            "x_std": _std(x[train]),
            "y_mean": y[train].mean(0),
            "y_std": _std(y[train]),
        }
        xs = torch.as_tensor((x - stats["x_mean"]) / stats["x_std"], dtype=torch.float32)
        ys = torch.as_tensor((y - stats["y_mean"]) / stats["y_std"], dtype=torch.float32)
        ds = torch.as_tensor(done, dtype=torch.float32)
        net = _Ensemble(members, x.shape[1], y.shape[1], hidden, layers)
        if init is not None:
            net.load_state_dict(init.net.state_dict())
        opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
        boot = torch.as_tensor(rng.choice(train, size=(members, len(train))))  # bootstraps
        hold_t = torch.as_tensor(hold)
        best = [float("inf")] * members
        best_epochs = [0] * members
        best_state: list[list[torch.Tensor] | None] = [None] * members
        since, epoch = 0, 0
        for epoch in range(1, max_epochs + 1):
            net.train()
            perm = boot[:, torch.randperm(len(train))]
            for lo in range(0, len(train), batch_size):
                idx = perm[:, lo : lo + batch_size]  # (members, batch)
                mean, logvar, logit = net(xs[idx])
                inv = torch.exp(-logvar)
                nll = (((mean - ys[idx]) ** 2) * inv + logvar).mean()
                bce = nn.functional.binary_cross_entropy_with_logits(logit, ds[idx])
                bounds = 0.01 * (net.max_logvar.sum() - net.min_logvar.sum())
                loss = nll + bce + bounds
                opt.zero_grad()
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                mean, _, _ = net(xs[hold_t].expand(members, -1, -1))
                mse = ((mean - ys[hold_t]) ** 2).mean(dim=(1, 2)).tolist()
            improved = False
            for m, value in enumerate(mse):
                if value < best[m] * 0.99:
                    improved = True
                if value < best[m]:
                    best[m], best_epochs[m] = value, epoch
                    best_state[m] = _member_state(net, m)
            since = 0 if improved else since + 1
            if since >= patience:
                break
        for m, state in enumerate(best_state):
            _load_member(net, m, state)
        report = FitReport(
            seconds=time.perf_counter() - start,
            epochs=epoch,
            best_epochs=best_epochs,
            holdout_mse=best,
            train_transitions=len(train),
            holdout_transitions=len(hold),
        )
        return cls(net, stats, report, holdout=hold)

    def predict(
        self, obs: np.ndarray, action: np.ndarray, member: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ensemble's prediction for a batch: the members' mean, or one member's.

        Args:
            obs: (n, obs_dim) float. action: (n, act_dim) float.
            member: (n,) int the member answering each query (MBPO's random member per
                step); None: the mean over members.

        Returns:
            reward (n,) float64, change (n, obs_dim) float64, terminated (n,) bool.
        """
        return self.combine(*self.member_answers(obs, action), member)

    def disagreement(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """:meth:`spread` of the members' answers for a batch (n,) float64."""
        return self.spread(self.member_answers(obs, action)[0])

    @staticmethod
    def spread(means: np.ndarray) -> np.ndarray:
        """How far the members' answers ``means`` (members, n, outputs) spread: the largest
        standard deviation across members over the predicted quantities, in standardized
        units (n,) (MOPO's and M2AC's signal of a query the data leave open)."""
        return means.std(0).max(axis=1)

    def member_answers(self, obs: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each member's standardized mean (members, n, 1 + obs_dim) and termination
        probability (members, n) for a batch."""
        s = self.stats
        x = (np.hstack([obs, action]) - s["x_mean"]) / s["x_std"]
        members = self.net.head.weight.shape[0]
        with torch.no_grad():
            xt = torch.as_tensor(x, dtype=torch.float32).expand(members, -1, -1)
            mean, _, logit = self.net(xt)
            return mean.numpy().astype(np.float64), torch.sigmoid(logit).numpy()

    def combine(
        self, means: np.ndarray, probs: np.ndarray, member: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`member_answers` as one answer per query (:meth:`predict`'s)."""
        if member is None:
            y, p = means.mean(0), probs.mean(0)
        else:
            pick = np.arange(means.shape[1])
            y, p = means[member, pick], probs[member, pick]
        y = y * self.stats["y_std"] + self.stats["y_mean"]
        return y[:, 0], y[:, 1:], p > 0.5

    def describe(self) -> dict[str, Any]:
        """Size and fit figures, as plain JSON types."""
        net = self.net
        first: Any = net.hidden[0]
        return {
            "members": int(net.head.weight.shape[0]),
            "layers": len(net.hidden),
            "hidden": int(first.weight.shape[2]),
            "parameters": int(sum(p.numel() for p in net.parameters())),
            **{k: v for k, v in self.report.__dict__.items()},
        }


def _std(x: np.ndarray) -> np.ndarray:
    std = x.std(0)
    return np.where(std > 1e-8, std, 1.0)


def _member_state(net: _Ensemble, m: int) -> list[torch.Tensor]:
    return [p[m].detach().clone() for p in _member_params(net)]


def _load_member(net: _Ensemble, m: int, state: list[torch.Tensor] | None) -> None:
    if state is None:
        return
    with torch.no_grad():
        for p, value in zip(_member_params(net), state, strict=True):
            p[m].copy_(value)


def _member_params(net: _Ensemble) -> list[torch.Tensor]:
    layers = [*net.hidden, net.head]
    return [t for layer in layers for t in (layer.weight, layer.bias)]


def _same_shape(model: EnsembleModel, n_in: int, n_out: int) -> bool:
    net = model.net
    first: Any = net.hidden[0]
    d = model.describe()
    return (
        int(first.weight.shape[1]) == n_in
        and net.n_out == n_out
        and all(d[k] == v for k, v in SIM_ENSEMBLE.items())
    )


#: The process's fits: by artifact id, and the last one (a warm start's weights).
_FITS: dict[str, EnsembleModel] = {}
_LAST: list[EnsembleModel] = []


class EnsemblePredictor:
    """The ensemble's reward and change at each proposed action, the nearest stored
    transition as the step's row (module docstring); ``SimDynamics``'s interpolator
    interface (``predict``).

    Args:
        tables: the artifact's tables (Box actions).
        lookup: the nearest row's neighbourhood, ``"joint"`` or ``"action"``.
        joint_obs_weight: the joint lookup's observation weight.
        k, bound: with ``k >= 2`` and ``bound="neighbours"``, each predicted quantity
            (the reward, each dimension of the change) is clipped to the range the ``k``
            nearest stored transitions answered, as ``combine="linear"``'s is: the model
            then never answers past what was seen near the query. Unbounded, rollouts
            that leave the data meet the network's extrapolation (on Reacher-v5 a run's
            simulated evaluation fell to -442 where the real return was -35, and the
            run with it).
        member: ``"mean"``, the members' mean answers every step; ``"random"``, one
            member drawn per step, as MBPO does: the rollouts then carry the ensemble's
            spread where the data leave the answer open.
        stop_quantile: with a share q in (0, 1), each prediction's
            :attr:`last_uncertainty` is the members' disagreement over its q-quantile on
            the fit's held-out transitions (1: as much as on the q-th held-out one), for
            ``max_uncertainty`` to end rollouts where the members disagree more than on
            real data they were not trained on (MOPO's and M2AC's signal).
        first_epochs, warm_epochs: epochs of a process's first fit and of a fit warm-
            started from the last one (early stopping may end either sooner).
        patience: epochs without a 1 % held-out improvement before a fit stops.
        seed: seeds a fit and the member draws.
    """

    def __init__(
        self,
        tables: SimTables,
        lookup: str = "joint",
        joint_obs_weight: float = 1.0,
        k: int = 1,
        bound: str = "neighbours",
        member: str = "mean",
        stop_quantile: float | None = None,
        first_epochs: int = FIRST_EPOCHS,
        warm_epochs: int = WARM_EPOCHS,
        patience: int = 5,
        seed: int = 0,
    ) -> None:
        if member not in ("mean", "random"):
            raise ValueError(f"member: expected 'mean' or 'random', got {member!r}")
        if stop_quantile is not None and not 0.0 < stop_quantile < 1.0:
            raise ValueError(f"stop_quantile: expected a share in (0, 1), got {stop_quantile!r}")
        self.tables = tables
        self.lookup = lookup
        self.joint_obs_weight = float(joint_obs_weight)
        self.k = int(k) if bound == "neighbours" else 1
        self.member = member
        self.model = self._fitted(tables, seed, first_epochs, warm_epochs, patience)
        self._rng = np.random.default_rng(seed)
        # What the neighbours answered: the reward, then each dimension of the change.
        self._targets = (
            np.column_stack([tables.reward, tables.next_obs - tables.obs]) if self.k > 1 else None
        )
        #: The disagreement that counts as 1 (None: no uncertainty is given).
        self.stop_scale: float | None = None
        if stop_quantile is not None:
            rows = self.model.holdout
            spread = self.model.disagreement(tables.scaled_obs[rows], tables.scaled_action[rows])
            self.stop_scale = max(float(np.quantile(spread, stop_quantile)), 1e-12)
        #: The last prediction's uncertainty (n,), with ``stop_quantile``.
        self.last_uncertainty: np.ndarray | None = None

    @staticmethod
    def _fitted(
        t: SimTables, seed: int, first_epochs: int, warm_epochs: int, patience: int
    ) -> EnsembleModel:
        key = t.artifact_id
        if key in _FITS:
            return _FITS[key]
        n_in, n_out = t.obs_dim + t.act_dim, t.obs_dim + 1
        warm = next((m for m in _LAST if _same_shape(m, n_in, n_out)), None)
        model = EnsembleModel.fit(
            t.scaled_obs,
            t.scaled_action,
            t.reward,
            t.next_obs,
            t.terminated,
            **SIM_ENSEMBLE,
            max_epochs=warm_epochs if warm is not None else first_epochs,
            patience=patience,
            seed=seed,
            init=warm,
            obs_target=t.obs,
        )
        _FITS.clear()  # one artifact at a time: a run's recompiles replace each other
        _FITS[key] = model
        _LAST[:] = [model]
        return model

    def predict(
        self, cells: np.ndarray, scaled_obs: np.ndarray, scaled_actions: np.ndarray
    ) -> Prediction:
        """The ensemble's answer for each query, and its nearest stored row.

        Args:
            cells: (n,) int64 the queries' cells, each holding stored transitions.
            scaled_obs: (n, obs_dim) float64 scaled observations.
            scaled_actions: (n, act_dim) float64 scaled proposed actions.
        """
        t = self.tables
        found = nearest_k(
            t, self.lookup, cells, scaled_obs, scaled_actions, self.k, self.joint_obs_weight
        )
        rows = found[:, 0].astype(np.int64)
        distance = np.linalg.norm(t.rows("scaled_action", rows) - scaled_actions, axis=1)
        n = len(rows)
        member = None
        if self.member == "random":
            member = self._rng.integers(0, self.model.net.head.weight.shape[0], size=n)
        means, probs = self.model.member_answers(scaled_obs, scaled_actions)
        reward, change, _ = self.model.combine(means, probs, member)
        if self.stop_scale is not None:
            self.last_uncertainty = self.model.spread(means) / self.stop_scale
        if self._targets is not None:
            valid = found >= 0
            targets = self._targets[np.where(valid, found, found[:, :1])]
            answer = clip_to_neighbours(np.column_stack([reward, change]), targets, valid)
            reward, change = answer[:, 0], answer[:, 1:]
        return Prediction(
            rows=rows,
            action_distance=distance,
            reward=reward,
            change=change,
            terminated=t.terminated[rows].astype(bool),
            fitted=np.ones(n, dtype=bool),
            neighbours=np.ones(n, dtype=np.int64),
        )


def ensemble_dynamics(
    tables: SimTables, options: Any, k: int | None = None, **predictor: Any
) -> SimDynamics:
    """A simulator over ``tables`` with the run's ``options`` (a ``SimEnvConfig``), the
    ensemble answering its steps (:class:`EnsemblePredictor` in the options' lookup,
    joint weight, ``k`` unless given, and bound; ``predictor`` its other arguments). The
    predictor is the result's ``interpolator``."""
    dynamics = SimDynamics(tables, options)
    dynamics.interpolator = EnsemblePredictor(  # type: ignore[assignment]
        tables, options.lookup, options.joint_obs_weight, options.k if k is None else k,
        options.linear_bound, **predictor,
    )  # fmt: skip
    return dynamics
