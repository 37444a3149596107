"""The SITL plant: vehicle + water + actuators + sensors + faults, integrated with fixed-step RK4.

State integrated: position, attitude as a unit quaternion (no Euler singularity; ``eta`` reports zyx
Euler angles) and the velocity relative to the water nu_r.
The water velocity v_c (current + plume + turbulence, NED) is sampled once per step at the vehicle's
position and held over the step (zero-order hold); for a v_c constant in NED, nu_c = R^T v_c has
d/dt nu_c = nu_c x omega, which is exactly what integrating nu_r with eta_dot = J(eta) nu_r + [v_c; 0]
accounts for, so the over-ground velocity nu = nu_r + [R^T v_c; 0] (Fossen 2021, relative-velocity model).

Between steps the water seen by the vehicle changes for two reasons, treated differently:
- the water itself accelerates (turbulence, a time-varying current, a parcel rising through the plume):
  a neutrally buoyant body follows that material acceleration Dv_c/Dt (Froude-Krylov plus added-mass
  force), so nu_r is unchanged by it;
- the vehicle moves through a spatially varying flow (crossing the plume, diving through shear): that
  change is NOT a force on the body, its velocity over ground is unchanged and nu_r takes the difference.
The material part is measured by sampling the water where the previous sample's parcel has drifted to
(x + v_c dt, at the new time); the rest ("slip") is taken out of nu_r. A vehicle crossing the vent
plume is thus pushed up gradually by drag and lift, not lifted instantly.

Actuators: the command is saturated to the fin and rpm limits, then each actuator follows a first-order
lag (time constants from the vehicle file), optionally slew-rate limited (``max_rate_*`` keys). The lag
is solved exactly over the step, so the RK4 stages see the actuator at t, t + dt/2 and t + dt. Faults: a failed propeller spins down to 0 rpm whatever it is
told; a jammed fin holds its angle; a leak raises the sensors' leak flag and, with a rate, adds weight.

``psi`` in ``eta`` is continuous (not wrapped); the sensors report yaw wrapped to [-pi, pi).
``crashed`` means the hull touches the seabed (altitude of the centre below half the diameter); it cannot
sink through it (an inelastic contact keeps it on the bottom, sliding, until it lifts off). The
surface is not a crash (SURFACE mode ends there): ``surfaced`` means the hull breaks the surface, where
buoyancy fades with the submerged fraction.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sitl.environment import Environment
from sitl.sensors import SensorConfig, SensorReadings, Sensors, wrap_pi
from sitl.vehicle import (VehicleModel, VehicleParams, euler_to_quaternion, load_vehicle, quaternion_to_euler,
                          rk4_step, rotation_from_quaternion)

log = logging.getLogger(__name__)

DEFAULT_DT_S = 0.02


@dataclass
class ActuatorCommand:
    """Commanded actuator positions (Fossen's convention).

    rudder_rad > 0 gives a positive yaw moment (turn to starboard); stern_rad > 0 pitches the bow down
    (dive); rpm > 0 drives forward. Values beyond the vehicle's limits are saturated.
    """

    rudder_rad: float = 0.0
    stern_rad: float = 0.0
    rpm: float = 0.0


@dataclass
class Faults:
    propeller_failed: bool = False
    rudder_jammed_rad: float | None = None
    stern_jammed_rad: float | None = None
    leak: bool = False
    leak_rate_kg_s: float = 0.0          # water taken in per second while leaking (adds weight only)


FAULT_KINDS = ("propeller_failure", "rudder_jam", "stern_jam", "leak", "clear")


@dataclass(frozen=True)
class FaultEvent:
    """A scheduled fault: at ``at_s`` seconds of SITL time apply ``kind`` (``value``: jam angle in rad,
    None = jam where the fin is; leak rate in kg/s)."""

    at_s: float
    kind: str
    value: float | None = None

    def apply(self, plant: "Plant") -> None:
        f = plant.faults
        if self.kind == "propeller_failure":
            f.propeller_failed = True
        elif self.kind == "rudder_jam":
            f.rudder_jammed_rad = float(plant.actuators[0]) if self.value is None else self.value
        elif self.kind == "stern_jam":
            f.stern_jammed_rad = float(plant.actuators[1]) if self.value is None else self.value
        elif self.kind == "leak":
            f.leak = True
            f.leak_rate_kg_s = self.value or 0.0
        elif self.kind == "clear":
            plant.faults = Faults()
        else:
            raise ValueError(f"unknown fault kind {self.kind!r}")
        log.warning("fault injected at t=%.2f s: %s %s", plant.t, self.kind,
                    "" if self.value is None else f"{self.value:g}")


def _clip(value: float, limit: float) -> float:
    return limit if value > limit else (-limit if value < -limit else value)


class Plant:
    """6-DOF vehicle in its environment, advanced by ``step`` with fixed-step RK4."""

    def __init__(self, vehicle: VehicleParams | None = None, environment: Environment | None = None, *,
                 dt: float = DEFAULT_DT_S, seed: int = 0, eta0=None, nu0=None,
                 sensor_config: SensorConfig | None = None, fault_schedule=()) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0.0 < dt <= 0.5):
            raise ValueError(f"dt must be in (0, 0.5] s, got {dt!r}")
        self.vehicle = vehicle if vehicle is not None else load_vehicle("remus100")
        self.environment = environment if environment is not None else Environment()
        self.model = VehicleModel(self.vehicle)
        self._constants = self.model.constants
        self.dt = float(dt)
        self.seed = seed
        self.sensor_config = sensor_config or SensorConfig()
        self.sensors = Sensors(self.sensor_config, seed)
        self.fault_schedule = tuple(sorted(fault_schedule, key=lambda event: event.at_s))
        v = self.vehicle
        self._limits = (v.max_rudder_rad, v.max_stern_rad, v.max_rpm)
        # exact first-order lag over half and full steps: a(t) = c + (a0 - c) exp(-t/T)
        self._lag_half = np.array([math.exp(-0.5 * self.dt / T) for T in
                                   (v.rudder_time_constant_s, v.stern_time_constant_s, v.rpm_time_constant_s)])
        self._lag_full = self._lag_half ** 2
        self._max_step = np.array([v.max_rudder_rate_rad_s, v.max_stern_rate_rad_s, v.max_rpm_rate]) * self.dt
        self._bad_command_logged = False
        self.reset(eta0, nu0)

    # -- state --------------------------------------------------------------------------------------
    def reset(self, eta0=None, nu0=None) -> None:
        """Back to t = 0, actuators at rest, faults cleared, seeded noise restarted; at eta0 with over-ground
        velocity nu0, each defaulting to the last one given (at construction or to reset; zeros if none)."""
        if eta0 is not None or not hasattr(self, "_eta0"):
            self._eta0 = [0.0] * 6 if eta0 is None else [float(v) for v in np.asarray(eta0, float).reshape(6)]
        if nu0 is not None or not hasattr(self, "_nu0"):
            self._nu0 = [0.0] * 6 if nu0 is None else [float(v) for v in np.asarray(nu0, float).reshape(6)]
        eta, nu = list(self._eta0), list(self._nu0)
        self.t = 0.0
        self._steps = 0
        self.faults = Faults()
        self._next_fault = 0
        self._act = np.zeros(3)
        self._leaked_kg = 0.0
        self._on_seabed = False
        self.environment.reset(self.seed)
        self.sensors.reset(self.seed)
        self._water = self.environment.water_velocity_tuple(eta[0], eta[1], eta[2], 0.0)
        self._water_at = (eta[0], eta[1], eta[2])
        self._set_state(eta, self._relative(eta, nu, self._water))

    def _set_state(self, eta: list[float], nu_r: list[float]) -> None:
        """State vector (position, unit quaternion, nu_r) from Euler eta; keeps eta as given (psi unwrapped)."""
        self._s = np.array(eta[0:3] + list(euler_to_quaternion(eta[3], eta[4], eta[5])) + nu_r, dtype=np.float64)
        self._eta = list(eta)

    def _update_eta(self) -> None:
        """Euler angles of the new quaternion, psi kept continuous across +-pi (turns are counted)."""
        s = self._s.tolist()
        phi, theta, psi = quaternion_to_euler(s[3], s[4], s[5], s[6])
        previous = self._eta[5]
        self._eta = [s[0], s[1], s[2], phi, theta, previous + wrap_pi(psi - previous)]

    @staticmethod
    def _relative(eta, nu, water) -> list[float]:
        """nu_r = nu - [R^T v_c; 0]."""
        uc, vc, wc = _water_in_body(eta[3], eta[4], eta[5], water)
        return [nu[0] - uc, nu[1] - vc, nu[2] - wc, nu[3], nu[4], nu[5]]

    def _over_ground(self) -> list[float]:
        eta, nu_r = self._eta, self._s[7:13].tolist()
        uc, vc, wc = _water_in_body(eta[3], eta[4], eta[5], self._water)
        return [nu_r[0] + uc, nu_r[1] + vc, nu_r[2] + wc, nu_r[3], nu_r[4], nu_r[5]]

    @property
    def eta(self) -> np.ndarray:
        """(x, y, z, phi, theta, psi): NED position, z = depth; zyx Euler angles, psi continuous (unwrapped)."""
        return np.array(self._eta)

    @eta.setter
    def eta(self, value) -> None:
        nu = self._over_ground()
        eta = [float(v) for v in np.asarray(value, float).reshape(6)]
        self._set_state(eta, self._relative(eta, nu, self._water))

    @property
    def nu(self) -> np.ndarray:
        """Body velocity over ground (u, v, w, p, q, r)."""
        return np.array(self._over_ground())

    @nu.setter
    def nu(self, value) -> None:
        nu = [float(v) for v in np.asarray(value, float).reshape(6)]
        self._set_state(self._eta, self._relative(self._eta, nu, self._water))

    @property
    def nu_r(self) -> np.ndarray:
        """Body velocity relative to the water."""
        return self._s[7:13].copy()

    @property
    def quaternion(self) -> np.ndarray:
        """Attitude as the integrated unit quaternion (eta, eps1, eps2, eps3)."""
        return self._s[3:7].copy()

    @property
    def water_velocity_ned(self) -> np.ndarray:
        """The water velocity held over the last step (NED)."""
        return np.array(self._water)

    @property
    def actuators(self) -> np.ndarray:
        """Actual rudder (rad), stern planes (rad), propeller (rpm)."""
        return self._act.copy()

    @property
    def altitude_m(self) -> float:
        x, y, z = self._eta[0:3]
        return self.environment.depth_of_seabed(x, y) - z

    @property
    def crashed(self) -> bool:
        return self.altitude_m < 0.5 * self.vehicle.diameter_m + 1e-6

    @property
    def surfaced(self) -> bool:
        return self._eta[2] < 0.5 * self.vehicle.diameter_m

    @property
    def weight_n(self) -> float:
        return (self.vehicle.mass_kg + self._leaked_kg) * self.vehicle.g_m_s2

    @property
    def speed_through_water_m_s(self) -> float:
        return float(np.linalg.norm(self._s[7:10]))

    def kinetic_energy_relative_j(self) -> float:
        """1/2 nu_r^T M nu_r: kinetic energy of vehicle plus added mass relative to the water."""
        nu_r = self.nu_r
        return 0.5 * float(nu_r @ self.model.M @ nu_r)

    # -- integration ----------------------------------------------------------------------------------
    def _actuator_targets(self, command: ActuatorCommand) -> tuple[float, float, float]:
        raw = (command.rudder_rad, command.stern_rad, command.rpm)
        try:
            values = tuple(float(v) for v in raw)
        except (TypeError, ValueError):
            values = (math.nan,)
        if not all(math.isfinite(v) for v in values):
            if not self._bad_command_logged:
                log.warning("rejected non-finite actuator command %r; holding the actuators", raw)
                self._bad_command_logged = True
            return tuple(self._act.tolist())
        lim_r, lim_s, lim_n = self._limits
        f = self.faults
        return (_clip(values[0], lim_r) if f.rudder_jammed_rad is None else _clip(f.rudder_jammed_rad, lim_r),
                _clip(values[1], lim_s) if f.stern_jammed_rad is None else _clip(f.stern_jammed_rad, lim_s),
                0.0 if f.propeller_failed else _clip(values[2], lim_n))

    def _apply_due_faults(self) -> None:
        schedule = self.fault_schedule
        while self._next_fault < len(schedule) and schedule[self._next_fault].at_s <= self.t + 1e-9:
            schedule[self._next_fault].apply(self)
            self._next_fault += 1

    def step(self, command: ActuatorCommand) -> None:
        """Advance one dt with RK4; the water velocity is held over the step."""
        if self._next_fault < len(self.fault_schedule):
            self._apply_due_faults()
        s = self._s
        x, y, z = self._eta[0:3]
        dt = self.dt
        env = self.environment
        water = env.water_velocity_tuple(x, y, z, self.t)
        previous = self._water
        if water != previous:
            self._take_slip_out_of_nu_r(water, previous)
        self._water = water
        self._water_at = (x, y, z)
        target = self._actuator_targets(command)
        f = self.faults
        if f.rudder_jammed_rad is not None:
            self._act[0] = target[0]
        if f.stern_jammed_rad is not None:
            self._act[1] = target[1]
        if f.leak and f.leak_rate_kg_s:
            self._leaked_kg += f.leak_rate_kg_s * dt
        W = (self.vehicle.mass_kg + self._leaked_kg) * self.vehicle.g_m_s2
        self._s = rk4_step(s, self._act, target[0], target[1], target[2], self._lag_half, self._lag_full,
                           self._max_step, water[0], water[1], water[2], W, dt, self._constants)
        self._steps += 1
        self.t = self._steps * dt
        self._update_eta()
        if self.environment.seabed is not None:
            self._seabed_contact()

    def _take_slip_out_of_nu_r(self, water, previous) -> None:
        """Keep the over-ground velocity through the spatial part of a change of water (module docstring)."""
        dt = self.dt
        px, py, pz = self._water_at
        parcel = self.environment.water_velocity_tuple(px + previous[0] * dt, py + previous[1] * dt,
                                                       pz + previous[2] * dt, self.t)
        slip = (water[0] - parcel[0], water[1] - parcel[1], water[2] - parcel[2])
        eta = self._eta
        su, sv, sw = _water_in_body(eta[3], eta[4], eta[5], slip)
        self._s[7] -= su
        self._s[8] -= sv
        self._s[9] -= sw

    def _seabed_contact(self) -> None:
        """The hull rests on the seabed: no sinking through it (inelastic, the hull may slide along it)."""
        eta = self._eta
        floor = self.environment.depth_of_seabed(eta[0], eta[1]) - 0.5 * self.vehicle.diameter_m
        if eta[2] <= floor:
            if eta[2] < floor - 0.1:                       # lifted off clearly: the next touch is news
                self._on_seabed = False
            return
        if not self._on_seabed:
            log.warning("t=%.2f s: hull hit the seabed at (%.1f, %.1f) depth %.2f m", self.t, eta[0], eta[1], floor)
            self._on_seabed = True
        R = rotation_from_quaternion(*self._s[3:7].tolist())
        v_ned = R @ np.array(self._over_ground()[0:3])
        v_ned[2] = min(v_ned[2], 0.0)
        rel = R.T @ (v_ned - np.asarray(self._water))
        self._s[2] = floor
        self._s[7:10] = rel
        self._eta[2] = floor

    def run(self, command: ActuatorCommand, seconds: float) -> None:
        """Hold ``command`` for ``seconds`` (rounded to whole steps)."""
        for _ in range(int(round(seconds / self.dt))):
            self.step(command)

    # -- sensing --------------------------------------------------------------------------------------
    def sense(self) -> SensorReadings:
        eta = self._eta
        return self.sensors.read(self.t, eta, self._over_ground(), self.altitude_m, self.faults.leak,
                                 self.environment.temperature_c(eta[0], eta[1], eta[2]), self.vehicle.rho_kg_m3,
                                 self.vehicle.g_m_s2)


def _water_in_body(phi: float, theta: float, psi: float, water) -> tuple[float, float, float]:
    """R(Theta)^T v_c: the water velocity in body axes (eq. (3) transposed)."""
    vn, ve, vd = water
    cphi, sphi, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    return (cpsi * cth * vn + spsi * cth * ve - sth * vd,
            (-spsi * cphi + cpsi * sth * sphi) * vn + (cpsi * cphi + sphi * sth * spsi) * ve + cth * sphi * vd,
            (spsi * sphi + cpsi * cphi * sth) * vn + (-cpsi * sphi + sth * spsi * cphi) * ve + cth * cphi * vd)
