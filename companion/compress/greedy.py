"""Deterministic baselines: greedy knot removal, and greedy removal/merging followed by local descent.

``greedy``: start from every row and remove knots while eq. (33) falls (Lyche & Moerken 1987's knot
removal, driven by the exact objective). Each round evaluates every removal in one batched, windowed
call and removes all improving knots whose windows do not overlap, best first (checked exactly).

``local``: greedy removal and merging of neighbouring knots, then best-improvement descent over remove /
add / shift / merge moves (``local.py``) to a local optimum.
"""

from __future__ import annotations

import numpy as np

from companion.compress.base import Optimizer
from companion.compress.local import WINDOW, LocalSearch, SearchState
from companion.compress.problem import CompressionProblem

LOCAL_WINDOW = 4  # knots either side for the deterministic searches (measured: best speed/quality)


class GreedyRemoval(Optimizer):
    name = "greedy"

    def __init__(self, window: int = WINDOW) -> None:
        self.window = window

    def search(self, problem: CompressionProblem, rng: np.random.Generator) -> None:
        LocalSearch(problem, self.window, moves=("remove",)).descend(np.ones(problem.n, dtype=bool))


def greedy_then_descend(problem: CompressionProblem, window: int = LOCAL_WINDOW) -> tuple[LocalSearch, SearchState]:
    """Greedy removal + merging from every row, then the full local descent."""
    start = LocalSearch(problem, window, moves=("remove", "merge")).descend(np.ones(problem.n, dtype=bool))
    ls = LocalSearch(problem, window)
    return ls, ls.descend(start)


class GreedyLocal(Optimizer):
    name = "local"

    def __init__(self, window: int = LOCAL_WINDOW) -> None:
        self.window = window

    def search(self, problem: CompressionProblem, rng: np.random.Generator) -> None:
        greedy_then_descend(problem, self.window)
