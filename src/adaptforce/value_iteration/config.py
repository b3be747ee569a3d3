"""The solve configuration (DESIGN.md §4.5): the ``[grid]``, ``[cost]`` and ``[solver]`` sections.

Also the latency-aware variant (:meth:`SolveConfig.latency_aware`), whose policies respect the
robot's loop latency.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..config import ScenarioConfig, force_law_problem, load_config, param
from ..control.config import ControllerConfig
from ..errors import InputError

PAPER_REFERENCES_N: tuple[float, ...] = tuple(4.0 + 0.5 * k for k in range(41))
"""The paper's references: 4 to 24 N in steps of 0.5 N."""


@dataclass(frozen=True)
class GridConfig:
    """``[grid]``: the depth grid and the candidate gains (paper values by default)."""

    x_min_m: float = param(0.0, doc="shallowest depth of the grid (0 = tissue surface)", ge=0.0, le=1.0)
    x_max_m: float = param(0.02, doc="deepest depth of the grid", gt=0.0, le=1.0)
    x_points: int = param(1001, doc="depth grid nodes (uniform)", ge=3, le=100_001)
    kp_min: float = param(0.0, doc="smallest candidate gain [m/(N·s)]", ge=0.0, le=1000.0)
    kp_max: float = param(1.0, doc="largest candidate gain [m/(N·s)]", gt=0.0, le=1000.0)
    kp_points: int = param(1000, doc="candidate gains (uniform)", ge=2, le=100_000)

    def __post_init__(self) -> None:
        if not self.x_max_m > self.x_min_m:
            raise InputError(f"[grid] x_max_m = {self.x_max_m:g} must be greater than x_min_m = {self.x_min_m:g}")
        if not self.kp_max > self.kp_min:
            raise InputError(f"[grid] kp_max = {self.kp_max:g} must be greater than kp_min = {self.kp_min:g}")

    def x_grid(self) -> NDArray[np.float64]:
        """Depth nodes [m], shape (x_points,)."""
        return np.linspace(self.x_min_m, self.x_max_m, self.x_points)

    def kp_grid(self) -> NDArray[np.float64]:
        """Candidate gains [m/(N·s)], shape (kp_points,)."""
        return np.linspace(self.kp_min, self.kp_max, self.kp_points)


@dataclass(frozen=True)
class CostConfig:
    """``[cost]``: running cost ``error_weight·(f_r − f)² + gain_weight·Kp²`` (paper eq. 5)."""

    error_weight: float = param(1.0, doc="a_e, on the squared force error [1/(N²)·N²]", gt=0.0, le=1e6)
    gain_weight: float = param(40.0, doc="b_u, on the squared gain", ge=0.0, le=1e9)


@dataclass(frozen=True)
class SolverConfig:
    """``[solver]``: time step, references and the stopping rule."""

    time_step_s: float = param(0.03, doc="time step of the discrete-time problem", gt=0.0, le=10.0)
    references_N: tuple[float, ...] = param(PAPER_REFERENCES_N, doc="reference forces, increasing", gt=0.0, le=1e4)
    discount: float = param(1.0, doc="discount factor γ per time step", gt=0.0, le=1.0)
    tolerance: float = param(1e-4, doc="span of the per-sweep change of J at convergence [N²·s]", gt=0.0, le=1e6)
    max_iterations: int = param(2000, doc="cap on Bellman sweeps per (zone, reference)", ge=1, le=10_000_000)
    stable_sweeps: int = param(2, doc="consecutive Bellman sweeps with an unchanged policy", ge=1, le=10_000)
    evaluation_sweeps: int = param(
        50, doc="policy-evaluation sweeps after each Bellman sweep (0 = plain value iteration)", ge=0, le=1_000_000
    )
    transition: Literal["exact", "euler"] = param(
        "exact", doc="next state: 'exact' flow of the ODE (paper) or one explicit 'euler' step "
        "x + time_step_s·Kp·(f_r − f(x)), the sampled-data (zero-order-hold) loop")

    def __post_init__(self) -> None:
        r = self.references_N
        if len(r) == 0:
            raise InputError("[solver] references_N must not be empty")
        if any(b <= a for a, b in itertools.pairwise(r)):
            raise InputError("[solver] references_N must be strictly increasing")


@dataclass(frozen=True)
class SolveConfig:
    """The solve configuration (DESIGN.md §4.5): sections ``[grid]``, ``[cost]``, ``[solver]``.

    Every key is optional; the defaults are the paper's settings. Load a TOML file with
    :meth:`load`; an unknown key or a value out of range raises
    :class:`~adaptforce.errors.InputError` naming the file and the key.
    """

    grid: GridConfig = param(default_factory=GridConfig)
    cost: CostConfig = param(default_factory=CostConfig)
    solver: SolverConfig = param(default_factory=SolverConfig)

    @classmethod
    def load(cls, path: str | Path | None) -> SolveConfig:
        """Read a solve config TOML (None: the defaults)."""
        return load_config(cls, path)

    def check_models(self, zone_models: Sequence[Any]) -> None:
        """Refuse a tissue model whose law is not finite and rising over this config's depth grid.

        ``models.json`` is checked on the depth range each fit saw; the grid (``[grid] x_min_m``
        to ``x_max_m``) may reach deeper, where a steep exponential overflows and value
        iteration's interpolation indices become garbage. Call it before solving.

        Parameters
        ----------
        zone_models : sequence of :class:`~adaptforce.tissue.ZoneModel`
            Each with ``name`` and ``model`` (a, b, c).

        Raises
        ------
        InputError
            Naming the zone, the parameter and the grid keys to change.
        """
        g = self.grid
        for zm in zone_models:
            m = zm.model
            problem = force_law_problem(m.a, m.b, m.c, g.x_max_m, depth_min_m=g.x_min_m, min_rise_N=0.0)
            if problem is not None:
                raise InputError(f"zone {zm.name!r}: {problem} on the depth grid [grid] x_min_m = {g.x_min_m:g} "
                                 f"to x_max_m = {g.x_max_m:g} m: a smaller x_max_m keeps the law finite")

    @classmethod
    def latency_aware(cls, scenario: ScenarioConfig | None = None, *, base: SolveConfig | None = None,
                      step_per_latency: float | None = None) -> SolveConfig:
        """The solve config whose policies respect the robot's loop latency (``base``: the paper's).

        The robot's force loop is an integrator of the commanded velocity behind a latency T_d
        (:meth:`adaptforce.control.ControllerConfig.resolved`: the scenario's ``[robot]`` and
        ``[sensor]`` delays, half a period of hold and the tracking lag, or ``[controller]
        loop_latency_s``). A delayed integrator ``ẏ = −K·y(t − T_d)`` is non-oscillatory iff
        ``K·T_d ≤ 1/e``; one explicit Euler step ``x⁺ = x + h·Kp·(f_r − f(x))`` lands past the
        equilibrium iff ``Kp·s_sec·h > 1`` (s_sec: the secant stiffness to it). So value iteration
        with Euler transitions at ``h = T_d/κ`` learns gains with ``Kp·s_sec ≤ κ/T_d``: a
        latency-feasible policy, from the data and the cost. By default κ is the controller's
        own ``gain_margin`` (0.5), the same margin as its latency cap, so that the learned
        policy and the safety cap agree and the policy is the gain that binds; κ = 1/e is the
        delayed integrator's non-oscillation bound, more conservative and measured slower
        (``benchmarks/closed_loop.py``). Changed from ``base``:
        ``[solver] transition = "euler"``, ``time_step_s = T_d/κ``, and the gain grid
        ``[0, 0.05]`` m/(N·s) on 1000 values (the paper's [0, 1] grid is 20× coarser than such
        gains: 0.002-0.02 m/(N·s) on arm tissue at T_d ≈ 45 ms).

        Parameters
        ----------
        scenario : ScenarioConfig, optional
            The world (default: the default robot and sensor).
        step_per_latency : float, optional
            h / T_d = 1/κ. Default: ``1/gain_margin`` of the scenario's controller (2 for the
            default 0.5), or e (the delayed integrator's critical damping) when its cap is off.
            The policies' loop gain is then ≈ 1/h = (1/step_per_latency)/T_d.
        """
        base = base if base is not None else cls()
        # The controller's own T_d (resolved() always fills loop_latency_s).
        ctl = ControllerConfig.for_scenario(scenario) if scenario is not None else ControllerConfig().resolved(None)
        latency = float(ctl.loop_latency_s or 0.0)
        if step_per_latency is None:
            step_per_latency = 1.0 / ctl.gain_margin if ctl.gain_margin > 0 else math.e
        grid = dataclasses.replace(base.grid, kp_min=0.0, kp_max=LATENCY_AWARE_KP_MAX, kp_points=1000)
        if not (math.isfinite(step_per_latency) and step_per_latency > 0):
            raise InputError(f"step_per_latency must be > 0, got {step_per_latency!r}")
        solver = dataclasses.replace(base.solver, transition="euler", time_step_s=step_per_latency * latency)
        return dataclasses.replace(base, grid=grid, solver=solver)


#: Largest candidate gain of :meth:`SolveConfig.latency_aware` [m/(N·s)]: above the deadbeat gain
#: 1/(s·e·T_d) of any tissue stiffer than ≈ 160 N/m at T_d = 45 ms (only the very surface is softer).
LATENCY_AWARE_KP_MAX = 0.05
