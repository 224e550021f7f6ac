"""What every discretizer shares: the scikit-learn transformer contract and plain-file state.

A discretizer maps (scaled) observations ``(n, obs_dim)`` to integer cell ids ``(n,)``
in ``[0, n_cells_)``. Each is a scikit-learn transformer: ``__init__`` stores parameters
only, parameters are validated declaratively (``_parameter_constraints``), ``fit``
returns ``self`` and sets learned attributes ending in ``_`` (``n_cells_``,
``cell_centers_``), ``transform`` starts with ``check_is_fitted``. So ``clone``,
``set_params`` and scikit-learn's estimator checks work on them.

State is saved without pickle: the parameters and scalar learned attributes as JSON,
the learned arrays as ``.npy`` members of an ``.npz`` written byte-for-byte
deterministically (fixed zip timestamps, sorted members), so the same fit gives the same
file and the same sha256.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from rehearsal_data.errors import InputError

__all__ = ["Discretizer", "read_npz", "write_npz"]

#: Zip member timestamp: the earliest a zip can hold, so files do not depend on the clock.
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as an uncompressed ``.npz`` that ``np.load`` reads, deterministically."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(
                buffer, np.ascontiguousarray(arrays[name]), allow_pickle=False
            )
            zf.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH), buffer.getvalue())


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Read what :func:`write_npz` wrote (never unpickles)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a readable array file ({exc})") from None


class Discretizer(TransformerMixin, BaseEstimator):
    """Base of the discretizers: observations ``(n, dim)`` → cell ids ``(n,)`` int64.

    Subclasses implement :meth:`fit` (calling :meth:`_validate_fit_input`) and
    :meth:`_assign` (the vectorized map from a validated float array to cell ids).
    """

    #: The name used in configs, manifests and on the command line.
    kind: ClassVar[str] = ""

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        # The output is integer cell ids, not a float array of the input's dtype.
        tags.transformer_tags.preserves_dtype = []
        return tags

    def _validate_fit_input(
        self, X: Any, sample_weight: Any = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Check ``X`` (finite, 2-D, non-empty) and return it as float64 with weights ``(n,)``."""
        X = validate_data(self, X, reset=True, dtype=np.float64, ensure_min_samples=1)
        if sample_weight is None:
            weights = np.ones(len(X))
        else:
            weights = np.asarray(sample_weight, dtype=np.float64).reshape(-1)
            if len(weights) != len(X) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
                raise InputError(
                    f"sample_weight must be {len(X)} finite non-negative numbers, got shape "
                    f"{np.shape(sample_weight)}"
                )
            if weights.sum() <= 0:
                raise InputError("sample_weight: all weights are zero; nothing to fit")
        return X, weights

    def transform(self, X: Any) -> np.ndarray:
        """Cell id of each observation.

        Args:
            X: (n, n_features_in_) observations, scaled like the fitting data.

        Returns:
            (n,) int64 cell ids in ``[0, n_cells_)``.
        """
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)
        return self._assign(X).astype(np.int64, copy=False)

    def assign(self, X: np.ndarray) -> np.ndarray:
        """:meth:`transform` without scikit-learn's input validation, for the simulator's
        per-step calls (which otherwise spend ~3/4 of a one-row call validating).

        Args:
            X: (n, n_features_in_) finite observations, scaled like the fitting data (the
                simulator's own arrays; anything from outside goes through
                :meth:`transform`).

        Returns:
            (n,) int64 cell ids, the same as :meth:`transform`'s.
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise InputError(
                f"{type(self).__name__}: expected an array of shape (n, {self.n_features_in_}), "
                f"got {X.shape}"
            )
        return self._assign_fast(X).astype(np.int64, copy=False)

    def _assign(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _assign_fast(self, X: np.ndarray) -> np.ndarray:
        """:meth:`_assign` for :meth:`assign`; a subclass may cache things here (unlike
        :meth:`transform`, which scikit-learn requires to leave the estimator unchanged)."""
        return self._assign(X)

    # --- plain-file state ------------------------------------------------------------

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The fitted state as (JSON-ready dict, arrays), for :meth:`from_state`.

        Learned attributes (names ending in ``_``) that are arrays go into the arrays;
        scalars, strings and lists go into the dict; a nested fitted discretizer is
        stored recursively under its attribute name.
        """
        check_is_fitted(self)
        scalars: dict[str, Any] = {}
        arrays: dict[str, np.ndarray] = {}
        nested: dict[str, Any] = {}
        for name, value in vars(self).items():
            if not name.endswith("_") or name.startswith("_"):
                continue
            if isinstance(value, Discretizer):
                sub_state, sub_arrays = value.get_state()
                nested[name] = sub_state
                arrays.update({f"{name}/{key}": arr for key, arr in sub_arrays.items()})
            elif isinstance(value, np.ndarray):
                arrays[name] = value
            elif isinstance(value, np.generic):
                scalars[name] = value.item()
            else:
                scalars[name] = value
        state = {"type": self.kind, "params": self.get_params(deep=False), "learned": scalars}
        if nested:
            state["nested"] = nested
        return state, arrays

    @classmethod
    def from_state(cls, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> Discretizer:
        """Rebuild a fitted discretizer from :meth:`get_state`'s output."""
        from rehearsal_data.sim.discretizers import DISCRETIZERS

        kind = state.get("type")
        if kind not in DISCRETIZERS:
            raise InputError(
                f"unknown discretizer type {kind!r}; expected one of {sorted(DISCRETIZERS)}"
            )
        try:
            obj = DISCRETIZERS[kind](**state["params"])
            for name, value in state.get("learned", {}).items():
                setattr(obj, name, value)
            for name, sub_state in state.get("nested", {}).items():
                prefix = f"{name}/"
                sub_arrays = {
                    k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)
                }
                setattr(obj, name, Discretizer.from_state(sub_state, sub_arrays))
            for name, value in arrays.items():
                if "/" not in name:
                    setattr(obj, name, value)
        except (KeyError, TypeError) as exc:
            raise InputError(f"malformed {kind} discretizer state: {exc}") from None
        check_is_fitted(obj)
        return obj

    def save(self, directory: str | Path, name: str = "discretizer") -> list[Path]:
        """Write ``<name>.json`` and ``<name>.npz`` into ``directory``; returns the two paths."""
        directory = Path(directory)
        state, arrays = self.get_state()
        json_path, npz_path = directory / f"{name}.json", directory / f"{name}.npz"
        json_path.write_text(json.dumps(state, indent=2, sort_keys=True) + "\n")
        write_npz(npz_path, arrays)
        return [json_path, npz_path]

    @staticmethod
    def load(directory: str | Path, name: str = "discretizer") -> Discretizer:
        """Read what :meth:`save` wrote."""
        directory = Path(directory)
        json_path = directory / f"{name}.json"
        try:
            state = json.loads(json_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{json_path}: not a readable discretizer file ({exc})") from None
        return Discretizer.from_state(state, read_npz(directory / f"{name}.npz"))
