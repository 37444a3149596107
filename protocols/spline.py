"""The spline reference trajectory: one not-a-knot cubic spline per channel against time (seed paper eqs. 15-18).

Each of x, y, z (m, NED) and the unwrapped heading psi (rad) is interpolated through the kept way-points
with Matlab ``spline`` semantics (not-a-knot end conditions; a straight line through 2 points and the
parabola through 3). The result is held in Matlab piecewise-polynomial form: ``breaks`` (K,) and, per
channel, ``coefs`` (K-1, 4) in the order c3, c2, c1, c0, so that on ``breaks[i] <= t <= breaks[i+1]``

    q(t) = c3 (t - breaks[i])^3 + c2 (t - breaks[i])^2 + c1 (t - breaks[i]) + c0          # eq. (16), (17)

Outside [t_start, t_end] the end pieces are extrapolated, as Matlab's ``ppval`` does; callers that must not
extrapolate clip t themselves. The desired attitude is phi_d = theta_d = 0 (eq. 18), so the desired surge
speed is the horizontal velocity along the desired heading, u_d = xdot cos(psi_d) + ydot sin(psi_d).

For 3 knots Matlab returns a single quadratic piece over [t1, t3]; here the same parabola is kept as two
pieces (c3 = 0) so that ``breaks`` always holds every knot and ``knot_count`` equals the points kept.

The not-a-knot system for the knot slopes is tridiagonal and solved with ``scipy.linalg.solve_banded``,
vectorised over channels (`not_a_knot_coefficients`). Pure: no I/O.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import solve_banded

from protocols.errors import InputError
from protocols.route import printable

CHANNELS = ("x", "y", "z", "yaw")
PP_KEYS = ("form", "order", "breaks", "coefs")
ORDER = 4


def not_a_knot_coefficients(t, values) -> np.ndarray:
    """Matlab ``spline(t, values)`` coefficients (not-a-knot), order c3, c2, c1, c0.

    ``t``: (n,) strictly increasing, n >= 2. ``values``: (n,) -> returns (n-1, 4); (n, m) -> returns
    (m, n-1, 4), one Matlab coefs block per column. Inputs are not validated here (hot path of the optimizers);
    `SplineReference.fit` validates.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    one_channel = y.ndim == 1
    if one_channel:
        y = y[:, None]
    n = t.shape[0]
    h = np.diff(t)                                # (n-1,)
    delta = np.diff(y, axis=0) / h[:, None]       # (n-1, m) secant slopes
    if n == 2:                                    # Matlab: the straight line
        slopes = np.vstack((delta, delta))
    elif n == 3:                                  # Matlab: the parabola through the three points
        curvature = (delta[1] - delta[0]) / (t[2] - t[0])
        s0 = delta[0] - curvature * h[0]
        slopes = np.vstack((s0, s0 + 2 * curvature * h[0], s0 + 2 * curvature * (t[2] - t[0])))
    else:
        slopes = _not_a_knot_slopes(h, delta)
    tension = (slopes[:-1] + slopes[1:] - 2.0 * delta) / h[:, None]
    c3 = tension / h[:, None]
    c2 = (delta - slopes[:-1]) / h[:, None] - tension
    coefs = np.stack((c3, c2, slopes[:-1], y[:-1]), axis=-1)   # (n-1, m, 4)
    return coefs[:, 0, :] if one_channel else np.ascontiguousarray(coefs.transpose(1, 0, 2))


def _not_a_knot_slopes(h: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Knot slopes s_i of the C2 cubic with continuous 3rd derivative at t_2 and t_{n-1} (n >= 4)."""
    n = h.shape[0] + 1
    ab = np.zeros((3, n))                 # banded storage: ab[1 + i - j, j] = A[i, j]
    rhs = np.empty((n, delta.shape[1]))
    # interior rows: C2 continuity, h_i s_{i-1} + 2 (h_{i-1} + h_i) s_i + h_{i-1} s_{i+1} = 3 (...)
    ab[1, 1:-1] = 2.0 * (h[:-1] + h[1:])
    ab[0, 2:] = h[:-1]                    # A[i, i+1] = h_{i-1}
    ab[2, :-2] = h[1:]                    # A[i, i-1] = h_i
    rhs[1:-1] = 3.0 * (h[1:, None] * delta[:-1] + h[:-1, None] * delta[1:])
    # not-a-knot at the first interior knot
    d0 = h[0] + h[1]
    ab[1, 0] = h[1]
    ab[0, 1] = d0
    rhs[0] = ((h[0] + 2.0 * d0) * h[1] * delta[0] + h[0] ** 2 * delta[1]) / d0
    # not-a-knot at the last interior knot
    d1 = h[-1] + h[-2]
    ab[1, -1] = h[-2]
    ab[2, -2] = d1
    rhs[-1] = (h[-1] ** 2 * delta[-2] + (2.0 * d1 + h[-1]) * h[-2] * delta[-1]) / d1
    return solve_banded((1, 1), ab, rhs, overwrite_ab=True, overwrite_b=True, check_finite=False)


class SplineReference:
    """The reference trajectory x_d, y_d, z_d, psi_d (t) of eq. (18) in Matlab pp form."""

    __slots__ = ("breaks", "coefs", "_c")

    def __init__(self, breaks: np.ndarray, coefs: dict[str, np.ndarray]):
        self.breaks = np.array(breaks, dtype=np.float64)
        # evaluation layout: (K-1 pieces, 4 powers, 4 channels)
        self._c = np.ascontiguousarray(np.stack([np.asarray(coefs[ch], dtype=np.float64) for ch in CHANNELS],
                                                axis=-1))
        self.coefs = {ch: self._c[:, :, k] for k, ch in enumerate(CHANNELS)}
        self.breaks.setflags(write=False)
        self._c.setflags(write=False)

    # ---- construction -----------------------------------------------------------------------------
    @classmethod
    def fit(cls, t, x, y, z, yaw_rad, *, source: str = "spline") -> "SplineReference":
        """Not-a-knot splines through the knots (validated: >= 2, finite, t strictly increasing)."""
        t = _finite_vector(t, "t", source)
        if t.shape[0] < 2:
            raise InputError(source, None, "t", f"a spline needs at least 2 knots, got {t.shape[0]}")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            raise InputError(source, None, "t", f"knot times must strictly increase (knot {bad[0] + 2})")
        cols = []
        for name, v in zip(CHANNELS, (x, y, z, yaw_rad)):
            v = _finite_vector(v, name, source)
            if v.shape != t.shape:
                raise InputError(source, None, name, f"has {v.shape[0]} values but t has {t.shape[0]}")
            cols.append(v)
        with np.errstate(over="ignore", invalid="ignore"):     # overflow is reported just below
            per_channel = not_a_knot_coefficients(t, np.column_stack(cols))
        if not np.all(np.isfinite(per_channel)):
            raise InputError(source, None, "t", "knot spacing too small or too large: the spline coefficients overflow")
        return cls(t, dict(zip(CHANNELS, per_channel)))

    @classmethod
    def from_route(cls, route, indices=None) -> "SplineReference":
        """The reference through the route rows ``indices`` (0-based, strictly increasing; None = all)."""
        if indices is None:
            idx = np.arange(route.n)
        else:
            idx = np.asarray(indices)
            if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
                raise InputError(route.source, None, "indices", "must be a 1-D array of integer row numbers")
            if idx.size < 2:
                raise InputError(route.source, None, "indices", f"at least 2 rows are needed, got {idx.size}")
            if idx[0] < 0 or idx[-1] >= route.n or np.any(np.diff(idx) <= 0):
                raise InputError(route.source, None, "indices",
                                 f"must strictly increase within 0..{route.n - 1}")
        return cls.fit(route.t[idx], route.x[idx], route.y[idx], route.z[idx], route.yaw_rad[idx],
                       source=route.source)

    # ---- shape ----------------------------------------------------------------------------------------
    @property
    def knot_count(self) -> int:
        return int(self.breaks.shape[0])

    @property
    def t_start(self) -> float:
        return float(self.breaks[0])

    @property
    def t_end(self) -> float:
        return float(self.breaks[-1])

    def __repr__(self) -> str:
        return f"SplineReference(K={self.knot_count}, t=[{self.t_start:g}, {self.t_end:g}] s)"

    # ---- evaluation -------------------------------------------------------------------------------------
    def evaluate(self, t, derivative: int = 0) -> np.ndarray:
        """All four channels (x, y, z, psi) or their 1st/2nd/3rd time derivative at t: shape (..., 4)."""
        t = np.asarray(t, dtype=np.float64)
        i = np.clip(np.searchsorted(self.breaks, t, side="right") - 1, 0, self.knot_count - 2)
        h = (t - self.breaks[i])[..., None]
        c = self._c[i]                             # (..., 4 powers, 4 channels)
        c3, c2, c1, c0 = c[..., 0, :], c[..., 1, :], c[..., 2, :], c[..., 3, :]
        if derivative == 0:
            return ((c3 * h + c2) * h + c1) * h + c0
        if derivative == 1:
            return (3.0 * c3 * h + 2.0 * c2) * h + c1
        if derivative == 2:
            return 6.0 * c3 * h + 2.0 * c2
        if derivative == 3:
            return 6.0 * c3 * np.ones_like(h)
        raise ValueError(f"derivative must be 0..3, got {derivative}")

    def position(self, t) -> np.ndarray:
        """Desired NED position [x_d, y_d, z_d] (..., 3), eq. (16)."""
        return self.evaluate(t)[..., :3]

    def velocity(self, t) -> np.ndarray:
        return self.evaluate(t, 1)[..., :3]

    def acceleration(self, t) -> np.ndarray:
        return self.evaluate(t, 2)[..., :3]

    def heading(self, t) -> np.ndarray:
        """Desired heading psi_d, rad, unwrapped (eq. 17)."""
        return self.evaluate(t)[..., 3]

    def heading_deg(self, t) -> np.ndarray:
        """Desired heading in degrees clockwise from north, wrapped to [0, 360)."""
        return np.mod(np.degrees(self.heading(t)), 360.0)

    def yaw_rate(self, t) -> np.ndarray:
        """d psi_d / dt, rad/s."""
        return self.evaluate(t, 1)[..., 3]

    def surge_speed(self, t) -> np.ndarray:
        """Desired surge u_d = xdot cos(psi_d) + ydot sin(psi_d) (theta_d = 0, eq. 18), m/s."""
        q, qdot = self.evaluate(t), self.evaluate(t, 1)
        psi = q[..., 3]
        return qdot[..., 0] * np.cos(psi) + qdot[..., 1] * np.sin(psi)

    # ---- Matlab pp form ---------------------------------------------------------------------------------
    def to_pp(self) -> dict[str, Any]:
        """JSON-able Matlab-style pp: breaks (K,), coefs per channel (K-1) x 4 (c3 c2 c1 c0); yaw in rad."""
        return {"form": "pp", "order": ORDER, "breaks": self.breaks.tolist(),
                "coefs": {ch: self.coefs[ch].tolist() for ch in CHANNELS}}

    @classmethod
    def from_pp(cls, d: Any, source: str = "pp") -> "SplineReference":
        """Parse a pp dict (as from `to_pp` / JSON), validating keys, shapes and finiteness."""
        if not isinstance(d, dict):
            raise InputError(source, None, None, f"pp must be an object, got {type(d).__name__}")
        for key in d:
            if key not in PP_KEYS:
                raise InputError(source, None, printable(key), f"unknown key (known: {', '.join(PP_KEYS)})")
        for key in PP_KEYS:
            if key not in d:
                raise InputError(source, None, key, "required key is missing")
        if d["form"] != "pp":
            raise InputError(source, None, "form", f"must be 'pp', got {d['form']!r}")
        if type(d["order"]) is not int or d["order"] != ORDER:
            raise InputError(source, None, "order", f"must be {ORDER} (cubic), got {d['order']!r}")
        breaks = _finite_array(d["breaks"], "breaks", source, ndim=1)
        if breaks.shape[0] < 2:
            raise InputError(source, None, "breaks", f"at least 2 breaks are needed, got {breaks.shape[0]}")
        if np.any(np.diff(breaks) <= 0):
            raise InputError(source, None, "breaks", "must strictly increase")
        coefs = d["coefs"]
        if not isinstance(coefs, dict) or set(coefs) != set(CHANNELS):
            got = sorted(map(str, coefs)) if isinstance(coefs, dict) else type(coefs).__name__
            raise InputError(source, None, "coefs", f"must map exactly {', '.join(CHANNELS)}, got {got}")
        arrays = {}
        for ch in CHANNELS:
            a = _finite_array(coefs[ch], f"coefs.{ch}", source, ndim=2)
            if a.shape != (breaks.shape[0] - 1, ORDER):
                raise InputError(source, None, f"coefs.{ch}",
                                 f"shape {a.shape} must be ({breaks.shape[0] - 1}, {ORDER}) for "
                                 f"{breaks.shape[0]} breaks")
            arrays[ch] = a
        return cls(breaks, arrays)


def _finite_array(value: Any, name: str, source: str, ndim: int) -> np.ndarray:
    if isinstance(value, (str, bytes, dict)) or _has_bool(value):
        raise InputError(source, None, name, "must be an array of numbers")
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(source, None, name, "must be a rectangular array of numbers") from None
    if a.ndim != ndim:
        raise InputError(source, None, name, f"must be {ndim}-D, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(source, None, name, "values must be finite (no NaN/inf)")
    return a


def _has_bool(value: Any) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return isinstance(value, np.ndarray) and value.dtype == np.bool_


def _finite_vector(value: Any, name: str, source: str) -> np.ndarray:
    return _finite_array(value, name, source, ndim=1)

