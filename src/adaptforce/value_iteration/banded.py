"""The fast Bellman engine: exact sweeps over a band of candidate gains per node, certified by bounds.

The next state is monotone in Kp, so the candidates outside a node's band are bounded from below
by a range-minimum query on J (:class:`_RangeMin`) over the depths they can reach; where that
bound does not exceed the band's minimum, the search goes on beyond the band. The minimum is
exact: the same as that of the full-table engine (:class:`~adaptforce.value_iteration.bellman._FullTable`).
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from .bellman import _cell, _complex_j, _interp_q
from .flow import _CallableFlow, _TissueFlow


def _node_range(s1: NDArray[np.float64], s2: NDArray[np.float64], n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Nodes whose values can enter an interpolation anywhere between positions s1 and s2.

    Widened by one node on each side so that rounding in the flow can never make a bound invalid.
    """
    lo = np.clip(np.minimum(s1, s2), 0.0, n - 1.0)
    hi = np.clip(np.maximum(s1, s2), 0.0, n - 1.0)
    a = np.maximum(lo.astype(np.intp) - 1, 0)
    b = np.minimum(hi.astype(np.intp) + 2, n - 1)
    return a, b


class _RangeMin:
    """Range-minimum queries on each row of J (a sparse table: O(1) per query)."""

    def __init__(self, J: NDArray[np.float64]) -> None:
        P, N = J.shape
        levels = max(1, int(N).bit_length())
        st = np.full((levels, P, N), np.inf)
        st[0] = J
        for k in range(1, levels):
            width = N - (1 << k) + 1
            if width <= 0:
                break
            half = 1 << (k - 1)
            np.minimum(st[k - 1, :, :width], st[k - 1, :, half:half + width], out=st[k, :, :width])
        self._flat = st.reshape(-1)
        self._P, self._N = P, N
        self._log2 = np.zeros(N + 1, dtype=np.intp)
        self._log2[1:] = np.floor(np.log2(np.arange(1, N + 1))).astype(np.intp)

    def __call__(self, p: NDArray[np.intp], a: NDArray[np.intp], b: NDArray[np.intp]) -> NDArray[np.float64]:
        """min J[p, a..b] (inclusive, a <= b)."""
        k = self._log2[b - a + 1]
        base = (k * self._P + p) * self._N
        return np.minimum(self._flat[base + a], self._flat[base + b - (1 << k) + 1])


class _Banded:
    """Fast engine: exact Bellman sweeps over a band of candidates per node, certified by bounds.

    Node n = p·N + i keeps the band of inputs ``lo[n] .. lo[n]+W−1``. Since the next state is
    monotone in the input, the inputs left of the band reach depths between x⁺(input 0) and
    x⁺(lo−1), so their Q is at least ``A + min(B[:lo]) + γ·min J`` over the nodes of that depth
    range; likewise right of the band. Where a bound does not exceed the band minimum, the search
    goes on beyond the band in blocks of doubling width until a bound prunes the rest.
    """

    _LEFT_SHARE = 0.6  # optimal inputs need a wider margin below than above (measured)

    def __init__(
        self, flow: _TissueFlow | _CallableFlow, A: NDArray[np.float64], B: NDArray[np.float64], gamma: float,
        seed_policy: NDArray[np.intp] | None = None,
    ) -> None:
        """``seed_policy`` (P, N): place the bands around a neighbouring solution.

        That only saves the first search; the result does not depend on it.
        """
        self.flow, self.B, self.gamma = flow, B, gamma
        self.A = np.ascontiguousarray(A)
        P, N = A.shape
        M = B.size
        self.N, self.M = N, M
        self.pid = np.arange(P)
        self.Bpre = np.minimum.accumulate(B)
        self.Bsuf = np.minimum.accumulate(B[::-1])[::-1]
        self._index_nodes()
        self.s_first = flow.frac(self.pid[self.node_p], self.node_i, 0)
        self.s_last = flow.frac(self.pid[self.node_p], self.node_i, M - 1)
        self.W = 0  # no bands yet: the first Bellman sweep on a non-constant J places them
        self.lo = np.zeros(P * N, dtype=np.intp)
        self.candidates = 0  # statistics: Q evaluations and nodes searched beyond their band
        self.outside_nodes = 0
        if seed_policy is not None:
            self._size_and_place(np.asarray(seed_policy).reshape(-1))

    def _index_nodes(self) -> None:
        P, N = self.A.shape
        self.node_p, self.node_i = np.divmod(np.arange(P * N), N)

    # -- band tables ------------------------------------------------------------------
    def _allocate(self) -> None:
        n, W = self.lo.size, self.W
        self.fi = np.empty((n, W), dtype=np.intp)
        self.w = np.empty((n, W))
        self.AB = np.empty((n, W))
        self.sL = np.empty(n)
        self.sR = np.empty(n)
        self._build(None)

    def _build(self, nodes: NDArray[np.intp] | None) -> None:
        """(Re)compute the band tables of ``nodes`` (None: all) from ``self.lo``."""
        N, M, W = self.N, self.M, self.W
        Bw = sliding_window_view(self.B, W)
        Af = self.A.reshape(-1)
        total = self.lo.size if nodes is None else nodes.size
        for q in _blocks(total, max(1, 1_000_000 // W)):
            n: slice | NDArray[np.intp] = q if nodes is None else nodes[q]  # slices write faster than index arrays
            p, i, lo = self.node_p[n], self.node_i[n], self.lo[n]
            rows = self.pid[p]
            idx, w = _cell(self.flow.frac_window(rows, i, lo, W), N)
            idx += (p * N)[:, None]
            self.fi[n], self.w[n] = idx, w
            self.AB[n] = Af[n][:, None] + Bw[lo]
            hi = lo + W
            self.sL[n] = np.where(lo > 0, self.flow.frac(rows, i, np.maximum(lo - 1, 0)), self.s_first[n])
            self.sR[n] = np.where(hi < M, self.flow.frac(rows, i, np.minimum(hi, M - 1)), self.s_last[n])

    def select(self, keep: NDArray[np.bool_]) -> None:
        """Drop the problems that have finished."""
        N = self.N
        rows = np.flatnonzero(keep)
        nodes = (rows[:, None] * N + np.arange(N)[None, :]).reshape(-1)
        shift = np.repeat((np.arange(rows.size) - rows) * N, N)[:, None]
        self.fi = self.fi[nodes] + shift
        for name in ("w", "AB", "sL", "sR", "s_first", "s_last", "lo"):
            setattr(self, name, getattr(self, name)[nodes])
        self.A, self.pid = self.A[rows], self.pid[rows]
        self._index_nodes()

    # -- evaluation -------------------------------------------------------------------
    def _q_window(self, Jc: NDArray[np.complex128], nodes: NDArray[np.intp], start: NDArray[np.intp],
                  W: int) -> NDArray[np.float64]:
        """Exact Q at inputs ``start .. start+W−1`` of ``nodes``, computed on the fly: (n, W)."""
        p, i = self.node_p[nodes], self.node_i[nodes]
        idx, w = _cell(self.flow.frac_window(self.pid[p], i, start, W), self.N)
        idx += (p * self.N)[:, None]
        Q = _interp_q(Jc, idx, w, self.gamma)
        Q += self.A.reshape(-1)[nodes][:, None] + sliding_window_view(self.B, W)[start]
        self.candidates += Q.size
        return Q

    def _q_cols(
        self, Jc: NDArray[np.complex128], nodes: NDArray[np.intp], cols: NDArray[np.intp]
    ) -> NDArray[np.float64]:
        """Exact Q at the inputs ``cols`` (the same for all) of ``nodes``: (n, len(cols))."""
        p, i = self.node_p[nodes], self.node_i[nodes]
        idx, w = _cell(self.flow.frac_cols(self.pid[p], i, cols), self.N)
        idx += (p * self.N)[:, None]
        Q = _interp_q(Jc, idx, w, self.gamma)
        Q += self.A.reshape(-1)[nodes][:, None] + self.B[cols][None, :]
        self.candidates += Q.size
        return Q

    def _bound_open(self, rmq: _RangeMin, nodes: NDArray[np.intp], s_near: NDArray[np.float64],
                    s_far: NDArray[np.float64], bmin: NDArray[np.float64], U: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether inputs reaching depths between s_near and s_far may be as good as U."""
        a, b = _node_range(s_near, s_far, self.N)
        A = np.take(self.A, nodes)
        tail = self.gamma * rmq(self.node_p[nodes], a, b)
        bound = A + bmin + tail
        # A bound equal to U must not prune (a tie may sit at a smaller input). The slack covers
        # the rounding of Q and of the bound: a few ulps of their terms (1e-13 is ~450 ulps).
        slack = 1e-13 * (np.abs(A) + np.abs(bmin) + np.abs(tail) + np.abs(U)) + 1e-300
        return bound <= U + slack

    def _certify(self, rmq: _RangeMin, nodes: NDArray[np.intp],
                 U: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Where an input left (resp. right) of the band may be as good as the band minimum U."""
        lo = self.lo[nodes]
        bad_l = np.zeros(nodes.size, dtype=bool)
        bad_r = np.zeros(nodes.size, dtype=bool)
        q = np.flatnonzero(lo > 0)
        if q.size:
            n = nodes[q]
            bad_l[q] = self._bound_open(rmq, n, self.sL[n], self.s_first[n], self.Bpre[lo[q] - 1], U[q])
        q = np.flatnonzero(lo + self.W < self.M)
        if q.size:
            n = nodes[q]
            bad_r[q] = self._bound_open(rmq, n, self.sR[n], self.s_last[n], self.Bsuf[lo[q] + self.W], U[q])
        return bad_l, bad_r

    def _gallop(self, Jc: NDArray[np.complex128], rmq: _RangeMin, nodes: NDArray[np.intp], left: bool,
                U: NDArray[np.float64], pol: NDArray[np.intp]) -> None:
        """Search ``nodes`` beyond one side of their band until a bound prunes the rest.

        Blocks of doubling width are evaluated exactly next to the band; after each block the rest
        of that side is bounded as in :meth:`_certify`. Updates the flat U and pol in place (ties go
        to the smaller input).
        """
        M = self.M
        edge = self.lo[nodes] if left else self.lo[nodes] + self.W
        step = max(8, self.W // 2)
        while nodes.size:
            # A window of `width` inputs next to the band; near the ends of the input grid it is
            # shifted to overlap inputs already evaluated, which is harmless (ties are resolved
            # towards the smaller input either way).
            width = min(step, M)
            start = np.maximum(edge - width, 0) if left else np.minimum(edge, M - width)
            j = start[:, None] + np.arange(width)[None, :]
            Q = self._q_window(Jc, nodes, start, width)
            k = Q.argmin(axis=1)
            best = Q[np.arange(nodes.size), k]
            # The left side holds smaller inputs than anything seen so far, so it wins ties.
            take = best <= U[nodes] if left else best < U[nodes]
            U[nodes[take]] = best[take]
            pol[nodes[take]] = j[take, k[take]]
            edge = start if left else start + width
            rest = edge > 0 if left else edge < M
            nodes, edge = nodes[rest], edge[rest]
            if not nodes.size:
                break
            p, i = self.pid[self.node_p[nodes]], self.node_i[nodes]
            if left:
                near, far, bmin = self.flow.frac(p, i, edge - 1), self.s_first[nodes], self.Bpre[edge - 1]
            else:
                near, far, bmin = self.flow.frac(p, i, edge), self.s_last[nodes], self.Bsuf[edge]
            still = self._bound_open(rmq, nodes, near, far, bmin, U[nodes])
            nodes, edge = nodes[still], edge[still]
            step *= 2

    def _search(self, Jc: NDArray[np.complex128], nodes: NDArray[np.intp]) -> NDArray[np.intp]:
        """Best input of a coarse-to-fine exact search (strides 32, 8, 1): only used to place bands."""
        M = self.M
        best = np.empty(nodes.size, dtype=np.intp)
        coarse = np.unique(np.r_[np.arange(0, M, 32), M - 1])
        for q in _blocks(nodes.size, max(1, 1_000_000 // coarse.size)):
            n = nodes[q]
            b = coarse[self._q_cols(Jc, n, coarse).argmin(axis=1)]
            # Within ±32 at stride 8 (gathered inputs), then within ±8 at stride 1 (a window).
            offs = np.arange(-32, 33, 8)
            cand = np.clip(b[:, None] + offs[None, :], 0, M - 1)
            b = cand[np.arange(n.size), self._evaluate_inputs(Jc, n, cand).argmin(axis=1)]
            width = min(17, M)
            start = np.clip(b - 8, 0, M - width)
            best[q] = start + self._q_window(Jc, n, start, width).argmin(axis=1)
        return best

    def _evaluate_inputs(self, Jc: NDArray[np.complex128], nodes: NDArray[np.intp],
                         j: NDArray[np.intp]) -> NDArray[np.float64]:
        """Exact Q at arbitrary inputs j (n, k) of ``nodes`` (a gather per candidate: use sparingly)."""
        p, i = self.node_p[nodes], self.node_i[nodes]
        idx, w = _cell(self.flow.frac(self.pid[p][:, None], i[:, None], j), self.N)
        idx += (p * self.N)[:, None]
        Q = _interp_q(Jc, idx, w, self.gamma)
        Q += np.take(self.A, nodes)[:, None] + self.B[j]
        self.candidates += Q.size
        return Q

    def _first_placement(self, Jc: NDArray[np.complex128]) -> None:
        """Centre the bands on a coarse-to-fine search of the optimum at every 4th node.

        The optimal input varies smoothly with depth, so the other nodes take interpolated
        centres; where that is off, the bounds send the search on beyond the band.
        """
        P, N = self.A.shape
        sample = np.unique(np.r_[np.arange(0, N, 4), N - 1])
        nodes = (np.arange(P)[:, None] * N + sample[None, :]).reshape(-1)
        found = self._search(Jc, nodes).reshape(P, sample.size)
        center = np.stack([np.interp(np.arange(N), sample, f) for f in found])
        self._size_and_place(np.rint(center).astype(np.intp).reshape(-1))

    def _size_and_place(self, center: NDArray[np.intp]) -> None:
        """Size the bands from the (expected) optimal inputs and centre them there.

        The width is only a guess: on the paper's problem the optimum needed margins of about 0.25
        (below) and 0.17 (above) times its index, so the band spans 0.45 times the largest index.
        :meth:`bellman` widens it when the bounds ask for more.
        """
        self.W = int(min(self.M, max(16, 8 + 0.45 * np.percentile(center, 99))))
        self.lo = np.clip(center - int(self._LEFT_SHARE * self.W), 0, self.M - self.W)
        self._allocate()

    def _place(self, nodes: NDArray[np.intp], center: NDArray[np.intp]) -> None:
        self.lo[nodes] = np.clip(center - int(self._LEFT_SHARE * self.W), 0, self.M - self.W)
        self._build(nodes)

    def _q_band(self, Jc: NDArray[np.complex128], nodes: slice | NDArray[np.intp]) -> NDArray[np.float64]:
        Q = _interp_q(Jc, self.fi[nodes], self.w[nodes], self.gamma)
        Q += self.AB[nodes]
        self.candidates += Q.size
        return Q

    def bellman(self, J: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
        """One exact Bellman sweep: ``(TJ, policy index)``, both (P, N)."""
        P, N, M = J.shape[0], self.N, self.M
        work0 = self.candidates
        Jc = _complex_j(J)
        if self.W == 0:
            self._first_placement(Jc)
        W = self.W
        Q = self._q_band(Jc, slice(None))
        k = Q.argmin(axis=1)
        U = Q[np.arange(k.size), k]
        pol = self.lo + k
        del Q
        rmq = _RangeMin(J)
        every = np.arange(P * N)
        bad_l, bad_r = self._certify(rmq, every, U)
        bad = np.flatnonzero(bad_l | bad_r)
        bad_l, bad_r = bad_l[bad], bad_r[bad]
        if bad.size > P * N // 2:  # most bands are misplaced (the first sweeps): move them by a coarse search
            self._place(bad, self._search(Jc, bad))
            Qb = self._q_band(Jc, bad)
            kb = Qb.argmin(axis=1)
            U[bad] = Qb[np.arange(bad.size), kb]
            pol[bad] = self.lo[bad] + kb
            bad_l, bad_r = self._certify(rmq, bad, U[bad])
            still = bad_l | bad_r
            bad, bad_l, bad_r = bad[still], bad_l[still], bad_r[still]
        if bad.size:  # search on beyond the failing side of the band, exactly
            self.outside_nodes += bad.size
            self._gallop(Jc, rmq, bad[bad_l], True, U, pol)
            self._gallop(Jc, rmq, bad[bad_r], False, U, pol)
        band_work = P * N * W
        if self.candidates - work0 - band_work > 0.25 * band_work and W < M:
            # The band is too narrow for this problem: widen it, centred on the new policy.
            self.W = min(M, int(1.5 * W) + 1)
            self.lo = np.clip(pol - int(self._LEFT_SHARE * self.W), 0, M - self.W)
            self._allocate()
        else:
            # Re-center the bands whose optimum came near an edge (or left the band).
            off = pol - self.lo
            left = int(self._LEFT_SHARE * W)
            near = ((off < left // 2) & (self.lo > 0)) | ((off > W - 1 - (W - 1 - left) // 2) & (self.lo + W < M))
            near |= (off < 0) | (off >= W)
            moved = np.flatnonzero(near)
            if moved.size:
                self._place(moved, pol[moved])
        return U.reshape(P, N), pol.reshape(P, N)

    def transition(self, pol: NDArray[np.intp]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Flat next-state cell (into J.ravel()) and weight of the policy ``pol`` (P, N)."""
        P, N = pol.shape
        idx, w = _cell(self.flow.frac(self.pid[self.node_p], self.node_i, pol.reshape(-1)), N)
        idx += self.node_p * N
        return idx.reshape(P, N), w.reshape(P, N)


def _blocks(n: int, size: int) -> list[slice]:
    return [slice(s, min(n, s + size)) for s in range(0, n, size)]
