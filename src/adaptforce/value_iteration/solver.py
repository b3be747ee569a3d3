"""The solvers: one 1-D problem (:func:`value_iteration`), and every (zone, reference) policy of a
solve (:func:`solve_policies`), batched and assembled into a :class:`PolicySet`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..config import to_dict
from ..errors import InputError
from ..progress import ProgressFn
from ..tissue import ZoneModel
from .banded import _Banded
from .bellman import _FullTable
from .config import SolveConfig
from .flow import _CallableFlow, _EulerFlow, _TissueFlow
from .iteration import _run
from .policy_set import PolicySet
from .reachability import UnreachableReferenceWarning, reference_reachable


@dataclass
class ValueIterationResult:
    """The solution of one 1-D problem (see :func:`value_iteration`).

    Attributes
    ----------
    policy_index : int array (n_x,)
        Index into ``inputs`` of the optimal input at each node.
    policy : array (n_x,)
        The optimal input at each node.
    cost_to_go : array (n_x,)
        J at each node (for discount 1: relative to its minimum).
    iterations : int
        Bellman sweeps.
    converged : bool
    stop_reason : str
        ``"policy-stable"`` or ``"max-iterations"``.
    bellman_residual : float
        Span of the change of J in the last Bellman sweep.
    evaluation_sweeps : int
        Policy-evaluation sweeps in total.
    """

    policy_index: NDArray[np.intp]
    policy: NDArray[np.float64]
    cost_to_go: NDArray[np.float64]
    iterations: int
    converged: bool
    stop_reason: str
    bellman_residual: float
    evaluation_sweeps: int


def _check_problem(
    x_grid: ArrayLike, inputs: ArrayLike, state_cost: ArrayLike, input_cost: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    x = np.asarray(x_grid, dtype=float)
    u = np.asarray(inputs, dtype=float)
    A = np.asarray(state_cost, dtype=float)
    B = np.asarray(input_cost, dtype=float)
    if x.ndim != 1 or x.size < 2 or np.any(np.diff(x) <= 0):
        raise ValueError("x_grid must be strictly increasing with at least 2 nodes")
    h = (x[-1] - x[0]) / (x.size - 1)
    if np.max(np.abs(np.diff(x) - h)) > 1e-6 * h:
        raise ValueError("x_grid must be uniform (equal spacing)")
    if u.ndim != 1 or u.size < 1 or np.any(np.diff(u) <= 0):
        raise ValueError("inputs must be strictly increasing")
    if A.shape != x.shape or B.shape != u.shape:
        raise ValueError(f"state_cost must have shape {x.shape} and input_cost shape {u.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("costs must be finite")
    return x, u, A, B


def _solve_one(
    engine_cls: type[_FullTable] | type[_Banded], x_grid: ArrayLike, inputs: ArrayLike, state_cost: ArrayLike,
    input_cost: ArrayLike, next_state: Callable[..., ArrayLike], discount: float, tolerance: float,
    max_iterations: int, stable_sweeps: int, evaluation_sweeps: int,
) -> ValueIterationResult:
    x, u, A, B = _check_problem(x_grid, inputs, state_cost, input_cost)
    if not 0.0 < discount <= 1.0:
        raise ValueError("discount must be in (0, 1]")
    engine = engine_cls(_CallableFlow(x, u, next_state), A[None, :], B, float(discount))
    r = _run(engine, float(discount), tolerance, max_iterations, stable_sweeps, evaluation_sweeps)
    return ValueIterationResult(
        policy_index=r.policy[0], policy=u[r.policy[0]], cost_to_go=r.cost_to_go[0],
        iterations=int(r.iterations[0]), converged=bool(r.converged[0]), stop_reason=r.stop_reason[0],
        bellman_residual=float(r.residual[0]), evaluation_sweeps=int(r.evaluation_sweeps[0]),
    )


def value_iteration(
    x_grid: ArrayLike,
    inputs: ArrayLike,
    state_cost: ArrayLike,
    input_cost: ArrayLike,
    next_state: Callable[..., ArrayLike],
    *,
    discount: float = 1.0,
    tolerance: float = 1e-4,
    max_iterations: int = 2000,
    stable_sweeps: int = 2,
    evaluation_sweeps: int = 50,
) -> ValueIterationResult:
    """Solve a 1-D discrete-time optimal control problem on a grid (the fast, exact solver).

    Minimises ``Σ γⁿ (state_cost[x_n] + input_cost[u_n])`` with the semantics of the module
    docstring: linear interpolation of J at the next state, clamped to the grid ends; ties to the
    smallest input; stop when the span of the change of J is at most ``tolerance`` and the policy
    has been stable for ``stable_sweeps`` Bellman sweeps, or after ``max_iterations`` sweeps.

    Parameters
    ----------
    x_grid : array (n_x,)
        Uniform, increasing state grid.
    inputs : array (n_u,)
        Increasing candidate inputs.
    state_cost, input_cost : arrays (n_x,), (n_u,)
        Stage cost per time step (already multiplied by the time step), split as state + input.
    next_state : callable ``(x, u) -> x⁺``
        Vectorized one-step map on broadcast arrays. It must be monotone in u for each x (true for
        the flow of any 1-D ODE ``dx/dt = u·h(x)`` or ``dx/dt = u``); otherwise use
        :func:`value_iteration_reference`.
    discount : float in (0, 1]
    tolerance, max_iterations, stable_sweeps, evaluation_sweeps
        As in :class:`SolverConfig`.
    """
    return _solve_one(_Banded, x_grid, inputs, state_cost, input_cost, next_state, discount, tolerance,
                      max_iterations, stable_sweeps, evaluation_sweeps)


def value_iteration_reference(
    x_grid: ArrayLike,
    inputs: ArrayLike,
    state_cost: ArrayLike,
    input_cost: ArrayLike,
    next_state: Callable[..., ArrayLike],
    *,
    discount: float = 1.0,
    tolerance: float = 1e-4,
    max_iterations: int = 2000,
    stable_sweeps: int = 2,
    evaluation_sweeps: int = 50,
) -> ValueIterationResult:
    """Plain NumPy version of :func:`value_iteration`: the full next-state table, every candidate.

    Same semantics and the same iteration; it needs no monotonicity and is the reference that the
    fast solver is tested and benchmarked against (memory n_x·n_u·20 bytes).
    """
    return _solve_one(_FullTable, x_grid, inputs, state_cost, input_cost, next_state, discount, tolerance,
                      max_iterations, stable_sweeps, evaluation_sweeps)


_BATCH_PAIRS = 12  # (zone, reference) pairs solved together: vectorized, and a modest memory


def solve_policies(
    zone_models: Sequence[ZoneModel],
    config: SolveConfig | None = None,
    progress: ProgressFn | None = None,
    *,
    method: str = "fast",
) -> PolicySet:
    """The optimal Kp(x) policy of every (zone, reference) pair by value iteration.

    Parameters
    ----------
    zone_models : sequence of ZoneModel
        From ``models.json`` (:func:`adaptforce.tissue.load_models`).
    config : SolveConfig, optional
        Grids, costs, time step, references and stopping rule (default: the paper's settings).
    progress : callable ``(done, total, message)``, optional
        Called after every Bellman sweep; ``done`` counts finished pairs.
    method : ``"fast"`` or ``"reference"``
        ``"reference"`` is the plain full-table NumPy solver (same result, slower; for checks).

    Returns
    -------
    PolicySet
        ``reachable`` is False for pairs whose equilibrium lies outside the depth grid; a
        :class:`UnreachableReferenceWarning` names them, with the fix.

    Raises
    ------
    InputError
        No zones, duplicate names, or a model that does not increase with depth.
    """
    cfg = config if config is not None else SolveConfig()
    if method not in ("fast", "reference"):
        raise ValueError(f"method must be 'fast' or 'reference', not {method!r}")
    zones = list(zone_models)
    if not zones:
        raise InputError("no zone models to solve")
    names = [z.name for z in zones]
    if len(set(names)) != len(names):
        raise InputError(f"duplicate zone names: {', '.join(sorted({n for n in names if names.count(n) > 1}))}")
    for z in zones:
        m = z.model
        if not (math.isfinite(m.a) and math.isfinite(m.b) and math.isfinite(m.c) and m.a * m.b < 0):
            raise InputError(f"zone {z.name!r}: model must be finite and increase with depth (a·b < 0), "
                             f"got a = {m.a:g}, b = {m.b:g}, c = {m.c:g}")
    cfg.check_models(zones)  # the grid may reach deeper than the fits did: the law must hold there
    grid, cost, sol = cfg.grid, cfg.cost, cfg.solver
    x, kp = grid.x_grid(), grid.kp_grid()
    refs = np.asarray(sol.references_N, dtype=float)
    dt, gamma = sol.time_step_s, sol.discount
    nz, nr, nx = len(zones), refs.size, x.size
    pairs = [(z, r) for z in range(nz) for r in range(nr)]
    reachable = np.array(
        [reference_reachable(zm.model, refs, grid.x_min_m, grid.x_max_m) for zm in zones], dtype=bool
    ).reshape(nz, nr)
    B = dt * cost.gain_weight * kp**2

    pol = np.zeros((nz, nr, nx), dtype=np.intp)
    J = np.zeros((nz, nr, nx))
    iterations = np.zeros((nz, nr), dtype=np.int64)
    converged = np.zeros((nz, nr), dtype=bool)
    reason = np.full((nz, nr), "", dtype=object)
    residual = np.zeros((nz, nr))
    n_eval = np.zeros((nz, nr), dtype=np.int64)
    finished = 0
    total = len(pairs)
    stats = {"candidates": 0, "outside_nodes": 0}
    if method == "fast":
        # Batches of neighbouring references, all zones at once. A batch places its bands from the
        # policies of the previous batch's last reference (that only saves the first search).
        per_batch = max(1, min(nr, round(_BATCH_PAIRS / nz)))
        steps = [[(z, int(r)) for r in chunk for z in range(nz)]
                 for chunk in np.array_split(np.arange(nr), math.ceil(nr / per_batch))]
    else:
        steps = [[pair] for pair in pairs]
    if progress is not None:
        progress(0, total, "starting")
    seeds: dict[tuple[int, int], NDArray[np.intp]] = {}
    for step, group in enumerate(steps):
        zs = [z for z, _ in group]
        rs = [r for _, r in group]
        flow_cls = _EulerFlow if sol.transition == "euler" else _TissueFlow
        flow = flow_cls([zones[z].model for z in zs], refs[rs], x, kp, dt)
        A = dt * cost.error_weight * flow.e**2
        if method == "fast":
            first = min(rs)
            prior = [seeds.get((z, first - 1)) for z in zs]
            seed = np.stack(prior) if all(s is not None for s in prior) else None
            engine: _Banded | _FullTable = _Banded(flow, A, B, gamma, seed_policy=seed)
        else:
            engine = _FullTable(flow, A, B, gamma)

        def on_sweep(newly: int, active: int, _s: int = step) -> None:
            nonlocal finished
            finished += newly
            if progress is not None:
                progress(finished, total, f"step {_s + 1}/{len(steps)}: {active} pairs iterating")

        r = _run(engine, gamma, sol.tolerance, sol.max_iterations, sol.stable_sweeps, sol.evaluation_sweeps,
                 on_sweep)
        for q, (z, ri) in enumerate(group):
            pol[z, ri], J[z, ri] = r.policy[q], r.cost_to_go[q]
            iterations[z, ri], converged[z, ri] = r.iterations[q], r.converged[q]
            reason[z, ri], residual[z, ri], n_eval[z, ri] = r.stop_reason[q], r.residual[q], r.evaluation_sweeps[q]
            seeds[(z, ri)] = r.policy[q]
        stats["candidates"] += int(engine.candidates)
        stats["outside_nodes"] += int(getattr(engine, "outside_nodes", 0))

    settings: dict[str, Any] = to_dict(cfg)
    settings["method"] = {
        "solver": method,
        "algorithm": "modified policy iteration: exact Bellman sweeps (minimum over every Kp) each followed "
                     "by up to evaluation_sweeps policy-evaluation sweeps",
        "next_state": "exact closed-form flow of dx/dt = Kp*(f_r - f(x)) over time_step_s"
                      if sol.transition == "exact" else
                      "explicit Euler step x + time_step_s*Kp*(f_r - f(x)) (sampled data, zero-order hold)",
        "interpolation": "linear in x between grid nodes; next states beyond the grid clamped to the end node",
        "stage_cost": "time_step_s * (error_weight*(f_r - f(x))^2 + gain_weight*Kp^2) at the start of the step",
        "ties": "smallest Kp",
        "stop": "span(J_new - J) <= tolerance and the policy unchanged for stable_sweeps Bellman sweeps, "
                "or max_iterations Bellman sweeps",
        "cost_to_go": "minimum subtracted (discount 1: J drifts by a constant per sweep)" if gamma == 1.0
                      else "discounted cost-to-go",
        "evaluation_sweeps_done": n_eval.tolist(),
        "q_evaluations": stats["candidates"],
        "nodes_searched_outside_band": stats["outside_nodes"],
    }
    ps = PolicySet(
        zones=tuple(names),
        models=tuple(z.model for z in zones),
        x_m=x,
        kp_grid=kp,
        references_N=refs,
        kp=kp[pol],
        cost_to_go=J,
        iterations=iterations,
        converged=converged,
        reachable=reachable,
        stop_reason=reason.astype(np.str_),
        settings=settings,
        bellman_residual=residual,
    )
    for message in ps.unreachable_messages():
        warnings.warn(message, UnreachableReferenceWarning, stacklevel=2)
    return ps
