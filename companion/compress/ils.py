"""Iterated local search on knot subsets (Lourenco, Martin & Stuetzle, "Iterated Local Search", 2003).

From a local optimum, stretches of a few consecutive knots are perturbed (dropped, jittered by a row or
two, or joined by extra rows), one stretch in each region of the route at once; the local search of
``local.py`` then repairs only around the stretches, the regions whose own share of Phi fell are kept,
and the combination is checked exactly. Stops at the time limit, the budget, or after ``patience``
rounds in a row without improvement.
"""

from __future__ import annotations

import logging

import numpy as np

from companion.compress.local import IMPROVEMENT_TOL, LocalSearch, SearchState

log = logging.getLogger(__name__)

# --- parameters -----------------------------------------------------------------------------------
STRETCH_KNOTS = (3, 10)  # knots perturbed at once after a round without improvement: uniform in [3, 10)
# Routes of many knots are limited by repair cost per second, not by escaping: a round there perturbs
# dozens of regions and nearly always improves somewhere. From MANY_KNOTS knots on, a round after an
# improving one uses short stretches, and the repair leaves out merges (a remove + shift; ~40 % of the
# neighbourhood). Measured at 1 s (10 seeds) on random-1000: mean gap 0.50 -> 0.35 %; on the 180-knot
# figure-eight the same rule gave one seed in ten 0.56 %, so shorter routes keep the plain rule.
MANY_KNOTS = 360
STRETCH_KNOTS_AFTER_GAIN = (2, 6)
REPAIR_MOVES_MANY_KNOTS = ("remove", "add", "shift")
MAX_JITTER_ROWS = 2  # a jittered knot moves by up to this many rows
PATIENCE = 400  # perturbations without improvement before giving up


def perturb_stretch(new: np.ndarray, knots: np.ndarray, q0: int, rng: np.random.Generator,
                    stretch_knots: tuple[int, int] = STRETCH_KNOTS) -> int:
    """Perturb the stretch of a few knots from knot position ``q0`` in place (never the end points);
    returns the knot position just after the stretch."""
    K = knots.size
    r = int(rng.integers(*stretch_knots))
    q1 = min(q0 + r, K - 1)
    stretch = knots[q0:q1]
    lo, hi = knots[q0 - 1], knots[q1]
    kind = rng.integers(3)
    if kind == 0:  # drop the stretch
        new[stretch] = False
    elif kind == 1:  # jitter each knot of the stretch
        new[stretch] = False
        moved = np.clip(stretch + rng.integers(-MAX_JITTER_ROWS, MAX_JITTER_ROWS + 1, stretch.size), lo, hi)
        new[moved] = True
    else:  # add rows inside the stretch's span
        new[rng.integers(lo, hi + 1, size=r)] = True
    new[0] = new[-1] = True
    return q1


def iterated_local_search(ls: LocalSearch, start: SearchState, rng: np.random.Generator,
                          patience: int = PATIENCE) -> SearchState:
    """Improve ``start`` until the problem's budget/time runs out (BudgetExhausted) or patience ends.

    Each round perturbs stretches all along the route at once (4 windows + 1 knots or more apart, so
    their repair spans are disjoint), repairs them with one batched local descent, keeps the spans
    whose own share of Phi fell, and verifies the combination exactly.
    """
    best = start
    failures = 0
    many_knots = start.knots.size >= MANY_KNOTS
    if many_knots:
        ls = LocalSearch(ls.problem, ls.window, moves=REPAIR_MOVES_MANY_KNOTS)
    n = ls.problem.n
    W = ls.window
    gap = 4 * W + 1  # knots from one stretch's end to the next stretch: repair spans stay disjoint
    spacing = STRETCH_KNOTS[1] + gap - 1  # from one stretch's start to the next (fewer knots)
    a_k = ls.problem.weights.a_k
    while failures < patience:
        knots = best.knots
        K = knots.size
        if K <= 2:
            return best
        q0 = int(rng.integers(1, spacing + 1))
        if q0 >= K - 1:
            q0 = int(rng.integers(1, K - 1))
        stretch_knots = STRETCH_KNOTS_AFTER_GAIN if many_knots and not failures else STRETCH_KNOTS
        trial_mask = best.mask.copy()
        active = np.zeros(n, dtype=bool)
        spans = []
        while q0 < K - 1:
            q1 = perturb_stretch(trial_mask, knots, q0, rng, stretch_knots)
            # many knots: repair from the stretch itself and pack the next one after it; otherwise
            # every region is repaired over the longest stretch and regions start ``spacing`` apart
            reach = q1 if many_knots else q0 + STRETCH_KNOTS[1]
            lo = knots[max(q0 - 2 * W, 0)]
            hi = knots[min(reach + 2 * W, K - 1)]
            active[knots[max(q0 - W, 0)] : knots[min(reach + W, K - 1)] + 1] = True
            spans.append((lo, hi))
            q0 = q1 + gap if many_knots else q0 + spacing
        trial = ls.descend(trial_mask, active=active, full_check=False)
        combined = best.mask.copy()
        gained = 0
        for lo, hi in spans:
            sl = slice(lo, hi + 1)
            change = trial.errors[sl].sum() - best.errors[sl].sum()
            change += a_k * (int(trial.mask[sl].sum()) - int(best.mask[sl].sum()))
            if change < -IMPROVEMENT_TOL:
                combined[sl] = trial.mask[sl]
                gained += 1
        candidate = trial
        if 0 < gained < len(spans):
            candidate = ls.state(combined)
            if trial.phi < candidate.phi:
                candidate = trial
        if candidate.phi < best.phi - IMPROVEMENT_TOL:
            log.debug("ILS: %.6f -> %.6f (K %d)", best.phi, candidate.phi, candidate.mask.sum())
            best = candidate
            failures = 0
        else:
            failures += 1
    return best
