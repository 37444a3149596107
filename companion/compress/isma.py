"""iSMA, the seed paper's improved slime-mould algorithm (Section 4.3, Fig. 10, parameters of Section 5).

Reference: the seed paper (eqs. 19-33), on top of Li, Chen, Wang, Heidari & Mirjalili, "Slime mould
algorithm: a new method for stochastic optimization", FGCS 2020 (SMA, eqs. 19-26), the compact
probabilistic model of Mininno et al. 2011 (eqs. 28-31) and Levy flights (eq. 27).

Structure (Fig. 10):
- OUTER loop, Max_iter1 iterations over a population of n_o slime moulds, each a number of points K
  (encoded in [-1, 1] between lb1 and n, see ``encoding.py``). Its fitness is the best Phi (eq. 33) its
  inner loop found at that K. The moulds move by SMA (eqs. 19-24, weights eq. 22) with a Levy flight
  (eq. 27, x_i + alpha1 Levy from the mould's own position) in place of the random move (eq. 25),
  chosen with probability z1.
- INNER loop, Max_iter2 iterations per outer iteration, one compact slime mould per outer mould: a
  perturbation vector (mu, delta) per interior row over random keys in [-1, 1], sampled through the
  inverse truncated-Gaussian CDF (eqs. 28-29). Each iteration makes one candidate per mould:
  with probability z2 a Levy flight from the elite (eq. 27, step alpha2); otherwise per component the
  approach move towards the elite, elite + vb (W x_A - x_B) (eq. 19, x_A, x_B drawn from the PV, W by
  eq. 32 with condition_cSMA = "uniform draw < wig") when r < p = tanh|S - DF| (eq. 20), else the
  contraction vc x (eq. 23) of a PV sample. The candidate and the elite are winner and loser for the
  PV update with virtual population Np (eqs. 30-31); the elite is replaced when beaten (persistent
  elitism). S is the fitness of the mould's previous candidate (the compact model has no individuals).
  All n_o candidates of an iteration are evaluated in one batch.
- delta: the paper sweeps "PV = [20, 25, 30, 35]" for the PV's initial standard deviation. We read it in
  the paper's units, point-sequence numbers 1..all, so in the normalised [-1, 1] space the initial
  sigma is 2 delta / (all - 1) (0.28 for delta = 30, all = 215); the initial mean is 0.
- Each mould keeps its PV and elite keys across outer iterations; when its K changes the elite is
  re-evaluated at the new K (n_o evaluations per outer iteration).
With the paper's parameters the full schedule is Max_iter1 * n_o * (Max_iter2 + 1) = 100,200 evaluations;
a smaller budget shortens Max_iter2 to fit.

Checked against the references (interpretations, not errors):
- p = tanh|S - DF| (eq. 20) is the raw fitness gap, as in Li's MATLAB SMA and mealpy's OriginalSMA (neither
  normalises it). Eq. (33) values differ by ~1e-3 here, so p ~ 1e-3 and the contraction (eq. 23) makes
  almost every component; we keep the equation rather than invent a normalisation.
- Eq. (31) as printed lacks the squares of Mininno et al.'s variance update; we use winner^2 - loser^2.
- Eq. (32) gives one weight per mould (the paper writes Weight^it without a component index), where
  Li's eq. (22) draws r_C per component; condition_cSMA is read as "uniform draw < wig".
- The compact contraction vc x uses a PV sample for x (there is no individual), and the Levy move of
  eq. (27) starts from the elite.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from companion.compress.base import Optimizer
from companion.compress.encoding import KeyEncoding
from companion.compress.operators import (
    levy_steps,
    sample_truncated_gaussian,
    sma_a,
    sma_b,
    sma_weights,
    truncated_gaussian_terms,
    update_perturbation_vector,
)
from companion.compress.problem import CompressionProblem

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ISMAParameters:
    """Section 5 of the seed paper."""

    n_o: int = 10  # slime moulds in the outer cycle
    max_iter1: int = 20  # outer iterations
    lb1: int | None = None  # fewest interpolation points (None: 55 of 215, scaled to the route)
    z1: float = 0.04  # outer: probability of the (Levy) random move
    alpha1: float = 1.1  # outer: Levy step scale
    max_iter2: int = 500  # inner iterations
    lb2: int = 1  # lowest sequence number of an interior point (1-based rows 2..n-1 here: fixed ends)
    z2: float = 0.02  # inner: probability of the (Levy) random move
    alpha2: float = 1.0  # inner: Levy step scale
    wig: float = 0.5  # weight evaluation parameter (condition_cSMA in eq. 32)
    np_virtual: float = 200.0  # Np, the virtual population of the compact model
    delta: float = 30.0  # PV's initial standard deviation, in point-sequence units


class ISMA(Optimizer):
    name = "isma"

    def __init__(self, **params) -> None:
        self.p = ISMAParameters(**params)

    def schedule(self, problem: CompressionProblem) -> int:
        p = self.p
        return p.max_iter1 * p.n_o * (p.max_iter2 + 1)

    def default_budget(self, problem: CompressionProblem) -> int:
        return self.schedule(problem)

    def search(self, problem: CompressionProblem, rng: np.random.Generator) -> None:
        p = self.p
        enc = KeyEncoding(problem.n, p.lb1)
        n_o, D = p.n_o, problem.n - 2
        max_iter2 = p.max_iter2
        if problem.budget is not None and problem.budget < self.schedule(problem):
            max_iter2 = max(1, problem.budget // (p.max_iter1 * n_o) - 1)
        # outer moulds: K positions in [-1, 1]
        k_pos = rng.uniform(-1.0, 1.0, n_o)
        # inner compact moulds: one PV and one elite per outer mould
        mu = np.zeros((n_o, D))
        sigma = np.full((n_o, D), 2.0 * p.delta / (problem.n - 1))
        elite = sample_truncated_gaussian(rng, mu, sigma)
        best_k_pos, best_fit = k_pos[0], np.inf  # DF of the outer loop
        for it1 in range(p.max_iter1):
            k = enc.k_of(k_pos)
            elite_fit = problem.evaluate(enc.masks_for_k(elite, k))
            worst_fit = elite_fit.copy()
            last_fit = elite_fit.copy()
            for it2 in range(max_iter2):
                elite, elite_fit, worst_fit, last_fit, mu, sigma = self._inner_step(
                    problem, enc, rng, k, it2, max_iter2, elite, elite_fit, worst_fit, last_fit, mu, sigma
                )
            fitness = elite_fit  # each outer mould's food concentration: its inner best at its K
            i_best = int(np.argmin(fitness))
            if fitness[i_best] < best_fit:
                best_fit, best_k_pos = float(fitness[i_best]), float(k_pos[i_best])
            log.debug("isma outer %d: K=%s best %.6f", it1, k.tolist(), best_fit)
            k_pos = self._outer_step(rng, k_pos, fitness, best_k_pos, best_fit, it1)

    def _inner_step(self, problem, enc, rng, k, it, max_iter, elite, elite_fit, worst_fit, last_fit, mu, sigma):
        """One inner iteration for all n_o compact moulds: candidates, one batch, PV update, elitism."""
        cand = self._candidates(rng, it, max_iter, elite, elite_fit, worst_fit, last_fit, mu, sigma)
        fit = problem.evaluate(enc.masks_for_k(cand, k))
        better = fit < elite_fit
        winner = np.where(better[:, None], cand, elite)
        loser = np.where(better[:, None], elite, cand)
        mu, sigma = update_perturbation_vector(mu, sigma, winner, loser, self.p.np_virtual)  # eqs. (30)-(31)
        elite = winner  # persistent elitism: the elite is replaced only when beaten
        elite_fit = np.where(better, fit, elite_fit)
        return elite, elite_fit, np.maximum(worst_fit, fit), fit, mu, sigma

    def _candidates(self, rng, it, max_iter, elite, elite_fit, worst_fit, last_fit, mu, sigma):
        """Each compact mould's candidate keys (n_o, D) for inner iteration ``it`` (eqs. 19-20, 23, 27, 32)."""
        p = self.p
        n_o, D = elite.shape
        a, b = sma_a(it, max_iter), sma_b(it, max_iter)
        weight = sma_weights(last_fit, elite_fit, worst_fit, rng, rng.random(n_o) < p.wig)  # eq. (32)
        prob = np.tanh(np.abs(last_fit - elite_fit))  # eq. (20)
        near = rng.random((n_o, D)) < prob[:, None]  # components that approach the elite
        s, lo, span = terms = truncated_gaussian_terms(mu, sigma)  # the erf work, once per iteration
        cand = rng.uniform(-b, b, (n_o, D)) * sample_truncated_gaussian(rng, mu, sigma, terms=terms)  # eq. (23)
        if near.any():  # eq. (19), x_A and x_B drawn from the PV only where they are used
            i, d = np.nonzero(near)
            x_a, x_b = sample_truncated_gaussian(rng, mu[i, d], None, count=2, terms=(s[i, d], lo[i, d], span[i, d]))
            cand[i, d] = elite[i, d] + rng.uniform(-a, a, i.size) * (weight[i] * x_a - x_b)
        levy = rng.random(n_o) < p.z2
        if levy.any():  # eq. (27) in place of the random move of eq. (25)
            cand[levy] = elite[levy] + p.alpha2 * levy_steps(rng, (int(levy.sum()), D))
        return np.clip(cand, -1.0, 1.0)

    def _outer_step(self, rng, k_pos, fitness, best_k_pos, best_fit, it):
        """SMA move of the K positions (eqs. 19-24), Levy flight for the random move (eqs. 25, 27)."""
        p = self.p
        n_o = k_pos.size
        order = np.argsort(fitness, kind="stable")
        upper = np.zeros(n_o, dtype=bool)
        upper[order[: n_o // 2]] = True  # 'condition': the better half (eq. 22)
        weight = sma_weights(fitness, fitness[order[0]], fitness[order[-1]], rng, upper)
        a, b = sma_a(it, p.max_iter1), sma_b(it, p.max_iter1)
        prob = np.tanh(np.abs(fitness - best_fit))  # eq. (20)
        new = np.empty(n_o)
        for i in range(n_o):
            if rng.random() < p.z1:
                new[i] = k_pos[i] + p.alpha1 * levy_steps(rng, 1)[0]  # eq. (27): from the mould's own x_i
            elif rng.random() < prob[i]:
                ia, ib = rng.choice(n_o, 2, replace=False)
                new[i] = best_k_pos + rng.uniform(-a, a) * (weight[i] * k_pos[ia] - k_pos[ib])  # eq. (19)
            else:
                new[i] = rng.uniform(-b, b) * k_pos[i]  # eq. (23)
        return np.clip(new, -1.0, 1.0)
