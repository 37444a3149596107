"""Seeded survey routes the compressors were NOT tuned on: a lawnmower survey, a figure-eight with depth
changes and random smooth paths. Used by the tests and by ``tests/benchmarks/bench_compress.py``.

Each is planned like the built-in route: a dense path, a speed profile of 0.3-0.5 m/s, way-points placed
more densely where the path bends (with jitter), and yaw equal to the path tangent (course, clockwise
from north, unwrapped). Values are kept at full precision (no rounding to a file format).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid

from protocols.route import Route, route_from_arrays

# --- planning parameters ---------------------------------------------------------------------------
DENSE_POINTS = 20_000  # samples of the dense planned path
SPEED_RANGE = (0.3, 0.5)  # m/s
CURVATURE_GAIN = 4.0  # way-point density ~ 1 + gain * |kappa| * 1 m
JITTER = 0.3  # way-point jitter, in units of the mean spacing


def _plan(x, y, z, n: int, rng: np.random.Generator, source: str) -> Route:
    """Timed way-points on a dense path (x, y, z over a uniform parameter)."""
    dx, dy, dz = np.gradient(x), np.gradient(y), np.gradient(z)
    ds = np.sqrt(dx * dx + dy * dy + dz * dz)
    s = cumulative_trapezoid(ds, initial=0.0)
    ddx, ddy = np.gradient(dx), np.gradient(dy)
    kappa = np.abs(dx * ddy - dy * ddx) / np.maximum((dx * dx + dy * dy) ** 1.5, 1e-12)
    phase = rng.uniform(0, 2 * np.pi)
    speed = SPEED_RANGE[0] + (SPEED_RANGE[1] - SPEED_RANGE[0]) * 0.5 * (1 + np.sin(2 * np.pi * s / 80.0 + phase))
    t = cumulative_trapezoid(ds / speed, initial=0.0)
    density = 1.0 + CURVATURE_GAIN * np.minimum(kappa, 2.0)
    mass = cumulative_trapezoid(density * ds, initial=0.0)
    u = np.arange(n, dtype=float)
    u[1:-1] += rng.uniform(-JITTER, JITTER, n - 2)
    at = np.interp(u / (n - 1) * mass[-1], mass, np.arange(x.size, dtype=float))
    grid = np.arange(x.size, dtype=float)
    psi = np.unwrap(np.arctan2(dy, dx))  # course: clockwise from north (x north, y east)

    def sample(v):
        return np.interp(at, grid, v)

    return route_from_arrays(sample(t), sample(x), sample(y), sample(z), np.degrees(sample(psi)), source=source)


def lawnmower_route(n: int = 300, seed: int = 0, legs: int = 6, leg_length: float = 60.0,
                    spacing: float = 10.0) -> Route:
    """Boustrophedon survey: straight legs joined by half-circle turns, depth 8 m with slow changes."""
    rng = np.random.default_rng(seed)
    pieces_x, pieces_y = [], []
    per_leg = DENSE_POINTS // (2 * legs)
    r = spacing / 2
    for k in range(legs):
        y0 = k * spacing
        xs = np.linspace(0, leg_length, per_leg, endpoint=False)
        if k % 2:
            xs = leg_length - xs
        pieces_x.append(xs)
        pieces_y.append(np.full(per_leg, y0))
        if k < legs - 1:
            a = np.linspace(0, np.pi, per_leg // 2, endpoint=False)
            cx = leg_length if k % 2 == 0 else 0.0
            side = 1.0 if k % 2 == 0 else -1.0
            pieces_x.append(cx + side * r * np.sin(a))
            pieces_y.append(y0 + r - r * np.cos(a))
    x = np.concatenate(pieces_x)
    y = np.concatenate(pieces_y)
    u = np.linspace(0, 1, x.size)
    z = 8.0 + 1.5 * np.sin(2 * np.pi * (u + rng.uniform())) * u
    return _plan(x, y, z, n, rng, f"lawnmower(n={n}, seed={seed})")


def figure_eight_route(n: int = 400, seed: int = 0, size: float = 40.0) -> Route:
    """Two laps of a figure-eight (lemniscate of Gerono) while the depth swings between 5 and 15 m."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0, 2 * 2 * np.pi, DENSE_POINTS)
    x = size * np.sin(u)
    y = size * np.sin(u) * np.cos(u)
    z = 10.0 + 5.0 * np.sin(0.75 * u + rng.uniform(0, 2 * np.pi))
    return _plan(x, y, z, n, rng, f"figure_eight(n={n}, seed={seed})")


def random_smooth_route(n: int = 300, seed: int = 0, spacing: float = 1.0, bends_per_100: float = 3.0) -> Route:
    """A random smooth 3-D path: a few random Fourier modes per channel on a net drift; its length grows
    with n so the way-points stay about ``spacing`` metres apart."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0, 1, DENSE_POINTS)
    modes = max(3, round(bends_per_100 * n / 100))
    k = np.arange(1, modes + 1)

    def channel(scale):
        amp = rng.normal(0, scale, modes) / k
        ph = rng.uniform(0, 2 * np.pi, modes)
        return (amp[:, None] * np.sin(2 * np.pi * k[:, None] * u + ph[:, None])).sum(axis=0)

    length = spacing * n
    x = length * u + channel(0.5 * length / modes)
    y = channel(0.5 * length / modes)
    z = 10.0 + channel(3.0)
    return _plan(x, y, z, n, rng, f"random_smooth(n={n}, seed={seed})")


def unseen_routes(seed: int = 0) -> dict[str, Route]:
    """The routes ``auto`` is checked on besides the built-in one."""
    return {
        "lawnmower-300": lawnmower_route(300, seed),
        "figure-eight-400": figure_eight_route(400, seed),
        "random-100": random_smooth_route(100, seed + 1),
        "random-500": random_smooth_route(500, seed + 2),
        "random-1000": random_smooth_route(1000, seed + 3),
    }
