"""The iteration and its stopping rule: modified policy iteration over a batch of problems.

Each exact Bellman sweep of an engine is followed by up to ``evaluation_sweeps`` sweeps that
evaluate the current greedy policy; a problem stops when the span of the change of J is at most
``tolerance`` and its policy has been stable for ``stable_sweeps`` Bellman sweeps
(:data:`STOP_POLICY_STABLE`), or after ``max_iterations`` sweeps (:data:`STOP_MAX_ITERATIONS`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .banded import _Banded
from .bellman import _FullTable

STOP_POLICY_STABLE = "policy-stable"
STOP_MAX_ITERATIONS = "max-iterations"


@dataclass
class _BatchResult:
    policy: NDArray[np.intp]
    cost_to_go: NDArray[np.float64]
    iterations: NDArray[np.int64]
    converged: NDArray[np.bool_]
    stop_reason: list[str]
    residual: NDArray[np.float64]
    evaluation_sweeps: NDArray[np.int64]


_ROUNDING = 1e-12  # relative floor of every tolerance: far above accumulated rounding (~1e-15)


def _run(
    engine: _FullTable | _Banded, gamma: float, tolerance: float, max_iterations: int, stable_sweeps: int,
    evaluation_sweeps: int, on_sweep: Callable[[int, int], None] | None = None,
) -> _BatchResult:
    """Modified policy iteration over the problems of ``engine`` until each meets its stop criterion.

    ``on_sweep(newly_finished, still_active)`` is called after every Bellman sweep.
    """
    P, N = engine.A.shape
    B = engine.B
    out = _BatchResult(
        policy=np.zeros((P, N), dtype=np.intp), cost_to_go=np.zeros((P, N)),
        iterations=np.zeros(P, dtype=np.int64), converged=np.zeros(P, dtype=bool), stop_reason=[""] * P,
        residual=np.zeros(P), evaluation_sweeps=np.zeros(P, dtype=np.int64),
    )
    rows = np.arange(P)
    J = np.zeros((P, N))
    prev = np.full((P, N), -1, dtype=np.intp)
    stable = np.zeros(P, dtype=np.int64)
    n_eval = np.zeros(P, dtype=np.int64)
    eval_tol = 1e-2 * tolerance
    it = 0
    while rows.size:
        it += 1
        if it == 1:  # J = 0: Q = A + B exactly, so the minimum is the cheapest input everywhere
            j0 = int(np.argmin(B))
            TJ, pol = engine.A + B[j0], np.full((rows.size, N), j0, dtype=np.intp)
        else:
            TJ, pol = engine.bellman(J)
        change = TJ - J
        hi, lo = change.max(axis=1), change.min(axis=1)
        residual = hi - lo
        stable = np.where((pol == prev).all(axis=1), stable + 1, 0)
        if gamma == 1.0:  # remove the uniform drift; J is defined up to a constant
            TJ -= TJ.min(axis=1, keepdims=True)
        # The tolerance is absolute [N²·s], with a floor at the rounding level of J itself (J can
        # reach 1e12 when a deep grid meets stiff tissue, where one ulp exceeds 1e-4).
        scale = np.abs(TJ).max(axis=1)
        done = (stable >= stable_sweeps) & (residual <= tolerance + _ROUNDING * scale)
        finished = done | (it >= max_iterations)
        for q in np.flatnonzero(finished):
            r = rows[q]
            out.policy[r], out.cost_to_go[r] = pol[q], TJ[q]
            if gamma < 1.0:
                # The span rule leaves J short of the fixed point by a near-uniform amount; the
                # MacQueen bounds put J* within J + γ/(1−γ)·[min, max] of the last change: take
                # the midpoint (within γ/(1−γ)·residual/2 of J*).
                out.cost_to_go[r] = TJ[q] + gamma / (1.0 - gamma) * 0.5 * (hi[q] + lo[q])
            out.iterations[r], out.converged[r], out.residual[r] = it, done[q], residual[q]
            out.stop_reason[r] = STOP_POLICY_STABLE if done[q] else STOP_MAX_ITERATIONS
            out.evaluation_sweeps[r] = n_eval[q]
        keep = ~finished
        if on_sweep is not None:
            on_sweep(int(finished.sum()), int(keep.sum()))
        if not keep.any():
            break
        if not keep.all():
            engine.select(keep)
            rows, TJ, pol, stable, n_eval = rows[keep], TJ[keep], pol[keep], stable[keep], n_eval[keep]
        J, prev = TJ, pol
        # Not after the first sweep: from J = 0 its greedy policy is the cheapest input everywhere,
        # and evaluating that policy would only inflate J far from the equilibrium.
        if evaluation_sweeps and it > 1:
            J, sweeps = _evaluate(engine, J, pol, B[pol], gamma, evaluation_sweeps, eval_tol)
            n_eval += sweeps
    return out


def _evaluate(
    engine: _FullTable | _Banded, J: NDArray[np.float64], pol: NDArray[np.intp], B_pol: NDArray[np.float64],
    gamma: float, sweeps: int, tol: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Up to ``sweeps`` sweeps of ``J ← c_π + γ·J(x⁺_π)`` per problem.

    A problem stops as soon as its change is a uniform shift to within ``tol`` (span), so the
    result of one problem does not depend on the others in the batch. Returns J and the sweeps
    done per problem.
    """
    fi, w = engine.transition(pol)
    fi1 = fi + 1
    c = engine.A + B_pol
    done = np.zeros(J.shape[0], dtype=bool)
    count = np.zeros(J.shape[0], dtype=np.int64)
    for _ in range(sweeps):
        lo = np.take(J, fi)
        nxt = np.take(J, fi1)
        nxt -= lo  # J[idx+1] − J[idx], exactly as in the Bellman sweep
        nxt *= w
        nxt += lo
        if gamma != 1.0:
            nxt *= gamma
        nxt += c
        change = nxt - J
        span = change.max(axis=1) - change.min(axis=1)
        if done.any():
            nxt[done] = J[done]
        J = nxt
        count += ~done
        done |= span <= tol + _ROUNDING * np.abs(nxt).max(axis=1)
        if done.all():
            break
    if gamma == 1.0:  # J is defined up to a constant: keep it near zero
        J = J - J.min(axis=1, keepdims=True)
    return J, count
