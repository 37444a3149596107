"""Route compression: the eq. (33) objective and the optimizers that choose the spline's knots.

``compress(route, method="auto", seed=0, budget=None)`` -> ``CompressionResult``; methods: ``METHODS``.
"""

from companion.compress.base import CompressionResult, Optimizer, run_optimizer
from companion.compress.problem import A_K, BudgetExhausted, CompressionProblem, ObjectiveWeights
from companion.compress.registry import METHODS, OPTIMIZERS, PAPER_METHODS, compress, make_optimizer

__all__ = [
    "A_K",
    "METHODS",
    "OPTIMIZERS",
    "PAPER_METHODS",
    "BudgetExhausted",
    "CompressionProblem",
    "CompressionResult",
    "ObjectiveWeights",
    "Optimizer",
    "compress",
    "make_optimizer",
    "run_optimizer",
]
