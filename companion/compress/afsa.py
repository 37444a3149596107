"""AFSA, the artificial fish swarm algorithm (Li Xiaolei, Shao & Qian 2002; survey: Neshat et al.,
"Artificial fish swarm algorithm: a survey of the state-of-the-art", AI Review 2014).

Each fish tries the swarm and the follow behaviour and keeps the better result; a behaviour that finds
nothing falls back to prey (trials are evaluated only for those fish), and prey that finds nothing makes
a random move:
- prey: up to ``try_number`` random points within ``visual``; move one ``step`` towards the first better
  one; else a random move within ``visual``.
- swarm: towards the centre of the fish within ``visual`` if the centre is better and not crowded
  (n_f / N < crowd).
- follow: towards the best fish within ``visual`` if it is better and not crowded.
Distances are Euclidean in [-1, 1]^(n-1); visual and step are fractions of the space's diameter.
Measured (review R4): on the 215-point route (213 dimensions) two fish are ~12 apart (random points in
a cube concentrate near 0.41 diameters) while visual = 0.15 diameters = 4.4, so no fish ever sees
another: swarm and follow never fire and AFSA runs as prey + random moves only. Left as it is (a
larger visual also widens the prey trials); Table 2's AFSA column should be read that way.
All fish's trials of one behaviour are evaluated in one batch. Decoding: ``encoding.KeyEncoding``.
"""

from __future__ import annotations

import numpy as np

from companion.compress.problem import CompressionProblem
from companion.compress.sma import PopulationOptimizer


class AFSA(PopulationOptimizer):
    name = "afsa"

    def __init__(self, pop: int = 30, visual: float = 0.15, step: float = 0.05, crowd: float = 0.618,
                 try_number: int = 3, k_min: int | None = None) -> None:
        super().__init__(pop, k_min)
        self.visual_frac, self.step_frac, self.crowd, self.try_number = visual, step, crowd, try_number

    def search(self, problem: CompressionProblem, rng: np.random.Generator) -> None:
        enc, X, fit = self.start(problem, rng)
        N, D = X.shape
        diameter = 2.0 * np.sqrt(D)
        visual, step = self.visual_frac * diameter, self.step_frac * diameter
        # per iteration: swarm centres + swarm moves + follow moves + prey trials (upper bound)
        per_iteration = N * (3 + self.try_number)
        for _ in range(self.iterations(problem, per_iteration)):
            dist = np.linalg.norm(X[:, None, :] - X[None, :, :], axis=2)
            near = (dist < visual) & ~np.eye(N, dtype=bool)
            n_f = near.sum(axis=1)
            # swarm: the centre of the visible fish
            has = n_f > 0
            centre = np.where(has[:, None], (near @ X) / np.maximum(n_f, 1)[:, None], X)
            centre_fit = np.full(N, np.inf)
            if has.any():
                centre_fit[has] = problem.evaluate(enc.masks(centre[has]))
            go = has & (centre_fit < fit) & (n_f / N < self.crowd)
            swarm = self._move_or_prey(problem, enc, rng, X, fit, go, centre, visual, step)
            # follow: the best visible fish
            masked = np.where(near, fit[None, :], np.inf)
            leader = np.argmin(masked, axis=1)
            leader_fit = masked[np.arange(N), leader]
            go = has & (leader_fit < fit) & (n_f / N < self.crowd)
            follow = self._move_or_prey(problem, enc, rng, X, fit, go, X[leader], visual, step)
            both = np.clip(np.concatenate([swarm, follow]), -1.0, 1.0)
            both_fit = problem.evaluate(enc.masks(both))
            pick = both_fit[N:] < both_fit[:N]
            X = np.where(pick[:, None], both[N:], both[:N])
            fit = np.where(pick, both_fit[N:], both_fit[:N])

    def _move_or_prey(self, problem, enc, rng, X, fit, go, target, visual, step):
        """A behaviour's move towards ``target`` where it applies (``go``); prey for the other fish only,
        so no evaluations are spent on prey trials whose result would be discarded."""
        out = np.empty_like(X)
        out[go] = self._towards(rng, X[go], target[go], step)
        if not go.all():
            out[~go] = self._prey(problem, enc, rng, X[~go], fit[~go], visual, step)
        return out

    @staticmethod
    def _towards(rng, x, target, step):
        gap = target - x
        norm = np.maximum(np.linalg.norm(gap, axis=1, keepdims=True), 1e-12)
        return x + step * rng.random((len(x), 1)) * gap / norm

    def _prey(self, problem, enc, rng, X, fit, visual, step):
        """Prey for every fish: the first of ``try_number`` better points within visual, else random."""
        N, D = X.shape
        trials = X[None] + visual * rng.uniform(-1, 1, (self.try_number, N, D)) / np.sqrt(D)
        trials = np.clip(trials, -1.0, 1.0)
        trial_fit = problem.evaluate(enc.masks(trials.reshape(-1, D))).reshape(self.try_number, N)
        better = trial_fit < fit[None]
        first = np.argmax(better, axis=0)
        found = better.any(axis=0)
        out = X + visual * rng.uniform(-1, 1, (N, D)) / np.sqrt(D)  # random move
        out[found] = self._towards(rng, X[found], trials[first[found], np.flatnonzero(found)], step)
        return out
