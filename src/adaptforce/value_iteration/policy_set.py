"""The policy set and ``policies.npz`` (DESIGN.md §4.5): the contract with adaptation and the controller."""

from __future__ import annotations

import json
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..artifacts import parse_json_text, read_npz, write_npz
from ..config import check_case_collisions, force_law_problem
from ..errors import ArtifactError, InputError
from ..names import check_zone_name, quote
from ..tissue import TissueModel
from .config import CostConfig, GridConfig, SolverConfig
from .reachability import _unreachable_message

POLICIES_SCHEMA_VERSION = 1

_REQUIRED = (
    "zones", "x_m", "kp_grid", "references_N", "kp", "cost_to_go", "iterations", "converged",
    "reachable", "stop_reason", "model_a", "model_b", "model_c", "settings_json",
)


@dataclass(frozen=True)
class PolicySet:
    """One optimal Kp(x) policy per (zone, reference force), on a shared depth grid.

    Attributes
    ----------
    zones : tuple of str, (n_zones,)
    models : tuple of TissueModel, (n_zones,)
        The tissue model each zone's policies were solved for.
    x_m : array (n_x,)
        Depth grid [m].
    kp_grid : array (n_kp,)
        Candidate gains [m/(N·s)].
    references_N : array (n_r,)
        Reference forces [N].
    kp : array (n_zones, n_r, n_x)
        Optimal gain at each grid node [m/(N·s)].
    cost_to_go : array (n_zones, n_r, n_x)
        Converged cost-to-go J(x) [N²·s] (for discount 1: relative to its minimum).
    iterations : int array (n_zones, n_r)
        Bellman sweeps.
    converged : bool array (n_zones, n_r)
    reachable : bool array (n_zones, n_r)
        False where the zone cannot reach the reference inside the depth grid. Such a policy only
        pushes to the grid edge: do not use it.
    stop_reason : str array (n_zones, n_r)
        Which criterion ended each solve: ``"policy-stable"`` (converged) or ``"max-iterations"``.
    settings : dict
        The solve configuration (grids, costs, time step, tolerances), for provenance.
    bellman_residual : float array (n_zones, n_r), optional
        Span (max − min) of the change of J in the last Bellman sweep [N²·s].
    """

    zones: tuple[str, ...]
    models: tuple[TissueModel, ...]
    x_m: NDArray[np.float64]
    kp_grid: NDArray[np.float64]
    references_N: NDArray[np.float64]
    kp: NDArray[np.float64]
    cost_to_go: NDArray[np.float64]
    iterations: NDArray[np.int64]
    converged: NDArray[np.bool_]
    reachable: NDArray[np.bool_]
    stop_reason: NDArray[np.str_]
    settings: dict[str, Any] = field(default_factory=dict)
    bellman_residual: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        nz, nr, nx = len(self.zones), len(self.references_N), len(self.x_m)
        if len(self.models) != nz:
            raise ArtifactError(f"PolicySet: {len(self.models)} models for {nz} zones")
        for name in ("kp", "cost_to_go"):
            if getattr(self, name).shape != (nz, nr, nx):
                raise ArtifactError(
                    f"PolicySet: {name} has shape {getattr(self, name).shape}, expected {(nz, nr, nx)}"
                )
        for name in ("iterations", "converged", "reachable", "stop_reason"):
            if getattr(self, name).shape != (nz, nr):
                raise ArtifactError(
                    f"PolicySet: {name} has shape {getattr(self, name).shape}, expected {(nz, nr)}"
                )
        if self.bellman_residual is not None and np.shape(self.bellman_residual) != (nz, nr):
            raise ArtifactError(
                f"PolicySet: bellman_residual has shape {np.shape(self.bellman_residual)}, expected {(nz, nr)}"
            )
        if nx < 2 or np.any(np.diff(self.x_m) <= 0):
            raise ArtifactError("PolicySet: x_m must be strictly increasing with at least 2 points")
        if nr < 1 or np.any(np.diff(self.references_N) <= 0):
            raise ArtifactError("PolicySet: references_N must be strictly increasing")

    def zone_index(self, zone: int | str) -> int:
        """Index of a zone given by index or name (a name is checked by the zone-name rule first)."""
        if isinstance(zone, str):
            check_zone_name(zone, where="zone")
            try:
                return self.zones.index(zone)
            except ValueError:
                raise InputError(f"no policy for zone {zone!r} (zones: {', '.join(self.zones)})") from None
        if not 0 <= zone < len(self.zones):
            raise InputError(f"zone index {zone} out of range 0..{len(self.zones) - 1}")
        return zone

    def lookup_kp(self, zone: int | str, reference_N: ArrayLike, x_m: ArrayLike) -> NDArray[np.float64]:
        """Gain [m/(N·s)] by bilinear interpolation in (reference, depth), clamped to the grids.

        Parameters
        ----------
        zone : int or str
        reference_N : array_like
            Reference force(s) [N]; broadcast against ``x_m``.
        x_m : array_like
            Depth(s) [m].
        """
        z = self.zone_index(zone)
        r = np.clip(np.asarray(reference_N, dtype=float), self.references_N[0], self.references_N[-1])
        x = np.clip(np.asarray(x_m, dtype=float), self.x_m[0], self.x_m[-1])
        r, x = np.broadcast_arrays(r, x)
        table = self.kp[z]
        if len(self.references_N) == 1:
            return np.interp(x, self.x_m, table[0])
        i = np.clip(np.searchsorted(self.references_N, r, side="right") - 1, 0, len(self.references_N) - 2)
        r0, r1 = self.references_N[i], self.references_N[i + 1]
        w = (r - r0) / (r1 - r0)
        j = np.clip(np.searchsorted(self.x_m, x, side="right") - 1, 0, len(self.x_m) - 2)
        x0, x1 = self.x_m[j], self.x_m[j + 1]
        u = (x - x0) / (x1 - x0)
        k00, k01 = table[i, j], table[i, j + 1]
        k10, k11 = table[i + 1, j], table[i + 1, j + 1]
        return (1 - w) * ((1 - u) * k00 + u * k01) + w * ((1 - u) * k10 + u * k11)

    def unreachable_messages(self) -> list[str]:
        """One warning per zone that cannot reach some references inside the depth grid, with the fix."""
        return [
            _unreachable_message(name, model, self.references_N[~self.reachable[z]],
                                 float(self.x_m[0]), float(self.x_m[-1]))
            for z, (name, model) in enumerate(zip(self.zones, self.models, strict=True))
            if not np.all(self.reachable[z])
        ]

    def save(self, path: str | Path) -> Path:
        """Write ``policies.npz`` atomically (DESIGN.md §4.5)."""
        extra = {} if self.bellman_residual is None else {"bellman_residual": np.asarray(self.bellman_residual)}
        return write_npz(
            path,
            schema_version=np.int64(POLICIES_SCHEMA_VERSION),
            zones=np.array(self.zones, dtype=np.str_),
            x_m=self.x_m,
            kp_grid=self.kp_grid,
            references_N=self.references_N,
            kp=self.kp,
            cost_to_go=self.cost_to_go,
            iterations=self.iterations,
            converged=self.converged,
            reachable=self.reachable,
            stop_reason=np.asarray(self.stop_reason, dtype=np.str_),
            model_a=np.array([m.a for m in self.models]),
            model_b=np.array([m.b for m in self.models]),
            model_c=np.array([m.c for m in self.models]),
            settings_json=np.array(json.dumps(self.settings)),
            **extra,
        )

    @classmethod
    def load(cls, path: str | Path) -> PolicySet:
        """Read and validate ``policies.npz``; see :func:`load_policies`."""
        return load_policies(path)


#: The values of ``stop_reason`` (:mod:`adaptforce.value_iteration.iteration`).
STOP_REASONS = ("policy-stable", "max-iterations")


def _array(d: dict[str, np.ndarray], name: str, where: str, shape: tuple[int, ...] | int, kinds: str,
           *, what: str) -> np.ndarray:
    """Array ``name`` of ``d``, checked: its dtype kind is one of ``kinds``, its shape (or number of
    dimensions, for an int) is ``shape``; numbers must be finite."""
    a = np.asarray(d[name])
    if a.dtype.kind not in kinds:
        raise ArtifactError(f"{where}: array {name!r} must hold {what}, not {a.dtype}")
    if isinstance(shape, int):
        if a.ndim != shape or (shape and a.size == 0):
            raise ArtifactError(f"{where}: array {name!r} has shape {a.shape}, expected a non-empty "
                                f"{shape}-dimensional array")
    elif a.shape != shape:
        raise ArtifactError(f"{where}: array {name!r} has shape {a.shape}, expected {shape}")
    if a.dtype.kind in "fc":
        if a.dtype.kind == "c":
            raise ArtifactError(f"{where}: array {name!r} must hold real {what}, not {a.dtype}")
        bad = ~np.isfinite(a)
        if np.any(bad):
            idx = tuple(int(v) for v in np.argwhere(bad)[0])
            raise ArtifactError(f"{where}: array {name!r} has a non-finite value ({a[idx].item()!r} at index "
                                f"{idx if len(idx) != 1 else idx[0]})")
    return a


def _increasing(a: np.ndarray, name: str, where: str, unit: str, *, lower: float, strict_lower: bool) -> None:
    low_ok = a[0] > lower if strict_lower else a[0] >= lower
    if not low_ok:
        raise ArtifactError(f"{where}: array {name!r} starts at {a[0]:g} {unit}; must be "
                            f"{'>' if strict_lower else '>='} {lower:g}")
    if np.any(np.diff(a) <= 0):
        k = int(np.argmax(np.diff(a) <= 0))
        raise ArtifactError(f"{where}: array {name!r} must be strictly increasing ({a[k]:g} then {a[k + 1]:g} "
                            f"{unit} at index {k + 1})")


def _check_settings(settings: Any, where: str) -> dict[str, Any]:
    """The solve settings of ``settings_json``: an object; a number where the solve config has one."""
    if not isinstance(settings, dict):
        raise ArtifactError(f"{where}: settings_json must be a JSON object, not {type(settings).__name__}")
    for section, cls in (("grid", GridConfig), ("cost", CostConfig), ("solver", SolverConfig)):
        table = settings.get(section)
        if table is None:
            continue
        if not isinstance(table, dict):
            raise ArtifactError(f"{where}: settings_json.{section} must be a JSON object, got {quote(table)}")
        hints = typing.get_type_hints(cls)
        for key, v in table.items():
            if hints.get(key) in (float, int) and (isinstance(v, bool) or not isinstance(v, int | float)):
                raise ArtifactError(f"{where}: settings_json.{section}.{key} must be a number, got {quote(v)}")
    return settings


def load_policies(path: str | Path) -> PolicySet:
    """Read and validate ``policies.npz``.

    Every array is checked before it is used: its dtype (numbers, booleans, text), its shape
    against ``zones``, ``references_N`` and ``x_m``, finite values, strictly increasing grids
    (depths >= 0, references > 0, gains >= 0), gains ``kp`` >= 0 and inside ``kp_grid``,
    ``iterations`` >= 0, ``stop_reason`` one of :data:`STOP_REASONS`, zone names by the
    zone-name rule (:data:`adaptforce.names.ZONE_NAME_RULE`), and tissue models
    (``model_a``, ``model_b``, ``model_c``) that are finite and rise over the depth grid.

    Raises
    ------
    ArtifactError
        One line naming the file and the missing or malformed array.
    """
    d = read_npz(path, required=_REQUIRED, schema_version=POLICIES_SCHEMA_VERSION, kind="policies.npz")
    where = str(path)
    zones_arr = _array(d, "zones", where, 1, "U", what="zone names (text)")
    zones = tuple(str(z) for z in zones_arr)
    for i, z in enumerate(zones):
        check_zone_name(z, where=f"{where}: zones[{i}]", error=ArtifactError)
    if len(set(zones)) != len(zones):
        dup = sorted({z for z in zones if zones.count(z) > 1})[0]
        raise ArtifactError(f"{where}: array 'zones' names zone {dup!r} twice")
    try:
        check_case_collisions(zones)
    except InputError as exc:
        raise ArtifactError(f"{where}: {exc}") from None
    nums = "iuf"
    x = _array(d, "x_m", where, 1, nums, what="depths [m]").astype(float)
    kp_grid = _array(d, "kp_grid", where, 1, nums, what="gains [m/(N·s)]").astype(float)
    refs = _array(d, "references_N", where, 1, nums, what="forces [N]").astype(float)
    if x.size < 2:
        raise ArtifactError(f"{where}: array 'x_m' needs at least 2 depths, has {x.size}")
    _increasing(x, "x_m", where, "m", lower=0.0, strict_lower=False)
    _increasing(kp_grid, "kp_grid", where, "m/(N·s)", lower=0.0, strict_lower=False)
    _increasing(refs, "references_N", where, "N", lower=0.0, strict_lower=True)
    nz, nr, nx = len(zones), refs.size, x.size
    kp = _array(d, "kp", where, (nz, nr, nx), nums, what="gains [m/(N·s)]").astype(float)
    if kp.min() < 0:
        raise ArtifactError(f"{where}: array 'kp' has a negative gain ({kp.min():g} m/(N·s)); Kp must be >= 0")
    if kp.min() < kp_grid[0] or kp.max() > kp_grid[-1]:
        raise ArtifactError(f"{where}: array 'kp' has gains outside kp_grid [{kp_grid[0]:g}, {kp_grid[-1]:g}] "
                            f"m/(N·s) (from {kp.min():g} to {kp.max():g})")
    cost = _array(d, "cost_to_go", where, (nz, nr, nx), nums, what="costs [N²·s]").astype(float)
    iterations = _array(d, "iterations", where, (nz, nr), "iu", what="whole numbers")
    if iterations.min() < 0:
        raise ArtifactError(f"{where}: array 'iterations' has a negative count ({iterations.min()})")
    converged = _array(d, "converged", where, (nz, nr), "b", what="booleans")
    reachable = _array(d, "reachable", where, (nz, nr), "b", what="booleans")
    stop = _array(d, "stop_reason", where, (nz, nr), "U", what="text")
    unknown = sorted(set(stop.ravel().tolist()) - set(STOP_REASONS))
    if unknown:
        raise ArtifactError(f"{where}: array 'stop_reason' holds {quote(unknown[0])}; expected one of "
                            f"{', '.join(STOP_REASONS)}")
    models = []
    for name in ("model_a", "model_b", "model_c"):
        _array(d, name, where, (nz,), nums, what="numbers")
    for z, (a, b, c) in enumerate(zip(d["model_a"], d["model_b"], d["model_c"], strict=True)):
        problem = force_law_problem(float(a), float(b), float(c), float(x[-1]), depth_min_m=float(x[0]),
                                    min_rise_N=0.0, prefix="model_")
        if problem is not None:
            raise ArtifactError(f"{where}: zone {zones[z]!r} (index {z}): array {problem}")
        models.append(TissueModel(float(a), float(b), float(c)))
    residual = None
    if "bellman_residual" in d:
        residual = _array(d, "bellman_residual", where, (nz, nr), nums, what="numbers").astype(float)
        if residual.min() < 0:
            raise ArtifactError(f"{where}: array 'bellman_residual' has a negative span ({residual.min():g})")
    raw_settings = _array(d, "settings_json", where, 0, "U", what="JSON text")
    settings = _check_settings(parse_json_text(str(raw_settings), source=f"{where}: settings_json"), where)
    try:
        return PolicySet(
            zones=zones, models=tuple(models), x_m=x, kp_grid=kp_grid, references_N=refs, kp=kp,
            cost_to_go=cost, iterations=iterations.astype(np.int64), converged=converged.astype(bool),
            reachable=reachable.astype(bool), stop_reason=stop.astype(np.str_), settings=settings,
            bellman_residual=residual,
        )
    except ArtifactError as exc:
        raise ArtifactError(f"{where}: {exc}") from None
