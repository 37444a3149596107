"""PSO, standard particle swarm optimisation with a linearly decreasing inertia weight (Kennedy & Eberhart
1995; Shi & Eberhart, "A modified particle swarm optimizer", 1998): v = w v + c1 r1 (pbest - x) +
c2 r2 (gbest - x), w from 0.9 to 0.4, c1 = c2 = 2, |v| <= v_max = 0.2 of the range, positions clipped to
[-1, 1]. Decoding: ``encoding.KeyEncoding``.
"""

from __future__ import annotations

import numpy as np

from companion.compress.problem import CompressionProblem
from companion.compress.sma import PopulationOptimizer


class PSO(PopulationOptimizer):
    name = "pso"

    def __init__(self, pop: int = 30, w_start: float = 0.9, w_end: float = 0.4, c1: float = 2.0, c2: float = 2.0,
                 v_max: float = 0.4, k_min: int | None = None) -> None:
        super().__init__(pop, k_min)
        self.w_start, self.w_end, self.c1, self.c2, self.v_max = w_start, w_end, c1, c2, v_max

    def search(self, problem: CompressionProblem, rng: np.random.Generator) -> None:
        enc, X, fit = self.start(problem, rng)
        N, D = X.shape
        V = rng.uniform(-self.v_max, self.v_max, (N, D))
        pbest, pbest_fit = X.copy(), fit.copy()
        max_iter = self.iterations(problem, N)
        for it in range(max_iter):
            g = int(np.argmin(pbest_fit))
            w = self.w_start - (self.w_start - self.w_end) * it / max(max_iter - 1, 1)
            r1, r2 = rng.random((N, D)), rng.random((N, D))
            V = w * V + self.c1 * r1 * (pbest - X) + self.c2 * r2 * (pbest[g] - X)
            np.clip(V, -self.v_max, self.v_max, out=V)
            X = np.clip(X + V, -1.0, 1.0)
            fit = problem.evaluate(enc.masks(X))
            better = fit < pbest_fit
            pbest[better], pbest_fit[better] = X[better], fit[better]
