"""The exponential tissue model (paper eq. 3) and its fit to indentation data.

``f(x) = a·exp(−b·x) + c`` with x the indentation depth [m] and f the contact force [N].
For tissue that stiffens with depth, b < 0 and a > 0 (the paper's sign convention), and
a + c ≈ 0 so that f(0) ≈ 0.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import OptimizeWarning, curve_fit

from .artifacts import read_json, write_json
from .config import DEFAULT_LAW_DEPTH_M, MAX_TISSUE_FORCE_N, check_case_collisions, force_law_problem
from .errors import ArtifactError, InputError
from .names import check_zone_name, quote


@dataclass(frozen=True)
class TissueModel:
    """``f(x) = a·exp(−b·x) + c``.

    Parameters
    ----------
    a : float
        Amplitude [N].
    b : float
        Rate [1/m]; negative for tissue that stiffens with depth.
    c : float
        Offset [N].
    """

    a: float
    b: float
    c: float

    def force(self, x: ArrayLike) -> NDArray[np.float64]:
        """Force [N] at depth ``x`` [m] (any shape)."""
        x = np.asarray(x, dtype=float)
        return self.a * np.exp(-self.b * x) + self.c

    def stiffness(self, x: ArrayLike) -> NDArray[np.float64]:
        """Tangent stiffness df/dx [N/m] at depth ``x`` [m] (any shape)."""
        x = np.asarray(x, dtype=float)
        return -self.a * self.b * np.exp(-self.b * x)

    def stiffness_at_force(self, f: ArrayLike) -> NDArray[np.float64]:
        """Tangent stiffness [N/m] as a function of force [N]: ``−b·(f − c)``.

        Exact for this model, since ``a·exp(−b·x) = f − c``.
        """
        return -self.b * (np.asarray(f, dtype=float) - self.c)

    def depth_at_force(self, f: ArrayLike) -> NDArray[np.float64]:
        """Inverse model: the depth [m] where the force is ``f`` [N]; NaN where unreachable."""
        f = np.asarray(f, dtype=float)
        ratio = (f - self.c) / self.a
        with np.errstate(invalid="ignore", divide="ignore"):
            x = -np.log(ratio) / self.b
        return np.where(ratio > 0, x, np.nan)

    def as_dict(self) -> dict[str, float]:
        return {"a": self.a, "b": self.b, "c": self.c}


def stiffening_offset_N(models: Sequence[TissueModel]) -> float | None:
    """The offset f₀ [N] of the stiffness law s = β·(f + f₀) that fitted tissue models imply.

    For ``f = a·exp(−b·x) + c`` the tangent stiffness is ``−b·(f − c)``: f₀ = −c. The median
    over the models is what a detector that predicts the stiffness at another force should
    assume (the built-in forearm zones give about 1 N; a stiff gel block can give 25–80 N).

    Returns None when the models do not stiffen with depth (b ≥ 0) or give no positive −c, so
    that the caller keeps its default rather than a meaningless offset.
    """
    offsets = sorted(-m.c for m in models if m.b < 0 and math.isfinite(m.c) and -m.c > 0)
    if not offsets:
        return None
    n = len(offsets)
    return float(offsets[n // 2] if n % 2 else 0.5 * (offsets[n // 2 - 1] + offsets[n // 2]))


@dataclass(frozen=True)
class FitResult:
    """A fitted :class:`TissueModel` and its quality.

    Attributes
    ----------
    model : TissueModel
    a_stderr, b_stderr, c_stderr : float
        Standard errors from the covariance of the least-squares fit (N, 1/m, N).
    rmse_N : float
        Root mean square residual [N].
    r2 : float
        Coefficient of determination.
    depth_min_m, depth_max_m : float
        Depth range the data covered [m].
    n_points : int
        Points in the fitted (averaged) curve.
    """

    model: TissueModel
    a_stderr: float
    b_stderr: float
    c_stderr: float
    rmse_N: float
    r2: float
    depth_min_m: float
    depth_max_m: float
    n_points: int


def _exp_model(x: NDArray[np.float64], a: float, b: float, c: float) -> NDArray[np.float64]:
    return a * np.exp(-b * x) + c


def _initial_guess(x: NDArray[np.float64], f: NDArray[np.float64]) -> tuple[float, float, float]:
    """A robust start: fit log(f − c0) linearly for a few offsets and keep the best."""
    span = max(float(x.max() - x.min()), 1e-9)
    best: tuple[float, tuple[float, float, float]] | None = None
    for c0 in (f.min() - 0.05 * (np.ptp(f) + 1e-9), f.min() - 0.5 * (np.ptp(f) + 1e-9), f.min() - 2.0):
        y = f - c0
        if np.any(y <= 0):
            continue
        slope, intercept = np.polyfit(x, np.log(y), 1)
        a0, b0 = float(np.exp(intercept)), float(-slope)
        sse = float(np.sum((_exp_model(x, a0, b0, c0) - f) ** 2))
        if best is None or sse < best[0]:
            best = (sse, (a0, b0, float(c0)))
    if best is None:  # pragma: no cover - f - c0 > 0 always holds for the first c0
        return (1.0, -3.0 / span, -1.0)
    return best[1]


def fit_tissue_model(depth_m: ArrayLike, force_N: ArrayLike, *, source: str = "data") -> FitResult:
    """Fit ``f(x) = a·exp(−b·x) + c`` by nonlinear least squares (trust region, bounded).

    Parameters
    ----------
    depth_m : array (n,)
        Depths [m]; any order.
    force_N : array (n,)
        Forces [N].
    source : str
        Name used in error messages (a file name).

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        Too few points, non-finite values, or a curve that does not increase with depth.
    """
    x = np.asarray(depth_m, dtype=float).ravel()
    f = np.asarray(force_N, dtype=float).ravel()
    if x.shape != f.shape:
        raise InputError(f"{source}: depth and force have different lengths ({x.size} vs {f.size})")
    if x.size < 5:
        raise InputError(f"{source}: need at least 5 points to fit 3 parameters, got {x.size}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(f))):
        raise InputError(f"{source}: depth and force must be finite numbers")
    order = np.argsort(x, kind="stable")
    x, f = x[order], f[order]
    if np.ptp(x) <= 0:
        raise InputError(f"{source}: all depths are equal; cannot fit a curve")
    # Increasing with depth: the force at the deepest third must exceed the shallowest third.
    third = max(1, x.size // 3)
    if not f[-third:].mean() > f[:third].mean():
        raise InputError(f"{source}: force does not increase with depth; not an indentation curve")
    p0 = _initial_guess(x, f)
    scale_x = 1.0 / max(float(np.ptp(x)), 1e-9)
    bounds = ([1e-9, -200.0 * scale_x, -np.inf], [np.inf, 200.0 * scale_x, np.inf])
    p0 = tuple(float(np.clip(v, lo + 1e-12, hi - 1e-12)) if np.isfinite(lo) and np.isfinite(hi) else v
               for v, lo, hi in zip(p0, bounds[0], bounds[1], strict=True))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizeWarning)
        try:
            popt, pcov = curve_fit(
                _exp_model, x, f, p0=p0, bounds=bounds, method="trf", x_scale="jac", maxfev=20000
            )
        except (RuntimeError, ValueError) as exc:
            raise InputError(f"{source}: exponential fit did not converge ({exc})") from None
    a, b, c = (float(v) for v in popt)
    resid = f - _exp_model(x, a, b, c)
    ss_res = float(np.sum(resid**2))
    ss_tot = float(np.sum((f - f.mean()) ** 2))
    perr = np.sqrt(np.clip(np.diag(pcov), 0.0, np.inf)) if np.all(np.isfinite(pcov)) else np.full(3, math.nan)
    return FitResult(
        model=TissueModel(a, b, c),
        a_stderr=float(perr[0]),
        b_stderr=float(perr[1]),
        c_stderr=float(perr[2]),
        rmse_N=math.sqrt(ss_res / x.size),
        r2=1.0 - ss_res / ss_tot if ss_tot > 0 else math.nan,
        depth_min_m=float(x[0]),
        depth_max_m=float(x[-1]),
        n_points=int(x.size),
    )


def average_trials(
    trials: Sequence[tuple[ArrayLike, ArrayLike]],
    *,
    n_points: int = 200,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Average indentation trials onto a common depth grid (the paper's "mean of 10 sets").

    Each trial is interpolated linearly onto a grid spanning the depths that *every* trial
    covers, so the mean is never an extrapolation. Duplicate depths within a trial are merged
    by their mean force; unsorted depths are sorted.

    Parameters
    ----------
    trials : sequence of (depth_m (n_i,), force_N (n_i,))
    n_points : int
        Points in the common grid.

    Returns
    -------
    depth_m : (n_points,)
    mean_force_N : (n_points,)
    std_force_N : (n_points,)
        Standard deviation across trials (0 for a single trial).
    """
    if not trials:
        raise InputError("no trials to average")
    cleaned = []
    for depth, force in trials:
        d = np.asarray(depth, dtype=float)
        f = np.asarray(force, dtype=float)
        d_unique, inverse = np.unique(d, return_inverse=True)
        f_mean = np.bincount(inverse, weights=f) / np.bincount(inverse)
        cleaned.append((d_unique, f_mean))
    lo = max(d[0] for d, _ in cleaned)
    hi = min(d[-1] for d, _ in cleaned)
    if not hi > lo:
        raise InputError("the trials share no common depth range; cannot average them")
    grid = np.linspace(lo, hi, n_points)
    stack = np.stack([np.interp(grid, d, f) for d, f in cleaned])
    return grid, stack.mean(axis=0), stack.std(axis=0)


# --------------------------------------------------------------------------------------
# models.json (DESIGN.md §4.5)
# --------------------------------------------------------------------------------------

MODELS_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class ZoneModel:
    """A fitted tissue model of one zone, as stored in ``models.json``.

    Attributes
    ----------
    name : str
        Zone name.
    model : TissueModel
    fit : FitResult | None
        Fit statistics; None for a model written by hand.
    n_trials : int
        Indentation trials averaged for the fit.
    modeled : bool
        Whether this zone's data came from indentation (always True for fitted zones).
    metadata : dict
        Free-form provenance (source file, robot, date, indentation speed, ...).
    """

    name: str
    model: TissueModel
    fit: FitResult | None = None
    n_trials: int = 0
    modeled: bool = True
    metadata: dict[str, object] | None = None

    def __post_init__(self) -> None:
        # The name becomes file names and artifact keys downstream: the one rule, also from Python.
        check_zone_name(self.name, where="ZoneModel name")

    def to_json(self) -> dict[str, object]:
        d: dict[str, object] = {"name": self.name, "a": self.model.a, "b": self.model.b, "c": self.model.c}
        fit = self.fit
        d.update(
            a_stderr=fit.a_stderr if fit else None,
            b_stderr=fit.b_stderr if fit else None,
            c_stderr=fit.c_stderr if fit else None,
            rmse_N=fit.rmse_N if fit else None,
            r2=fit.r2 if fit else None,
            depth_min_m=fit.depth_min_m if fit else None,
            depth_max_m=fit.depth_max_m if fit else None,
            n_points=fit.n_points if fit else None,
            n_trials=self.n_trials,
            modeled=self.modeled,
            metadata=dict(self.metadata or {}),
        )
        return d


def save_models(path: str | Path, zone_models: Sequence[ZoneModel]) -> Path:
    """Write ``models.json`` atomically (schema version :data:`MODELS_SCHEMA_VERSION`)."""
    return write_json(
        path,
        {
            "schema_version": MODELS_SCHEMA_VERSION,
            "model": "f(x) = a*exp(-b*x) + c; x depth [m], f force [N]",
            "zones": [z.to_json() for z in zone_models],
        },
    )


def _num(entry: dict[str, object], key: str, where: str, *, required: bool = True) -> float | None:
    v = entry.get(key)
    if v is None:
        if required:
            raise ArtifactError(f"{where}: missing field {key!r}")
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ArtifactError(f"{where}: field {key!r} must be a finite number, got {quote(v)}")
    return float(v)


def _or_nan(v: float | None) -> float:
    return math.nan if v is None else v


def _count(entry: dict[str, object], key: str, where: str) -> int:
    """An optional non-negative integer field (null or absent: 0)."""
    v = entry.get(key)
    if v is None:
        return 0
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not float(v).is_integer() \
            or v < 0:
        raise ArtifactError(f"{where}: field {key!r} must be a whole number >= 0, got {quote(v)}")
    return int(v)


#: Deepest ``depth_max_m`` of a model [m]: the indentation CSV's limit too (deeper is millimetres).
MAX_MODEL_DEPTH_M = 0.5


def _depth_range(entry: dict[str, object], where: str) -> tuple[float | None, float | None]:
    lo = _num(entry, "depth_min_m", where, required=False)
    hi = _num(entry, "depth_max_m", where, required=False)
    if lo is not None and not 0.0 <= lo <= MAX_MODEL_DEPTH_M:
        raise ArtifactError(f"{where}: field 'depth_min_m' = {lo:g} must lie in [0, {MAX_MODEL_DEPTH_M:g}] m")
    if hi is not None and not 0.0 < hi <= MAX_MODEL_DEPTH_M:
        raise ArtifactError(f"{where}: field 'depth_max_m' = {hi:g} must lie in (0, {MAX_MODEL_DEPTH_M:g}] m")
    if lo is not None and hi is not None and not lo < hi:
        raise ArtifactError(f"{where}: field 'depth_min_m' = {lo:g} must be below depth_max_m = {hi:g}")
    return lo, hi


def check_zone_law(model: TissueModel, depth_max_m: float | None, where: str,
                   error: type[InputError] = ArtifactError) -> None:
    """Refuse a tissue law that is no usable tissue on ``[0, depth_max_m]`` [m].

    The checks of :func:`adaptforce.config.force_law_problem`, with the force bounded by
    :data:`adaptforce.config.MAX_TISSUE_FORCE_N` over the range (default
    :data:`adaptforce.config.DEFAULT_LAW_DEPTH_M` when the model gives none): a finite, rising,
    physically sized law, so that value iteration's grid and the simulator are meaningful.

    Raises
    ------
    InputError
        ``error``, naming ``where`` and the field to fix.
    """
    hi = DEFAULT_LAW_DEPTH_M if depth_max_m is None or not math.isfinite(depth_max_m) else depth_max_m
    problem = force_law_problem(model.a, model.b, model.c, hi, max_force_N=MAX_TISSUE_FORCE_N)
    if problem is not None:
        raise error(f"{where}: field {problem}")


def load_models(path: str | Path) -> list[ZoneModel]:
    """Read and validate ``models.json``.

    Raises
    ------
    ArtifactError
        Naming the file, the zone and the field on any problem.
    """
    data = read_json(path, schema_version=MODELS_SCHEMA_VERSION, kind="models.json")
    zones = data.get("zones")
    if not isinstance(zones, list) or not zones:
        raise ArtifactError(f"{path}: models.json needs a non-empty list 'zones'")
    out: list[ZoneModel] = []
    for i, entry in enumerate(zones):
        where = f"{path}: zones[{i}]"
        if not isinstance(entry, dict):
            raise ArtifactError(f"{where}: must be an object")
        if entry.get("name") is None:
            raise ArtifactError(f"{where}: missing field 'name'")
        name = check_zone_name(entry.get("name"), where=f"{where}.name", error=ArtifactError)
        where = f"{path}: zone {name!r}"
        a, b, c = (_num(entry, k, where) for k in ("a", "b", "c"))
        assert a is not None and b is not None and c is not None
        if not a * b < 0:
            raise ArtifactError(f"{where}: model does not increase with depth (a = {a:g}, b = {b:g})")
        depth_min, depth_max = _depth_range(entry, where)
        check_zone_law(TissueModel(a, b, c), depth_max, where)
        fit = None
        if entry.get("rmse_N") is not None:
            # An absent or null statistic is NaN; a real 0.0 (an exact fit) must stay 0.0.
            stat = {k: _num(entry, k, where, required=False) for k in ("a_stderr", "b_stderr", "c_stderr", "r2")}
            for k in ("a_stderr", "b_stderr", "c_stderr"):
                if stat[k] is not None and stat[k] < 0:  # type: ignore[operator]
                    raise ArtifactError(f"{where}: field {k!r} = {stat[k]:g} must be >= 0 (a standard error)")
            if stat["r2"] is not None and stat["r2"] > 1:  # type: ignore[operator]
                raise ArtifactError(f"{where}: field 'r2' = {stat['r2']:g} must be <= 1")
            rmse = _num(entry, "rmse_N", where)
            if rmse is not None and rmse < 0:
                raise ArtifactError(f"{where}: field 'rmse_N' = {rmse:g} must be >= 0")
            if depth_min is None or depth_max is None:
                missing = "depth_min_m" if depth_min is None else "depth_max_m"
                raise ArtifactError(f"{where}: missing field {missing!r} (a fitted model gives its depth range)")
            fit = FitResult(
                model=TissueModel(a, b, c),
                a_stderr=_or_nan(stat["a_stderr"]),
                b_stderr=_or_nan(stat["b_stderr"]),
                c_stderr=_or_nan(stat["c_stderr"]),
                rmse_N=_or_nan(rmse),
                r2=_or_nan(stat["r2"]),
                depth_min_m=depth_min,
                depth_max_m=depth_max,
                n_points=_count(entry, "n_points", where),
            )
        meta = entry.get("metadata") or {}
        if not isinstance(meta, dict):
            raise ArtifactError(f"{where}: field 'metadata' must be an object, got {quote(meta)}")
        modeled = entry.get("modeled", True)
        if not isinstance(modeled, bool):
            raise ArtifactError(f"{where}: field 'modeled' must be true or false, got {modeled!r}")
        out.append(
            ZoneModel(
                name=name,
                model=TissueModel(a, b, c),
                fit=fit,
                n_trials=_count(entry, "n_trials", where),
                modeled=modeled,
                metadata=meta,
            )
        )
    names = [z.name for z in out]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})[0]
        raise ArtifactError(f"{path}: duplicate zone name {dup!r} in models.json")
    try:
        check_case_collisions(names)
    except InputError as exc:
        raise ArtifactError(f"{path}: {exc}") from None
    return out
