"""The Bellman sweep on the grid: interpolation of J at the next state, and the full-table engine.

One batch of problems shares the state grid and the input grid. :func:`_cell` and
:func:`_interp_q` evaluate ``γ·J(x⁺)`` by linear interpolation (clamped to the grid ends);
:class:`_FullTable` is the plain reference engine, the minimum over every candidate of the full
next-state table. The fast engine is :class:`~adaptforce.value_iteration.banded._Banded`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .flow import _CallableFlow, _TissueFlow

# --------------------------------------------------------------------------------------
# The solver core: one batch of problems sharing the state grid and the input grid
# --------------------------------------------------------------------------------------


def _cell(s: NDArray[np.float64], n: int) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Grid cell and weight of fractional node positions ``s``, clamped to the grid ends.

    The interpolated value at ``s`` is ``J[idx] + w·(J[idx+1] − J[idx])``. ``s`` is overwritten.
    """
    np.clip(s, 0.0, n - 1.0, out=s)
    idx = s.astype(np.intp)  # floor, since s >= 0
    np.minimum(idx, n - 2, out=idx)
    s -= idx
    return idx, s


def _interp_q(
    Jc: NDArray[np.complex128], f: NDArray[np.intp], w: NDArray[np.float64], gamma: float
) -> NDArray[np.float64]:
    """``γ·(J[idx] + w·(J[idx+1] − J[idx]))`` from flat ``Jc = J + 1j·dJ`` (one gather for both values)."""
    z = np.take(Jc, f)
    q = w * z.imag
    q += z.real
    if gamma != 1.0:
        q *= gamma
    return q


def _complex_j(J: NDArray[np.float64]) -> NDArray[np.complex128]:
    """``J + 1j·(J[i+1] − J[i])`` per row, flattened (the last node's slope is never used)."""
    Jc = np.empty(J.shape, dtype=np.complex128)
    Jc.real = J
    Jc.imag[:, :-1] = np.diff(J, axis=1)
    Jc.imag[:, -1] = 0.0
    return Jc.reshape(-1)


class _FullTable:
    """Reference engine: the full next-state table of one problem, minimum over every candidate."""

    def __init__(
        self, flow: _TissueFlow | _CallableFlow, A: NDArray[np.float64], B: NDArray[np.float64], gamma: float
    ) -> None:
        if A.shape[0] != 1:
            raise ValueError("the full-table engine solves one problem at a time")
        N, M = A.shape[1], B.size
        self.flow, self.A, self.B, self.gamma = flow, A, B, gamma
        s = flow.frac(0, np.arange(N)[:, None], np.arange(M)[None, :])
        self.idx, self.w = _cell(s, N)
        self.AB = A[0][:, None] + B[None, :]
        self.candidates = 0

    def bellman(self, J: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
        Q = _interp_q(_complex_j(J), self.idx, self.w, self.gamma)
        Q += self.AB
        k = Q.argmin(axis=1)
        self.candidates += Q.size
        return Q[np.arange(Q.shape[0]), k][None, :], k[None, :]

    def select(self, keep: NDArray[np.bool_]) -> None:
        self.A = self.A[keep]

    def transition(self, pol: NDArray[np.intp]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        N = self.A.shape[1]
        return _cell(self.flow.frac(0, np.arange(N)[None, :], pol), N)
