"""The one-step next state of ``dx/dt = Kp·(f_r − f(x))``: the exact flow and the Euler step.

:func:`exact_next_state` and :func:`euler_next_state` give the depth after one time step; the
flow classes give the same next state as a fractional position on the depth grid, which is what
the Bellman engines interpolate J at.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray

from ..tissue import TissueModel

# --------------------------------------------------------------------------------------
# The exact one-step flow of dx/dt = Kp·(f_r − a·exp(−b·x) − c)
# --------------------------------------------------------------------------------------

# Above this, exp(z) is evaluated in log form (it would overflow near z ≈ 709).
_LARGE_Z = 30.0


def _flow_coefficients(
    b: ArrayLike, g: ArrayLike, kp: ArrayLike, dt_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """The input-dependent part of the closed-form flow.

    With u = exp(b·x) the ODE is linear, ``du/dt = b·Kp·(g·u − a)``, g = f_r − c, so after a time
    step ``u⁺ = u + (u − a/g)·expm1(z)`` with ``z = b·g·Kp·dt``. Written in x:
    ``x⁺ = x + log1p(C·e)/b`` with e = f_r − f(x) and ``C = b·Kp·dt·expm1(z)/z`` (C = b·Kp·dt at
    z = 0, the limit g → 0). For z > 30 (which only happens when no depth reaches f_r, since then
    b·g > 0), ``x⁺ = x + (z + log(e/g))/b`` to double precision, without overflow.

    Returns
    -------
    C, z : arrays (broadcast shape)
        C is 0 where ``large``.
    large : bool array
    """
    b = np.asarray(b, dtype=float)
    z = b * np.asarray(g, dtype=float) * np.asarray(kp, dtype=float) * dt_s
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        small = np.abs(z) < 1e-9
        ratio = np.where(small, 1.0 + 0.5 * z, np.expm1(z) / np.where(small, 1.0, z))
        large = z > _LARGE_Z
        C = np.where(large, 0.0, b * np.asarray(kp, dtype=float) * dt_s * ratio)
    return C, z, large


def _flow_displacement(
    C: NDArray[np.float64], e: NDArray[np.float64], z: NDArray[np.float64], large: NDArray[np.bool_],
    g: ArrayLike, inv_b: ArrayLike,
) -> NDArray[np.float64]:
    """One-step displacement ``x⁺ − x`` times b, divided back: see :func:`_flow_coefficients`.

    ``inv_b`` may carry an extra scale (1/(b·h) gives the displacement in grid steps).
    """
    with np.errstate(divide="ignore"):
        # C·e > −1 for the exact flow (u⁺ stays positive); the clip only absorbs rounding.
        d = np.log1p(np.maximum(C * e, -1.0)) * inv_b
        if np.any(large):
            with np.errstate(invalid="ignore"):
                ratio = np.maximum(e / np.asarray(g, dtype=float), np.finfo(float).tiny)
            d = np.where(large, (z + np.log(ratio)) * inv_b, d)
    return d


def exact_next_state(
    model: TissueModel, reference_N: ArrayLike, x_m: ArrayLike, kp: ArrayLike, dt_s: float
) -> NDArray[np.float64]:
    """Depth after one time step of ``dx/dt = Kp·(f_r − f(x))``, from the closed-form flow.

    Exact for every sign case of the model ``f(x) = a·exp(−b·x) + c``: a reachable reference
    (the state approaches the equilibrium ``f(x*) = f_r`` and never crosses it), a reference the
    model never reaches (the state runs away, logarithmically in u = exp(b·x)), ``f_r = c``
    (the limit g → 0), and Kp = 0 (no motion).

    Parameters
    ----------
    model : TissueModel
    reference_N : array_like
        Reference force(s) f_r [N].
    x_m : array_like
        Depth(s) at the start of the step [m].
    kp : array_like
        Gain(s) [m/(N·s)]; all arguments broadcast.
    dt_s : float
        Time step [s].

    Returns
    -------
    ndarray
        Depth at the end of the step [m]; ±inf only if the exact state leaves any float range.
    """
    fr = np.asarray(reference_N, dtype=float)
    x = np.asarray(x_m, dtype=float)
    g = fr - model.c
    C, z, large = _flow_coefficients(model.b, g, kp, dt_s)
    e = fr - model.force(x)
    return x + _flow_displacement(C, e, z, large, g, 1.0 / model.b)


def euler_next_state(
    model: TissueModel, reference_N: ArrayLike, x_m: ArrayLike, kp: ArrayLike, dt_s: float
) -> NDArray[np.float64]:
    """Depth after one explicit Euler step: ``x + dt·Kp·(f_r − f(x))`` [m].

    The sampled-data loop with a zero-order hold: the velocity ``Kp·(f_r − f(x))`` is computed
    from the force at the start of the step and held for ``dt``. Unlike the exact flow it can
    step past the equilibrium (when ``Kp·s_sec·dt > 1``, s_sec the secant stiffness to it), which
    is what makes a policy solved with it respect a loop latency (see
    :meth:`SolveConfig.latency_aware`). Arguments broadcast, as in :func:`exact_next_state`.
    """
    x = np.asarray(x_m, dtype=float)
    return x + dt_s * np.asarray(kp, dtype=float) * (np.asarray(reference_N, dtype=float) - model.force(x))


# --------------------------------------------------------------------------------------
# The next state as a fractional position on the depth grid (what the engines interpolate at)
# --------------------------------------------------------------------------------------


class _TissueFlow:
    """Fractional grid position of the exact next state, for P (zone, reference) pairs."""

    def __init__(
        self, models: Sequence[TissueModel], references_N: Sequence[float], x: NDArray[np.float64],
        kp: NDArray[np.float64], dt_s: float,
    ) -> None:
        a = np.array([m.a for m in models], dtype=float)
        b = np.array([m.b for m in models], dtype=float)
        c = np.array([m.c for m in models], dtype=float)
        fr = np.asarray(references_N, dtype=float)
        h = (x[-1] - x[0]) / (len(x) - 1)
        self.N, self.M = len(x), len(kp)
        self.g = fr - c
        # The force error at every node: same expression as TissueModel.force.
        self.e = fr[:, None] - (a[:, None] * np.exp(-b[:, None] * x[None, :]) + c[:, None])
        self.C, self.z, self.large, self.inv_bh = self._coefficients(b, kp, dt_s, h)
        self.has_large = bool(self.large.any())
        self._windows: dict[int, tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]] = {}

    def _coefficients(self, b: NDArray[np.float64], kp: NDArray[np.float64], dt_s: float, h: float) -> tuple[
            NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
        """The per-(row, input) coefficients C, z, large of the displacement, and 1/(b·h) per row."""
        C, z, large = _flow_coefficients(b[:, None], self.g[:, None], kp[None, :], dt_s)
        return C, z, large, 1.0 / (b * h)

    def _displacement(
        self, C: NDArray[np.float64], e: NDArray[np.float64], p: NDArray[np.intp],
        z: Callable[[], NDArray[np.float64]], large: Callable[[], NDArray[np.bool_]],
    ) -> NDArray[np.float64]:
        if self.has_large:
            return _flow_displacement(C, e, z(), large(), self.g[p], self.inv_bh[p])
        d = C * e
        np.maximum(d, -1.0, out=d)  # C·e > −1 for the exact flow; this only absorbs rounding
        with np.errstate(divide="ignore"):
            np.log1p(d, out=d)
        d *= self.inv_bh[p]
        return d

    def frac(self, p: ArrayLike, i: ArrayLike, j: ArrayLike) -> NDArray[np.float64]:
        """Position of x⁺(x_i, Kp_j) in grid steps (unclipped) for flow rows p; arguments broadcast."""
        p, i, j = np.asarray(p), np.asarray(i), np.asarray(j)
        pj = p * self.M + j
        C = np.take(self.C, pj)
        e = np.take(self.e, p * self.N + i)
        d = self._displacement(C, e, p, lambda: np.take(self.z, pj), lambda: np.take(self.large, pj))
        return i + d

    def _window(self, W: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        if W not in self._windows:
            if len(self._windows) > 16:
                self._windows.clear()
            self._windows[W] = tuple(sliding_window_view(a, W, axis=1) for a in (self.C, self.z, self.large))
        return self._windows[W]

    def frac_window(self, p: NDArray[np.intp], i: NDArray[np.intp], start: NDArray[np.intp],
                    W: int) -> NDArray[np.float64]:
        """``frac`` at inputs ``start .. start+W−1`` of nodes (p, i) (1-D): shape (n, W).

        Uses sliding-window views: copying W contiguous values per node is much cheaper than a gather.
        """
        Cw, zw, lw = self._window(W)
        e = np.take(self.e, p * self.N + i)[:, None]
        d = self._displacement(Cw[p, start], e, p[:, None], lambda: zw[p, start], lambda: lw[p, start])
        d += i[:, None]
        return d

    def frac_cols(self, p: NDArray[np.intp], i: NDArray[np.intp], cols: NDArray[np.intp]) -> NDArray[np.float64]:
        """``frac`` at the same inputs ``cols`` for every node (p, i) (1-D): shape (n, len(cols))."""
        e = np.take(self.e, p * self.N + i)[:, None]
        d = self._displacement(self.C[:, cols][p], e, p[:, None], lambda: self.z[:, cols][p],
                               lambda: self.large[:, cols][p])
        d += i[:, None]
        return d


class _EulerFlow(_TissueFlow):
    """Fractional grid position of the Euler step ``x + dt·Kp·e(x)`` (:func:`euler_next_state`).

    Same interface as the exact flow; the displacement is linear in Kp (so monotone, as the
    banded Bellman sweep requires), in grid steps ``C·e/h`` with ``C = Kp·dt``.
    """

    def _coefficients(self, b: NDArray[np.float64], kp: NDArray[np.float64], dt_s: float, h: float) -> tuple[
            NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
        # C = Kp·dt on every row; the displacement is C·e/h (no log, no large-step branch).
        P = b.size
        C = np.repeat((kp * dt_s)[None, :], P, axis=0)
        return C, np.zeros_like(C), np.zeros(C.shape, dtype=bool), np.full(P, 1.0 / h)

    def _displacement(
        self, C: NDArray[np.float64], e: NDArray[np.float64], p: NDArray[np.intp],
        z: Callable[[], NDArray[np.float64]], large: Callable[[], NDArray[np.bool_]],
    ) -> NDArray[np.float64]:
        d = C * e
        d *= self.inv_bh[p]
        return d


class _CallableFlow:
    """Fractional grid position of a user-supplied one-step map ``next_state(x, u)`` (one problem)."""

    def __init__(self, x: NDArray[np.float64], u: NDArray[np.float64], next_state: Callable[..., ArrayLike]) -> None:
        self.x, self.u, self.fn = x, u, next_state
        self.h = (x[-1] - x[0]) / (len(x) - 1)

    def frac(self, p: ArrayLike, i: ArrayLike, j: ArrayLike) -> NDArray[np.float64]:
        i_b, j_b = np.broadcast_arrays(np.asarray(i), np.asarray(j))
        xi = self.x[i_b]
        xn = np.asarray(self.fn(xi, self.u[j_b]), dtype=float)
        if xn.shape != xi.shape or np.any(np.isnan(xn)):
            raise ValueError("next_state(x, u) must return a NaN-free array of the broadcast shape of x and u")
        with np.errstate(invalid="ignore"):
            return i_b + (xn - xi) / self.h

    def frac_window(self, p: NDArray[np.intp], i: NDArray[np.intp], start: NDArray[np.intp],
                    W: int) -> NDArray[np.float64]:
        return self.frac(p[:, None], i[:, None], start[:, None] + np.arange(W)[None, :])

    def frac_cols(self, p: NDArray[np.intp], i: NDArray[np.intp], cols: NDArray[np.intp]) -> NDArray[np.float64]:
        return self.frac(p[:, None], i[:, None], cols[None, :])
