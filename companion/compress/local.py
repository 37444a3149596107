"""Local search over knot subsets: remove, add and shift-a-knot moves, best-improvement, with the whole
neighbourhood evaluated in one batched, windowed call and every accepted step checked exactly.

References: knot removal for splines (Lyche & Moerken 1987, "Knot removal for parametric B-spline curves
and surfaces"); best-improvement local search and iterated local search (Lourenco, Martin & Stuetzle,
"Iterated Local Search", Handbook of Metaheuristics 2003).

A move changes one knot: ``remove`` drops a kept row (Phi changes by the error change - a_k), ``add``
keeps one more row (+ a_k), ``shift`` moves a kept row to another row between its two neighbours,
``merge`` replaces two neighbouring kept rows by one row between their outer neighbours (- a_k). Its
effect on eq. (33) is predicted by ``CompressionProblem.window_errors`` on a window of ``window`` knots
either side, clamped to the current spline's slopes. All improving moves whose windows do not overlap
are applied together; the result is evaluated exactly and kept only if Phi really fell (otherwise the
single best move is tried alone).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from companion.compress.problem import CompressionProblem

log = logging.getLogger(__name__)

WINDOW = 6  # knots either side of a move; the spline's memory decays ~0.27 per knot
MOVES = ("remove", "add", "shift", "merge")
IMPROVEMENT_TOL = 1e-9  # smallest predicted gain in Phi that counts as an improvement
MAX_CANDIDATES_PER_CALL = 20_000  # keeps one windowed batch within a few tens of MB
MAX_SEGMENT_ROWS = 10  # segment moves enumerate up to 2^10 subsets of the rows between two anchors


@dataclass
class SearchState:
    """A subset with its exact Phi, per-point error terms and spline slopes at its knots."""

    mask: np.ndarray
    phi: float
    errors: np.ndarray
    slopes: np.ndarray

    @property
    def knots(self) -> np.ndarray:
        return np.flatnonzero(self.mask)


@dataclass
class Moves:
    """A batch of candidate moves. Candidate c re-fits the window of knot positions [qa, qb] after
    removing the knots at positions r0..r1 (none when r1 < r0) and keeping the rows
    ``rows[start[c] : start[c] + count[c]]``; ``delta`` is the predicted change of Phi."""

    qa: np.ndarray
    qb: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    start: np.ndarray
    count: np.ndarray
    rows: np.ndarray
    delta: np.ndarray

    def inserted(self, c: int) -> np.ndarray:
        return self.rows[self.start[c] : self.start[c] + self.count[c]]


class LocalSearch:
    def __init__(self, problem: CompressionProblem, window: int = WINDOW, moves=MOVES, segment_sizes=()) -> None:
        unknown = set(moves) - set(MOVES)
        if unknown:
            raise ValueError(f"unknown moves {sorted(unknown)}")
        self.problem = problem
        self.window = int(window)
        self.moves = tuple(moves)
        self.segment_sizes = tuple(segment_sizes)

    def state(self, mask) -> SearchState:
        phi, errors, slopes = self.problem.exact_state(mask)
        return SearchState(np.asarray(mask, dtype=bool).copy(), phi, errors, slopes)

    # --- neighbourhood ----------------------------------------------------------------------------
    def neighbourhood(self, st: SearchState, active: np.ndarray | None = None) -> Moves:
        """All moves whose anchor row (dropped or inserted) is ``active`` (all rows by default),
        with their predicted change of Phi."""
        knots = st.knots
        K = knots.size
        W = self.window
        a_k = self.problem.weights.a_k
        parts = []  # (qa, qb, r0, r1, inserted rows (ragged: count, flat rows), penalty)
        interior = np.arange(1, K - 1)
        if active is not None:
            interior = interior[active[knots[interior]]]
        if "remove" in self.moves and interior.size:
            parts.append((interior - W, interior + W, interior, interior, _no_rows(interior.size), -a_k))
        if "shift" in self.moves and interior.size:
            q, j = _rows_between(knots, interior, interior - 1, interior + 1)
            parts.append((q - W, q + W, q, q, (np.ones(q.size, dtype=int), j), 0.0))
        if "merge" in self.moves:
            pair = interior[interior < K - 2]
            q, j = _rows_between(knots, pair, pair - 1, pair + 2)
            parts.append((q - W, q + 1 + W, q, q + 1, (np.ones(q.size, dtype=int), j), -a_k))
        if "add" in self.moves:
            j = np.flatnonzero(~st.mask)
            if active is not None:
                j = j[active[j]]
            q = np.cumsum(st.mask)[j] - 1  # the kept row before j
            parts.append((q - W + 1, q + W, q + 1, q, (np.ones(j.size, dtype=int), j), a_k))
        for m in self.segment_sizes:
            parts.extend(_segment_moves(knots, m, W, a_k, active))
        return self._predict(st, parts)

    def _predict(self, st: SearchState, parts) -> Moves:
        knots = st.knots
        K = knots.size
        if not parts:
            empty = np.zeros(0, dtype=int)
            return Moves(empty, empty, empty, empty, empty, empty, empty, np.zeros(0))
        qa, qb, r0, r1 = (np.concatenate([p[i] for p in parts]) for i in range(4))
        count = np.concatenate([p[4][0] for p in parts])
        rows = np.concatenate([p[4][1] for p in parts])
        start = np.cumsum(count) - count
        np.clip(qa, 0, K - 1, out=qa)
        np.clip(qb, 0, K - 1, out=qb)
        penalty = np.concatenate([np.broadcast_to(p[5], p[0].shape) for p in parts])
        delta = np.empty(qa.size)
        cum = np.concatenate([[0.0], np.cumsum(st.errors)])
        for lo in range(0, qa.size, MAX_CANDIDATES_PER_CALL):
            sl = slice(lo, lo + MAX_CANDIDATES_PER_CALL)
            first = start[sl][0] if qa[sl].size else 0
            last = start[sl][-1] + count[sl][-1] if qa[sl].size else 0
            windows = _windows(knots, qa[sl], qb[sl], r0[sl], r1[sl], count[sl], rows[first:last], self.problem.n)
            left = np.where((qa[sl] > 0)[:, None], st.slopes[qa[sl]], np.nan)
            right = np.where((qb[sl] < K - 1)[:, None], st.slopes[qb[sl]], np.nan)
            new = self.problem.window_errors(windows, left, right)
            old = cum[knots[qb[sl]] + 1] - cum[knots[qa[sl]]]
            delta[sl] = new - old + penalty[sl]
        return Moves(qa, qb, r0, r1, start, count, rows, delta)

    # --- descent ----------------------------------------------------------------------------------
    def descend(self, start, active: np.ndarray | None = None, full_check: bool = True) -> SearchState:
        """Best-improvement descent from ``start`` (a mask or a SearchState) to a local optimum.

        ``active`` (bool over rows) limits the first sweep to moves anchored there (after a local
        perturbation); later sweeps look only around the moves just made, and with ``full_check`` a
        last sweep over all moves confirms the local optimum.
        """
        st = start if isinstance(start, SearchState) else self.state(start)
        while True:
            mv = self.neighbourhood(st, active)
            chosen = _disjoint_improving(mv)
            if chosen.size == 0:
                if active is None or not full_check:
                    return st
                active = None  # confirm with one sweep over every move
                continue
            trial = self._apply(st, mv, chosen)
            if trial.phi >= st.phi - IMPROVEMENT_TOL and chosen.size > 1:
                chosen = chosen[:1]
                trial = self._apply(st, mv, chosen)
            if trial.phi >= st.phi - IMPROVEMENT_TOL:
                log.debug("predicted gain %.3g not confirmed (%.3g)", mv.delta[chosen[0]], trial.phi - st.phi)
                return st
            active = self._touched(st, mv, chosen)
            st = trial

    def _apply(self, st: SearchState, mv: Moves, chosen: np.ndarray) -> SearchState:
        mask = st.mask.copy()
        knots = st.knots
        for c in chosen:
            mask[knots[mv.r0[c] : mv.r1[c] + 1]] = False
            mask[mv.inserted(c)] = True
        return self.state(mask)

    def _touched(self, st: SearchState, mv: Moves, chosen: np.ndarray) -> np.ndarray:
        """Rows whose moves may have changed value: the chosen windows widened by one window."""
        knots = st.knots
        K = knots.size
        active = np.zeros(self.problem.n + 1, dtype=np.int32)
        lo = knots[np.clip(mv.qa[chosen] - self.window, 0, K - 1)]
        hi = knots[np.clip(mv.qb[chosen] + self.window, 0, K - 1)]
        np.add.at(active, lo, 1)
        np.add.at(active, hi + 1, -1)
        return np.cumsum(active[:-1]) > 0


def _ranges(count: np.ndarray) -> np.ndarray:
    """Concatenated aranges 0..count[i]-1."""
    return np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)


def _rows_between(knots, q, left, right):
    """For each knot position q: every row strictly between knots[left] and knots[right] other than
    knots[q] (pairs (q, row))."""
    lo = knots[left] + 1
    count = knots[right] - lo
    qq = np.repeat(q, count)
    rows = np.repeat(lo, count) + _ranges(count)
    keep = rows != knots[qq]
    return qq[keep], rows[keep]


def _no_rows(size: int):
    return np.zeros(size, dtype=int), np.zeros(0, dtype=int)


def _windows(knots, qa, qb, r0, r1, count, rows, n):
    """Flat sorted knot rows and block sizes of each candidate's window after its move."""
    length = qb - qa + 1
    cand = np.repeat(np.arange(qa.size), length)
    pos = np.repeat(qa, length) + _ranges(length)
    keep = (pos < np.repeat(r0, length)) | (pos > np.repeat(r1, length))
    flat = np.concatenate([knots[pos[keep]], rows])
    cand = np.concatenate([cand[keep], np.repeat(np.arange(qa.size), count)])
    order = np.argsort(cand * (n + 1) + flat, kind="stable")
    return flat[order], np.bincount(cand, minlength=qa.size)


def _subset_table(length: int, sizes) -> tuple[np.ndarray, np.ndarray]:
    """All subsets of range(length) with a size in ``sizes``: (bool table (S, length), sizes (S,))."""
    bits = (np.arange(2**length)[:, None] >> np.arange(length)[None, :]) & 1
    total = bits.sum(axis=1)
    pick = np.isin(total, list(sizes))
    return bits[pick].astype(bool), total[pick]


_SUBSETS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _segment_moves(knots, m: int, W: int, a_k: float, active):
    """Re-choose the m knots between two kept anchors: every subset of the rows between the anchors
    with m-1, m or m+1 rows (spans of at most MAX_SEGMENT_ROWS rows)."""
    K = knots.size
    q = np.arange(1, K - m)  # first replaced knot position; anchors at q-1 and q+m
    if active is not None:
        q = q[active[knots[q]]]
    span = knots[q + m] - knots[q - 1] - 1
    parts = []
    for length in np.unique(span):
        if length > MAX_SEGMENT_ROWS or length < max(m - 1, 1):
            continue
        key = (int(length), m)
        if key not in _SUBSETS:
            _SUBSETS[key] = _subset_table(int(length), (m - 1, m, m + 1))
        table, sizes = _SUBSETS[key]
        qs = q[span == length]
        lo = knots[qs - 1] + 1  # first row between the anchors
        # every segment x every subset; skip the subset equal to the current knots
        cur = np.zeros((qs.size, length), dtype=bool)
        for i in range(m):
            cur[np.arange(qs.size), knots[qs + i] - lo] = True
        same = (table[None, :, :] == cur[:, None, :]).all(axis=2)
        seg, sub = np.nonzero(~same)
        sel = table[sub]
        cnt = sizes[sub]
        rows = (lo[seg][:, None] + np.arange(length)[None, :])[sel]
        qq = qs[seg]
        parts.append((qq - 1 - W, qq + m + W, qq, qq + m - 1, (cnt, rows), a_k * (cnt - m)))
    return parts


def _disjoint_improving(mv: Moves) -> np.ndarray:
    """Improving moves, best first, whose windows do not overlap."""
    better = np.flatnonzero(mv.delta < -IMPROVEMENT_TOL)
    if better.size == 0:
        return better
    better = better[np.argsort(mv.delta[better], kind="stable")]
    taken = np.zeros(int(mv.qb.max()) + 2, dtype=bool)
    chosen = []
    for c in better:
        a, b = mv.qa[c], mv.qb[c] + 1
        if not taken[a:b].any():
            taken[a:b] = True
            chosen.append(c)
    return np.array(chosen, dtype=int)
