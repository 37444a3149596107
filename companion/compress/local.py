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
    """A batch of candidate moves: the window [qa, qb] (knot positions), the rows dropped (-1: none),
    the row inserted (-1: none), and the predicted change of Phi."""

    qa: np.ndarray
    qb: np.ndarray
    drop: np.ndarray
    drop2: np.ndarray
    insert: np.ndarray
    delta: np.ndarray


class LocalSearch:
    def __init__(self, problem: CompressionProblem, window: int = WINDOW, moves=MOVES) -> None:
        unknown = set(moves) - set(MOVES)
        if unknown:
            raise ValueError(f"unknown moves {sorted(unknown)}")
        self.problem = problem
        self.window = int(window)
        self.moves = tuple(moves)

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
        parts = []  # (qa, qb, drop, drop2, insert, penalty)
        interior = np.arange(1, K - 1)
        if active is not None:
            interior = interior[active[knots[interior]]]
        none = np.full(interior.size, -1)
        if "remove" in self.moves and interior.size:
            parts.append((interior - W, interior + W, knots[interior], none, none, -a_k))
        if "shift" in self.moves and interior.size:
            q, j = _rows_between(knots, interior, interior - 1, interior + 1)
            parts.append((q - W, q + W, knots[q], np.full(q.size, -1), j, 0.0))
        if "merge" in self.moves:
            pair = interior[interior < K - 2]
            q, j = _rows_between(knots, pair, pair - 1, pair + 2)
            parts.append((q - W, q + 1 + W, knots[q], knots[q + 1], j, -a_k))
        if "add" in self.moves:
            j = np.flatnonzero(~st.mask)
            if active is not None:
                j = j[active[j]]
            q = np.cumsum(st.mask)[j] - 1  # the kept row before j
            parts.append((q - W + 1, q + W, np.full(j.size, -1), np.full(j.size, -1), j, a_k))
        if not parts:
            empty = np.zeros(0, dtype=int)
            return Moves(empty, empty, empty, empty, empty, np.zeros(0))
        qa, qb, drop, drop2, insert = (np.concatenate([p[i] for p in parts]) for i in range(5))
        np.clip(qa, 0, K - 1, out=qa)
        np.clip(qb, 0, K - 1, out=qb)
        penalty = np.concatenate([np.full(p[0].size, p[5]) for p in parts])
        delta = np.empty(qa.size)
        cum = np.concatenate([[0.0], np.cumsum(st.errors)])
        for lo in range(0, qa.size, MAX_CANDIDATES_PER_CALL):
            sl = slice(lo, lo + MAX_CANDIDATES_PER_CALL)
            windows = _windows(knots, qa[sl], qb[sl], drop[sl], drop2[sl], insert[sl], self.problem.n)
            left = np.where((qa[sl] > 0)[:, None], st.slopes[qa[sl]], np.nan)
            right = np.where((qb[sl] < K - 1)[:, None], st.slopes[qb[sl]], np.nan)
            new = self.problem.window_errors(windows, left, right)
            old = cum[knots[qb[sl]] + 1] - cum[knots[qa[sl]]]
            delta[sl] = new - old + penalty[sl]
        return Moves(qa, qb, drop, drop2, insert, delta)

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
        drop = np.concatenate([mv.drop[chosen], mv.drop2[chosen]])
        insert = mv.insert[chosen]
        mask[drop[drop >= 0]] = False
        mask[insert[insert >= 0]] = True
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


def _windows(knots, qa, qb, drop, drop2, insert, n):
    """Flat sorted knot rows and block sizes of each candidate's window after its move."""
    length = qb - qa + 1
    cand = np.repeat(np.arange(qa.size), length)
    rows = knots[np.repeat(qa, length) + _ranges(length)]
    keep = (rows != np.repeat(drop, length)) & (rows != np.repeat(drop2, length))
    rows, cand = rows[keep], cand[keep]
    adds = np.flatnonzero(insert >= 0)
    rows = np.concatenate([rows, insert[adds]])
    cand = np.concatenate([cand, adds])
    order = np.argsort(cand * (n + 1) + rows, kind="stable")
    return rows[order], np.bincount(cand, minlength=qa.size)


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
