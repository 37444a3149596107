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
STRETCH_KNOTS = (3, 10)  # knots perturbed at once: uniform in [3, 10)
MAX_JITTER_ROWS = 2  # a jittered knot moves by up to this many rows
PATIENCE = 400  # perturbations without improvement before giving up


def perturb_stretch(new: np.ndarray, knots: np.ndarray, q0: int, rng: np.random.Generator) -> None:
    """Perturb the stretch of a few knots from knot position ``q0`` in place (never the end points)."""
    K = knots.size
    r = int(rng.integers(*STRETCH_KNOTS))
    stretch = knots[q0 : min(q0 + r, K - 1)]
    lo, hi = knots[q0 - 1], knots[min(q0 + r, K - 1)]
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


def iterated_local_search(ls: LocalSearch, start: SearchState, rng: np.random.Generator,
                          patience: int = PATIENCE) -> SearchState:
    """Improve ``start`` until the problem's budget/time runs out (BudgetExhausted) or patience ends.

    Each round perturbs stretches in every region of ``REGION_KNOTS`` knots at once (regions far enough
    apart that the spline couples them by < 1e-6), repairs them with one batched local descent, keeps
    the regions whose own share of Phi fell, and verifies the combination exactly.
    """
    best = start
    failures = 0
    n = ls.problem.n
    W = ls.window
    spacing = STRETCH_KNOTS[1] + 4 * W
    a_k = ls.problem.weights.a_k
    while failures < patience:
        knots = best.knots
        K = knots.size
        offset = int(rng.integers(1, spacing + 1))
        starts = np.arange(offset, K - 1, spacing)
        if starts.size == 0:
            starts = np.array([int(rng.integers(1, K - 1))]) if K > 2 else starts
        if starts.size == 0:
            return best
        trial_mask = best.mask.copy()
        active = np.zeros(n, dtype=bool)
        spans = []
        for q0 in starts:
            perturb_stretch(trial_mask, knots, int(q0), rng)
            lo = knots[max(q0 - 2 * W, 0)]
            hi = knots[min(q0 + STRETCH_KNOTS[1] + 2 * W, K - 1)]
            active[knots[max(q0 - W, 0)] : knots[min(q0 + STRETCH_KNOTS[1] + W, K - 1)] + 1] = True
            spans.append((lo, hi))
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
