"""Optimal Kp(x) gain policies by value iteration (paper §II-C, §III-B).

System, input and cost
----------------------
- State: the indentation depth x [m] on a uniform grid (paper: [0, 0.02] m, 1001 nodes).
- Input: the gain Kp [m/(N·s)] on a grid (paper: [0, 1], 1000 values).
- Dynamics: ``dx/dt = Kp·(f_r − f(x))`` with the zone's tissue model ``f(x) = a·exp(−b·x) + c``.
- Cost: ``∫ a_e·(f_r − f(x))² + b_u·Kp² dt`` (paper: a_e = 1, b_u = 40), time step 0.03 s.

Semantics (those of Drake's ``FittedValueIteration``)
-----------------------------------------------------
One Bellman sweep computes, at every grid node x_i,
``J⁺(x_i) = min_j  dt·(a_e·e(x_i)² + b_u·Kp_j²) + γ·J(x⁺(x_i, Kp_j))`` where

1. ``x⁺`` is the **exact** state after one time step (:func:`exact_next_state`: the ODE is
   separable and has a closed form, so no integrator error); with ``[solver] transition =
   "euler"`` it is one explicit Euler step instead (:func:`euler_next_state`, the sampled-data
   loop; see :meth:`SolveConfig.latency_aware`);
2. ``J(x⁺)`` interpolates J linearly between the two grid nodes around x⁺; a next state beyond
   either end of the grid is clamped to the end node;
3. the stage cost is ``time_step × cost`` evaluated at the start of the step;
4. ties go to the smallest Kp.

Convergence
-----------
With discount γ = 1 no grid node sits exactly at the equilibrium, so the node nearest it pays a
small positive cost every step and J grows by that amount every sweep: J never converges, and
Drake stops only once that drift falls below its tolerance — often while the policy still changes.
This solver stops on a criterion that means convergence: the **span** (max − min) of the change
``J⁺ − J`` is at most ``tolerance`` (the change is a uniform drift, which moves no decision) and the
greedy policy has been the same for ``stable_sweeps`` consecutive Bellman sweeps. (The tolerance
has a floor of 1e-12·max|J|, the rounding level of J, so that huge costs can still converge.) It always stops
at ``max_iterations`` Bellman sweeps. ``stop_reason`` records which criterion ended each solve.
For γ = 1 the reported cost-to-go is shifted so that its minimum is 0 (the accumulated drift is
removed). For γ < 1 it is the discounted cost-to-go: the span rule leaves it short of the fixed
point by a nearly uniform amount, which the MacQueen bounds correct (J + γ/(1−γ)·the midpoint of
the last change, within γ/(1−γ)·tolerance/2 of the fixed point).

Algorithm (how it is fast)
--------------------------
Modified policy iteration: each Bellman sweep (the exact minimum over *all* Kp candidates) is
followed by up to ``evaluation_sweeps`` cheap sweeps that evaluate the current policy, which
converges the slow tail near the equilibrium without paying for the minimum over Kp every time.
It reaches the same fixed point as plain value iteration (γ < 1: the unique one).

The Bellman sweep never tabulates all 1001 × 1000 next states. Each node keeps a band of
candidate gains around its current optimum; the next state is monotone in Kp (it is the flow of a
1-D ODE for the time Kp·dt), so everything outside the band is bounded from below by
``min(dt·b_u·Kp²) + γ·min J`` over the depth range the excluded candidates can reach (a
range-minimum query on J). Where that bound does not exceed the band's minimum, the search goes
on beyond the band, in blocks of doubling width, until a bound excludes the rest. The minimum is
therefore exact, and equal to the plain full-table minimum of :func:`value_iteration_reference`.
The bands of a batch of references are placed from the previous batch's policies (speed only).
The policy-evaluation sweeps of a problem stop once their change is uniform to within
``tolerance``/100.

The container :class:`PolicySet` and its ``policies.npz`` format (DESIGN.md §4.5) are the
contract with the adaptation module and the controller.

Modules
-------
=====================  ==============================================================
module                 concept
=====================  ==============================================================
:mod:`.config`         ``[grid]``, ``[cost]``, ``[solver]``; the latency-aware variant
:mod:`.flow`           the exact and Euler next state, and as a grid position
:mod:`.reachability`   whether a reference is reachable inside the grid, and the fix
:mod:`.bellman`        interpolation of J at the next state; the full-table engine
:mod:`.banded`         the fast banded engine, certified by range-minimum bounds
:mod:`.iteration`      modified policy iteration and the stopping rule
:mod:`.solver`         :func:`value_iteration`, :func:`solve_policies`
:mod:`.policy_set`     :class:`PolicySet` and ``policies.npz``
=====================  ==============================================================

The file step (``models.json`` → ``policies.npz`` + Fig. 7) is
:func:`adaptforce.pipeline.solve.solve_and_save`; it is still served at this path.
"""

from __future__ import annotations

from .._compat import moved_names
from .bellman import _cell as _cell
from .config import LATENCY_AWARE_KP_MAX, PAPER_REFERENCES_N, CostConfig, GridConfig, SolveConfig, SolverConfig
from .flow import _EulerFlow as _EulerFlow
from .flow import _TissueFlow as _TissueFlow
from .flow import euler_next_state, exact_next_state
from .iteration import STOP_MAX_ITERATIONS, STOP_POLICY_STABLE
from .policy_set import POLICIES_SCHEMA_VERSION, PolicySet, load_policies
from .reachability import UnreachableReferenceWarning, reference_reachable
from .solver import ValueIterationResult, solve_policies, value_iteration, value_iteration_reference

__all__ = [
    "LATENCY_AWARE_KP_MAX",
    "PAPER_REFERENCES_N",
    "POLICIES_SCHEMA_VERSION",
    "STOP_MAX_ITERATIONS",
    "STOP_POLICY_STABLE",
    "CostConfig",
    "GridConfig",
    "PolicySet",
    "SolveConfig",
    "SolveOutput",
    "SolverConfig",
    "UnreachableReferenceWarning",
    "ValueIterationResult",
    "euler_next_state",
    "exact_next_state",
    "load_policies",
    "reference_reachable",
    "solve_and_save",
    "solve_policies",
    "value_iteration",
    "value_iteration_reference",
]

# The solve step that reads models.json, writes policies.npz and draws Fig. 7 lives in the
# pipeline layer now.
__getattr__ = moved_names(__name__, {"solve_and_save": "adaptforce.pipeline.solve",
                                     "SolveOutput": "adaptforce.pipeline.solve"})
