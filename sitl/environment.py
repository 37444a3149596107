"""The water around the vehicle: current (uniform or layered in depth), a hydrothermal vent plume,
seeded Gauss-Markov turbulence and the seabed.

Frames: NED metres, z = depth positive down. A current's direction is where it flows TOWARDS, clockwise
from north (Fossen's beta_c). Velocities returned are NED, m/s; the plume rises, so its vertical
component is negative (upwards).

Vent plume: buoyant-plume similarity of Morton, Taylor & Turner (1956). With height h above the vent and
the virtual-origin offset h0 (so the plume has its source radius at the vent), H = h + h0:
    radius      b(H) = 6/5 alpha H                               (linear spreading, entrainment alpha)
    centreline  w_c(H) = w_ref (H_ref / H)^(1/3)                 (point source of buoyancy)
    profile     w(r, H) = w_c(H) exp(-r^2 / b^2)                 (Gaussian)
    inflow      u_r(r, H) = -(b^2 w_c) / (2 r H) [5/3 (1 - E) + 2 r^2/b^2 E],  E = exp(-r^2/b^2)
the inflow following from continuity of that profile (it is ~alpha w_c at r = b, the MTT entrainment
velocity). The axis leans ``tilt`` from the vertical towards ``tilt_direction``; w acts along the axis.
Temperature anomaly decays like the buoyancy, ~H^(-5/3), on the same Gaussian.
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------------
# Current
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CurrentLayer:
    depth_m: float
    speed_m_s: float
    direction_deg: float          # flowing towards, clockwise from north


class Current:
    """Horizontal current, uniform or piecewise-linear in depth between layers (NED components interpolated)."""

    def __init__(self, speed_m_s: float = 0.0, direction_deg: float = 0.0,
                 layers: list[CurrentLayer] | tuple[CurrentLayer, ...] = ()) -> None:
        self.layers = tuple(sorted(layers, key=lambda layer: layer.depth_m))
        if self.layers:
            self._depths = [layer.depth_m for layer in self.layers]
            self._north = [layer.speed_m_s * math.cos(math.radians(layer.direction_deg)) for layer in self.layers]
            self._east = [layer.speed_m_s * math.sin(math.radians(layer.direction_deg)) for layer in self.layers]
        else:
            beta = math.radians(direction_deg)
            self._uniform = (speed_m_s * math.cos(beta), speed_m_s * math.sin(beta))
        self.speed_m_s = speed_m_s
        self.direction_deg = direction_deg

    def north_east(self, z: float) -> tuple[float, float]:
        if not self.layers:
            return self._uniform
        depths = self._depths
        if z <= depths[0]:
            return self._north[0], self._east[0]
        if z >= depths[-1]:
            return self._north[-1], self._east[-1]
        i = bisect.bisect_right(depths, z)
        f = (z - depths[i - 1]) / (depths[i] - depths[i - 1])
        return (self._north[i - 1] + f * (self._north[i] - self._north[i - 1]),
                self._east[i - 1] + f * (self._east[i] - self._east[i - 1]))


# --------------------------------------------------------------------------------------------------
# Vent plume (Morton-Taylor-Turner)
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class VentPlume:
    x_m: float
    y_m: float
    vent_depth_m: float                   # depth of the vent mouth (on the seabed)
    speed_m_s: float = 0.18               # centreline speed at reference_height_m
    reference_height_m: float = 2.0       # height above the vent where speed_m_s holds
    tilt_deg: float = 2.5                 # axis angle from the vertical
    tilt_direction_deg: float = 0.0       # the axis leans towards this heading
    entrainment_alpha: float = 0.1        # MTT entrainment coefficient
    source_radius_m: float = 0.2          # plume radius at the vent mouth
    max_height_m: float = 60.0            # rise height: flow fades to zero over its top 20 %
    entrainment_inflow: bool = True
    temperature_anomaly_c: float = 0.0    # centreline anomaly at reference_height_m

    def __post_init__(self) -> None:
        spread = 1.2 * self.entrainment_alpha                        # db/dH = 6/5 alpha
        tilt, azimuth = math.radians(self.tilt_deg), math.radians(self.tilt_direction_deg)
        h0 = self.source_radius_m / spread
        object.__setattr__(self, "_spread", spread)
        object.__setattr__(self, "_h0", h0)
        object.__setattr__(self, "_h_ref", self.reference_height_m + h0)
        object.__setattr__(self, "_lean", (math.tan(tilt) * math.cos(azimuth), math.tan(tilt) * math.sin(azimuth)))
        object.__setattr__(self, "_axis", (math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth),
                                           -math.cos(tilt)))

    def _profile(self, x: float, y: float, z: float):
        """(H, b, r^2/b^2, dx, dy, r, fade) at a point above the vent, or None below it / above the rise height."""
        h = self.vent_depth_m - z
        if h <= 0.0 or h >= self.max_height_m:
            return None
        H = h + self._h0
        b = self._spread * H
        lean_n, lean_e = self._lean
        dx, dy = x - (self.x_m + h * lean_n), y - (self.y_m + h * lean_e)
        r2 = dx * dx + dy * dy
        top = 0.8 * self.max_height_m
        fade = 1.0 if h <= top else 0.5 * (1.0 + math.cos(math.pi * (h - top) / (self.max_height_m - top)))
        return H, b, r2 / (b * b), dx, dy, r2, fade

    def centreline_speed(self, height_m: float) -> float:
        return self.speed_m_s * (self._h_ref / (height_m + self._h0)) ** (1.0 / 3.0)

    def radius_m(self, height_m: float) -> float:
        return self._spread * (height_m + self._h0)

    def velocity(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        prof = self._profile(x, y, z)
        if prof is None:
            return 0.0, 0.0, 0.0
        H, b, xi2, dx, dy, r2, fade = prof
        w_c = self.speed_m_s * (self._h_ref / H) ** (1.0 / 3.0) * fade
        E = math.exp(-xi2)
        w = w_c * E
        an, ae, ad = self._axis
        vn, ve, vd = w * an, w * ae, w * ad
        if self.entrainment_inflow and r2 > 1e-12:
            r = math.sqrt(r2)
            u_in = -(b * b * w_c) / (2.0 * r * H) * ((5.0 / 3.0) * (1.0 - E) + 2.0 * xi2 * E)
            vn += u_in * dx / r
            ve += u_in * dy / r
        return vn, ve, vd

    def temperature_anomaly(self, x: float, y: float, z: float) -> float:
        prof = self._profile(x, y, z) if self.temperature_anomaly_c else None
        if prof is None:
            return 0.0
        H, _, xi2, *_, fade = prof
        return self.temperature_anomaly_c * (self._h_ref / H) ** (5.0 / 3.0) * math.exp(-xi2) * fade


# --------------------------------------------------------------------------------------------------
# Turbulence: first-order Gauss-Markov velocity, exact discretisation for any time increment
# --------------------------------------------------------------------------------------------------

class GaussMarkovTurbulence:
    """b_dot = -b / tau + w: stationary sd ``sigma``, correlation time ``tau``; seeded, spatially uniform.

    Sampled at non-decreasing times; x(t + d) = exp(-d/tau) x(t) + sigma sqrt(1 - exp(-2d/tau)) N(0, 1)
    holds for any d, so the path does not depend on how often it is sampled. Asking for an earlier time
    returns the latest value (the process cannot run backwards); ``reset`` restarts it.
    """

    def __init__(self, sigma_m_s: float, time_constant_s: float, vertical_sigma_m_s: float | None = None,
                 seed: int = 0) -> None:
        self.sigma = (sigma_m_s, sigma_m_s, sigma_m_s if vertical_sigma_m_s is None else vertical_sigma_m_s)
        self.tau = time_constant_s
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng(self.seed)
        self._t = 0.0
        self._value = tuple(float(v) for v in self._rng.standard_normal(3) * self.sigma)   # stationary start

    def sample(self, t: float) -> tuple[float, float, float]:
        d = t - self._t
        if d > 0.0:
            phi = math.exp(-d / self.tau)
            k = math.sqrt(1.0 - phi * phi)
            xi = self._rng.standard_normal(3)
            s = self.sigma
            v = self._value
            self._value = (phi * v[0] + k * s[0] * xi[0], phi * v[1] + k * s[1] * xi[1], phi * v[2] + k * s[2] * xi[2])
            self._t = t
        return self._value


# --------------------------------------------------------------------------------------------------
# Seabed
# --------------------------------------------------------------------------------------------------

class FlatSeabed:
    def __init__(self, depth_m: float) -> None:
        self.depth_m = depth_m

    def depth_at(self, x: float, y: float) -> float:
        return self.depth_m


class GridSeabed:
    """Seabed depth on a regular grid (x north, y east), bilinear inside, edge value outside."""

    def __init__(self, x_m, y_m, depth_m) -> None:
        self.x = np.asarray(x_m, float)
        self.y = np.asarray(y_m, float)
        self.depth = np.asarray(depth_m, float)
        if self.depth.shape != (self.x.size, self.y.size):
            raise ValueError(f"seabed grid shape {self.depth.shape} != ({self.x.size}, {self.y.size})")
        self._x0, self._dx = float(self.x[0]), float(self.x[1] - self.x[0])
        self._y0, self._dy = float(self.y[0]), float(self.y[1] - self.y[0])
        self._nx, self._ny = self.x.size, self.y.size
        self._rows = self.depth.tolist()

    def depth_at(self, x: float, y: float) -> float:
        fx = min(max((x - self._x0) / self._dx, 0.0), self._nx - 1.000001)
        fy = min(max((y - self._y0) / self._dy, 0.0), self._ny - 1.000001)
        i, j = int(fx), int(fy)
        tx, ty = fx - i, fy - j
        row0, row1 = self._rows[i], self._rows[i + 1]
        return ((1 - tx) * ((1 - ty) * row0[j] + ty * row0[j + 1])
                + tx * ((1 - ty) * row1[j] + ty * row1[j + 1]))


# --------------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------------

@dataclass
class Environment:
    """Water velocity, seabed and temperature where the vehicle is; built from a scenario."""

    current: Current = field(default_factory=Current)
    plume: VentPlume | None = None
    turbulence: GaussMarkovTurbulence | None = None
    seabed: FlatSeabed | GridSeabed | object | None = None      # anything with depth_at(x, y)
    water_temperature_c: float = 4.0                            # ambient

    @classmethod
    def from_scenario(cls, name_or_path: str = "default") -> "Environment":
        from sitl.scenario import load_scenario
        return load_scenario(name_or_path).environment

    def reset(self, seed: int | None = None) -> None:
        if self.turbulence is not None:
            self.turbulence.reset(seed)

    # -- fast scalar path used by the plant --------------------------------------------------------
    def water_velocity_tuple(self, x: float, y: float, z: float, t: float) -> tuple[float, float, float]:
        vn, ve = self.current.north_east(z)
        vd = 0.0
        if self.plume is not None:
            pn, pe, pd = self.plume.velocity(x, y, z)
            vn, ve, vd = vn + pn, ve + pe, pd
        if self.turbulence is not None:
            tn, te, td = self.turbulence.sample(t)
            vn, ve, vd = vn + tn, ve + te, vd + td
        return vn, ve, vd

    # -- contract API (arrays) ---------------------------------------------------------------------
    def current_ned(self, z: float) -> np.ndarray:
        vn, ve = self.current.north_east(z)
        return np.array([vn, ve, 0.0])

    def plume_velocity(self, x: float, y: float, z: float) -> np.ndarray:
        if self.plume is None:
            return np.zeros(3)
        return np.array(self.plume.velocity(x, y, z))

    def water_velocity(self, x: float, y: float, z: float, t: float = 0.0) -> np.ndarray:
        return np.array(self.water_velocity_tuple(x, y, z, t))

    def depth_of_seabed(self, x: float, y: float) -> float:
        return math.inf if self.seabed is None else float(self.seabed.depth_at(x, y))

    def temperature_c(self, x: float, y: float, z: float) -> float:
        anomaly = self.plume.temperature_anomaly(x, y, z) if self.plume is not None else 0.0
        return self.water_temperature_c + anomaly
