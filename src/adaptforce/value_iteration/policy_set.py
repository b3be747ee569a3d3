"""The policy set and ``policies.npz`` (DESIGN.md §4.5): the contract with adaptation and the controller."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..artifacts import read_npz, write_npz
from ..errors import ArtifactError, InputError
from ..tissue import TissueModel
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
        """Index of a zone given by index or name."""
        if isinstance(zone, str):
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


def load_policies(path: str | Path) -> PolicySet:
    """Read and validate ``policies.npz``.

    Raises
    ------
    ArtifactError
        Naming the file and the missing or malformed array.
    """
    d = read_npz(path, required=_REQUIRED, schema_version=POLICIES_SCHEMA_VERSION, kind="policies.npz")
    try:
        settings = json.loads(str(d["settings_json"]))
        ps = PolicySet(
            zones=tuple(str(z) for z in d["zones"]),
            models=tuple(
                TissueModel(float(a), float(b), float(c))
                for a, b, c in zip(d["model_a"], d["model_b"], d["model_c"], strict=True)
            ),
            x_m=d["x_m"].astype(float),
            kp_grid=d["kp_grid"].astype(float),
            references_N=d["references_N"].astype(float),
            kp=d["kp"].astype(float),
            cost_to_go=d["cost_to_go"].astype(float),
            iterations=d["iterations"].astype(np.int64),
            converged=d["converged"].astype(bool),
            reachable=d["reachable"].astype(bool),
            stop_reason=d["stop_reason"].astype(np.str_),
            settings=settings if isinstance(settings, dict) else {},
            bellman_residual=d["bellman_residual"].astype(float) if "bellman_residual" in d else None,
        )
    except ArtifactError as exc:
        raise ArtifactError(f"{path}: {exc}") from None
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: malformed policies.npz ({exc})") from None
    if not np.all(np.isfinite(ps.kp)):
        raise ArtifactError(f"{path}: policies.npz has non-finite gains in 'kp'")
    return ps
