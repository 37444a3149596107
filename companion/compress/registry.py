"""Method name -> optimizer, and ``compress``, the one entry point the CLI and the daemon use."""

from __future__ import annotations

from collections.abc import Callable

from companion.compress.afsa import AFSA
from companion.compress.auto import Auto
from companion.compress.base import CompressionResult, Optimizer, run_optimizer
from companion.compress.ccs import CompactCuckooSearch
from companion.compress.greedy import GreedyLocal, GreedyRemoval
from companion.compress.isma import ISMA
from companion.compress.problem import CompressionProblem, ObjectiveWeights
from companion.compress.pso import PSO
from companion.compress.sma import SMA

OPTIMIZERS: dict[str, type[Optimizer]] = {
    "auto": Auto,
    "isma": ISMA,
    "sma": SMA,
    "afsa": AFSA,
    "pso": PSO,
    "ccs": CompactCuckooSearch,
    "greedy": GreedyRemoval,
    "local": GreedyLocal,
}
METHODS = tuple(OPTIMIZERS)
PAPER_METHODS = ("sma", "afsa", "pso", "ccs", "isma")  # the columns of Table 2


def make_optimizer(method: str, **params) -> Optimizer:
    try:
        cls = OPTIMIZERS[method]
    except KeyError:
        raise ValueError(f"unknown method {method!r} (choose from {', '.join(METHODS)})") from None
    return cls(**params)


def compress(
    route,
    method: str = "auto",
    *,
    seed: int = 0,
    budget: int | None = None,
    time_limit: float | None = None,
    weights: ObjectiveWeights = ObjectiveWeights(),
    progress: Callable[[float, float], None] | None = None,
    **params,
) -> CompressionResult:
    """Compress a route (``protocols.route.Route`` or a ready ``CompressionProblem``) with ``method``.

    ``budget``: objective evaluations (None: the method's default); ``time_limit``: seconds (None: the
    method's default); ``progress(fraction_done, best_phi)`` is called after every batch.
    """
    optimizer = make_optimizer(method, **params)
    if isinstance(route, CompressionProblem):
        problem = route
        problem.budget = budget if budget is not None else problem.budget
        problem.time_limit = time_limit if time_limit is not None else problem.time_limit
        problem.progress = progress or problem.progress
    else:
        problem = CompressionProblem.from_route(route, weights, budget=budget, time_limit=time_limit,
                                                progress=progress)
    return run_optimizer(optimizer, problem, seed)
