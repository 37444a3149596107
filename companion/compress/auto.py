"""``auto``, the default compressor: the best method we have, not a metaheuristic.

Greedy removal/merging and best-improvement local descent (``greedy.py``), then iterated local search
(``ils.py``) until the time limit, the budget, or ``patience`` rounds without improvement. Every reported
Phi is exact. Default time limit: 1 s for routes up to 500 points, then 1 s per 500 points (2 s at 1000),
at most 10 s.
"""

from __future__ import annotations

import numpy as np

from companion.compress.base import Optimizer
from companion.compress.greedy import greedy_then_descend
from companion.compress.ils import PATIENCE, iterated_local_search
from companion.compress.problem import CompressionProblem

SECONDS_BASE = 1.0  # time limit for routes up to POINTS_BASE points
POINTS_BASE = 500
# measured at 2 s on the 1000-point random route (10 seeds, after deae842): gap to the 100x reference
# mean 0.19 %, worst 0.41 % (the target is 0.5 %); cut to 1 s the worst seed is 0.45-0.53 %
SECONDS_PER_POINT_ABOVE = 1.0 / 500
SECONDS_MAX = 10.0  # default cap for very long routes (the best subset so far is returned)
# a narrow window makes each ILS round cheap; its cruder predictions are caught by the exact check.
# Measured (1 s, 2-3 seeds): window 2 beat 3 and 4 on the figure-eight, random-500/1000 and built-in routes
AUTO_WINDOW = 2


class Auto(Optimizer):
    name = "auto"

    def __init__(self, window: int = AUTO_WINDOW, patience: int = PATIENCE, time_limit: float | None = None) -> None:
        self.window = window
        self.patience = patience
        self.time_limit = time_limit

    def default_time_limit(self, problem: CompressionProblem) -> float:
        if self.time_limit is not None:
            return self.time_limit
        if problem.n <= POINTS_BASE:
            return SECONDS_BASE
        return min(problem.n * SECONDS_PER_POINT_ABOVE, SECONDS_MAX)

    def search(self, problem: CompressionProblem, rng: np.random.Generator) -> None:
        ls, state = greedy_then_descend(problem, self.window)
        iterated_local_search(ls, state, rng, patience=self.patience)
