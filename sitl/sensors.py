"""Sensors of the SITL vehicle: pressure depth, attitude (AHRS), rates (gyro), DVL velocity and altitude,
a navigation position, leak detector and water temperature; seeded noise and bias per sensor.

Every reading is truth + bias + sd * N(0, 1); the navigation position also carries a random-walk drift
(DVL-aided dead reckoning, horizontal only), sd ``nav_drift_m_sqrt_s`` per sqrt(second). One vector of normal draws per
reading in a fixed order keeps a seeded run reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

ATMOSPHERIC_PRESSURE_PA = 101325.0


@dataclass(frozen=True)
class NoiseSpec:
    sd: float = 0.0          # standard deviation of white noise (sensor unit, SI/radians)
    bias: float = 0.0        # constant offset


@dataclass(frozen=True)
class SensorConfig:
    depth: NoiseSpec = field(default_factory=NoiseSpec)            # m
    attitude: NoiseSpec = field(default_factory=NoiseSpec)         # rad (roll, pitch, yaw)
    gyro: NoiseSpec = field(default_factory=NoiseSpec)             # rad/s
    dvl: NoiseSpec = field(default_factory=NoiseSpec)              # m/s
    altitude: NoiseSpec = field(default_factory=NoiseSpec)         # m
    nav: NoiseSpec = field(default_factory=NoiseSpec)              # m
    temperature: NoiseSpec = field(default_factory=NoiseSpec)      # deg C
    nav_drift_m_sqrt_s: float = 0.0
    dvl_max_altitude_m: float = 30.0                               # bottom lock range
    atmospheric_pressure_pa: float = ATMOSPHERIC_PRESSURE_PA

    @classmethod
    def ideal(cls) -> "SensorConfig":
        return cls()


@dataclass(frozen=True, slots=True)
class SensorReadings:
    t: float
    depth_m: float
    pressure_pa: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float            # wrapped to [-pi, pi)
    p: float
    q: float
    r: float
    dvl_u: float              # body velocity over ground (m/s)
    dvl_v: float
    dvl_w: float
    altitude_m: float         # nan without bottom lock
    nav_x: float
    nav_y: float
    nav_z: float
    leak: bool
    water_temp_c: float


def wrap_pi(angle: float) -> float:
    """Smallest signed angle in [-pi, pi) (Fossen gnc.ssa)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class Sensors:
    """Turns the plant's true state into ``SensorReadings`` with the configured, seeded errors."""

    _DRAWS = 18     # depth 1, attitude 3, gyro 3, dvl 3, altitude 1, nav 3, temperature 1, drift 2 (+1 spare)

    def __init__(self, config: SensorConfig | None = None, seed: int = 0) -> None:
        self.config = config or SensorConfig()
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng([self.seed, 0x5E75])     # independent stream from the plant's
        self._drift = [0.0, 0.0, 0.0]
        self._last_t: float | None = None
        self._block: list[list[float]] = []
        self._next = 0

    def _draws(self) -> list[float]:
        """The next 18 standard normals; drawn 256 readings at a time (same numbers, less overhead)."""
        if self._next >= len(self._block):
            self._block = self._rng.standard_normal((256, self._DRAWS)).tolist()
            self._next = 0
        self._next += 1
        return self._block[self._next - 1]

    def read(self, t: float, eta, nu, altitude_m: float, leak: bool, water_temp_c: float,
             rho: float, g: float) -> SensorReadings:
        c = self.config
        xi = self._draws()
        if c.nav_drift_m_sqrt_s and self._last_t is not None and t > self._last_t:
            k = c.nav_drift_m_sqrt_s * math.sqrt(t - self._last_t)
            self._drift = [self._drift[0] + k * xi[15], self._drift[1] + k * xi[16], 0.0]   # horizontal only
        self._last_t = t
        x, y, z, phi, theta, psi = eta
        u, v, w, p, q, r = nu
        depth = z + c.depth.bias + c.depth.sd * xi[0]
        a, gy, d = c.attitude, c.gyro, c.dvl
        if math.isfinite(altitude_m) and altitude_m <= c.dvl_max_altitude_m:
            altitude = altitude_m + c.altitude.bias + c.altitude.sd * xi[10]
        else:
            altitude = math.nan
        n = c.nav
        return SensorReadings(
            t=t, depth_m=depth, pressure_pa=c.atmospheric_pressure_pa + rho * g * depth,
            roll_rad=phi + a.bias + a.sd * xi[1], pitch_rad=theta + a.bias + a.sd * xi[2],
            yaw_rad=wrap_pi(psi + a.bias + a.sd * xi[3]),
            p=p + gy.bias + gy.sd * xi[4], q=q + gy.bias + gy.sd * xi[5], r=r + gy.bias + gy.sd * xi[6],
            dvl_u=u + d.bias + d.sd * xi[7], dvl_v=v + d.bias + d.sd * xi[8], dvl_w=w + d.bias + d.sd * xi[9],
            altitude_m=altitude,
            nav_x=x + self._drift[0] + n.bias + n.sd * xi[11], nav_y=y + self._drift[1] + n.bias + n.sd * xi[12],
            nav_z=z + self._drift[2] + n.bias + n.sd * xi[13],
            leak=bool(leak),
            water_temp_c=water_temp_c + c.temperature.bias + c.temperature.sd * xi[14])
