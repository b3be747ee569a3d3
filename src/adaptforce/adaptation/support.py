"""The training support: where the training rows lie, so that the module can be served outside it.

:class:`TrainingSupport` holds the guard's two tables, the stiffness envelope per force and the
loop-gain floor per force error, measured on the training rows and stored in ``module.json``.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ArtifactError
from .checks import _check_array
from .dataset import Dataset

# The training support (see TrainingSupport): bins of force for the stiffness envelope, bins of
# the force error for the loop-gain floor, and the quantile that is the floor in each error bin.
_SUPPORT_FORCE_BINS = 64
_SUPPORT_ERROR_BINS = 48
_SUPPORT_FLOOR_QUANTILE = 0.01


def _interp_py(x: float, xs: list[float], ys: list[float]) -> float:
    """Piecewise-linear interpolation of (xs, ys) at x, held constant beyond the ends (pure Python)."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    j = bisect.bisect_right(xs, x) - 1
    u = (x - xs[j]) / (xs[j + 1] - xs[j])
    return ys[j] + u * (ys[j + 1] - ys[j])


def _bin_rows(values: NDArray[np.float64], n_bins: int) -> list[NDArray[np.intp]]:
    """Indices of ``values`` split into at most ``n_bins`` bins of (about) equal counts, in order."""
    order = np.argsort(values, kind="stable")
    return [b for b in np.array_split(order, min(n_bins, len(order))) if b.size]


@dataclass(frozen=True, eq=False)
class TrainingSupport:
    """Where the training rows lie, so that the module can be served safely outside it.

    A ReLU network extrapolates linearly, and leave-one-zone-out shows that this goes wrong for
    tissue stiffer than any trained zone (the paper's 3 → 6 → 3 → 1 net drives Kp to exactly 0
    there, and a zero gain away from the reference is a stall). Two tables, both measured on
    the training rows, let :meth:`AdaptationModule.predict_guarded` stay on what was learned:

    * **the stiffness envelope** ``[s_lo(f), s_hi(f)]``: the smallest and largest stiffness seen
      in training at force f (per force bin; between bin centres interpolated linearly). For
      exponential tissue every zone is one curve s = β·(f + a) in the (f, s) plane, so the
      marginal box of s is far wider than what was seen at a given force; this is the joint
      support of the two tissue features.
    * **the loop-gain floor** ``g_lo(|r − f|)`` [1/s]: per (log-spaced) bin of the force error,
      the 1st percentile of the value-iteration policies' loop gain ``Kp·s`` there (bins whose
      percentile is 0, i.e. at the equilibrium, are left out; ``g_lo(0) = 0``, linear between
      bin centres, held beyond the last one). In force terms the policy's dynamics are
      ``df/dt ≈ s·Kp·(r − f)``: the loop gain is what sets the response.

    Attributes
    ----------
    force_N, stiffness_min_N_m, stiffness_max_N_m : arrays (n_f,)
        Force bin centres [N] (increasing) and the stiffness envelope there [N/m].
    error_N, loop_gain_min_1_s : arrays (n_e,)
        Error bin centres |r − f| [N] (increasing, > 0) and the loop-gain floor [1/s] (> 0).
    floor_quantile : float
        The quantile of Kp·s taken as the floor in each error bin.
    """

    force_N: NDArray[np.float64]
    stiffness_min_N_m: NDArray[np.float64]
    stiffness_max_N_m: NDArray[np.float64]
    error_N: NDArray[np.float64]
    loop_gain_min_1_s: NDArray[np.float64]
    floor_quantile: float = _SUPPORT_FLOOR_QUANTILE

    def __post_init__(self) -> None:
        arrs = {}
        for name in ("force_N", "stiffness_min_N_m", "stiffness_max_N_m", "error_N", "loop_gain_min_1_s"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.ndim != 1 or not np.all(np.isfinite(a)):
                raise ArtifactError(f"support.{name} must be a 1-D array of finite numbers")
            arrs[name] = a
        nf, ne = arrs["force_N"].size, arrs["error_N"].size
        if nf < 1 or any(arrs[k].size != nf for k in ("stiffness_min_N_m", "stiffness_max_N_m")):
            raise ArtifactError("support: force_N and the stiffness envelope must be non-empty and equally long")
        if arrs["loop_gain_min_1_s"].size != ne:
            raise ArtifactError("support: error_N and loop_gain_min_1_s must be equally long")
        if np.any(np.diff(arrs["force_N"]) <= 0) or np.any(np.diff(arrs["error_N"]) <= 0):
            raise ArtifactError("support: force_N and error_N must be strictly increasing")
        s_lo, s_hi = arrs["stiffness_min_N_m"], arrs["stiffness_max_N_m"]
        if not (np.all(s_lo > 0) and np.all(s_lo <= s_hi)):
            raise ArtifactError("support: the stiffness envelope must satisfy 0 < min <= max")
        if ne and (arrs["error_N"][0] <= 0 or np.any(arrs["loop_gain_min_1_s"] <= 0)):
            raise ArtifactError("support: error_N and loop_gain_min_1_s must be > 0")
        set_ = object.__setattr__
        for name, a in arrs.items():
            set_(self, name, a)
        set_(self, "floor_quantile", float(self.floor_quantile))
        # Pure-Python copies for the control loop's scalar path.
        set_(self, "_f", arrs["force_N"].tolist())
        set_(self, "_slo", arrs["stiffness_min_N_m"].tolist())
        set_(self, "_shi", arrs["stiffness_max_N_m"].tolist())
        set_(self, "_e", [0.0, *arrs["error_N"].tolist()])
        set_(self, "_g", [0.0, *arrs["loop_gain_min_1_s"].tolist()])

    @classmethod
    def from_dataset(cls, dataset: Dataset, *, quantile: float = _SUPPORT_FLOOR_QUANTILE) -> TrainingSupport:
        """Measure the stiffness envelope and the loop-gain floor on the training rows."""
        _, f, s = dataset.features.T
        fc, lo, hi = [], [], []
        for idx in _bin_rows(f, _SUPPORT_FORCE_BINS):
            c = float(np.median(f[idx]))
            if fc and c <= fc[-1]:  # ties across a bin edge: merge into the previous bin
                lo[-1], hi[-1] = min(lo[-1], float(s[idx].min())), max(hi[-1], float(s[idx].max()))
                continue
            fc.append(c)
            lo.append(float(s[idx].min()))
            hi.append(float(s[idx].max()))
        err = np.abs(dataset.features[:, 0] - f)
        gain = dataset.kp * s
        moving = err > 0
        err, gain = err[moving], gain[moving]
        ec, gl = [], []
        if err.size:
            # Log-spaced error bins: the gain varies with the relative error near the reference,
            # and equal-count bins would lump all of it into one (most rows are far from r).
            edges = np.geomspace(max(float(np.quantile(err, 0.001)), 1e-9), float(err.max()) * (1 + 1e-12),
                                 _SUPPORT_ERROR_BINS + 1)
            which = np.clip(np.searchsorted(edges, err, side="right") - 1, 0, _SUPPORT_ERROR_BINS - 1)
            for k in range(_SUPPORT_ERROR_BINS):
                sel = which == k
                if not sel.any():
                    continue
                c = float(np.median(err[sel]))
                q = float(np.quantile(gain[sel], quantile))
                if q > 0 and c > 0 and (not ec or c > ec[-1]):
                    ec.append(c)
                    gl.append(q)
        lo_arr = np.maximum(np.asarray(lo), np.finfo(float).tiny)
        return cls(np.asarray(fc), lo_arr, np.maximum(np.asarray(hi), lo_arr), np.asarray(ec), np.asarray(gl),
                   quantile)

    @classmethod
    def from_box(cls, feature_min: NDArray[np.float64], feature_max: NDArray[np.float64]) -> TrainingSupport:
        """The support of a module stored without one (older ``module.json``): the marginal box
        of the stiffness at every force, and no loop-gain floor."""
        s_lo = max(float(feature_min[2]), np.finfo(float).tiny)
        s_hi = max(float(feature_max[2]), s_lo)
        return cls(np.array([float(feature_min[1])]), np.array([s_lo]), np.array([s_hi]),
                   np.zeros(0), np.zeros(0), 0.0)

    def stiffness_range(self, force_N: float) -> tuple[float, float]:
        """``(s_lo, s_hi)`` [N/m]: the stiffness seen in training at ``force_N``."""
        fs = self._f  # type: ignore[attr-defined]
        return _interp_py(force_N, fs, self._slo), _interp_py(force_N, fs, self._shi)  # type: ignore[attr-defined]

    def loop_gain_floor(self, error_N: float) -> float:
        """``g_lo(|error_N|)`` [1/s]: 0 only at zero error (0 everywhere without a floor table)."""
        e = abs(error_N)
        es = self._e  # type: ignore[attr-defined]
        if len(es) == 1 or e == 0.0:
            return 0.0
        return _interp_py(e, es, self._g)  # type: ignore[attr-defined]

    def to_json(self) -> dict[str, Any]:
        return {
            "description": (
                "stiffness envelope [stiffness_min_N_m, stiffness_max_N_m] seen in training at force_N "
                "(linear between points, held beyond); loop-gain floor loop_gain_min_1_s = the "
                "floor_quantile of Kp*stiffness of the training rows at force error error_N = |r - f| "
                "(0 at zero error, linear between points, held beyond)"
            ),
            "force_N": self.force_N.tolist(),
            "stiffness_min_N_m": self.stiffness_min_N_m.tolist(),
            "stiffness_max_N_m": self.stiffness_max_N_m.tolist(),
            "error_N": self.error_N.tolist(),
            "loop_gain_min_1_s": self.loop_gain_min_1_s.tolist(),
            "floor_quantile": self.floor_quantile,
        }

    @classmethod
    def from_json(cls, d: Any) -> TrainingSupport:
        if not isinstance(d, dict):
            raise ArtifactError("field 'support' must be a JSON object")
        arrays = {}
        for name in ("force_N", "stiffness_min_N_m", "stiffness_max_N_m", "error_N", "loop_gain_min_1_s"):
            v = d.get(name)
            if not isinstance(v, list):
                raise ArtifactError(f"support.{name} is missing or not a list")
            arrays[name] = _check_array(v, (len(v),), f"support.{name}")
        q = d.get("floor_quantile", _SUPPORT_FLOOR_QUANTILE)
        if isinstance(q, bool) or not isinstance(q, int | float) or not 0 <= q <= 1:
            raise ArtifactError(f"support.floor_quantile must be a number in [0, 1], got {q!r}")
        return cls(**arrays, floor_quantile=float(q))
