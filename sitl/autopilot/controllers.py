"""Inner loops of a torpedo AUV: heading -> rudder, depth -> pitch -> stern planes, surge -> propeller.

Plain float math (no numpy) because ``update`` runs every 0.02 s step. Sign conventions follow Fossen's
REMUS 100 model: a positive rudder angle delta_r gives a positive (starboard, clockwise) yaw moment and a positive
stern-plane angle delta_s a positive (nose-up) pitch moment; nose-up while moving forward climbs (depth falls).

Fin forces grow with the square of the speed through the water, so both fin loops are gain-scheduled by
``(U_ref / U)^2`` (clamped), which keeps the closed-loop bandwidth roughly constant from 0.5 to 2.5 m/s.
"""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi
GAIN_SCHEDULE_MIN, GAIN_SCHEDULE_MAX = 0.25, 10.0
SURGE_INTEGRATION_BAND = 0.1      # m/s: the feed-forward does the step, the integrator only trims
SURGE_STEADY_ACCEL = 0.01         # m/s^2: slower than this the vehicle has settled; integrate any error
DEPTH_INTEGRATION_BAND = 0.5     # m
HEADING_INTEGRATION_BAND = 0.1   # rad (~6 deg): the integrator trims biases, it does not fly the turn


def wrap_pi(a: float) -> float:
    """Angle wrapped to (-pi, pi] (Fossen's ssa, smallest signed angle)."""
    return (a + math.pi) % TWO_PI - math.pi


def wrap_2pi(a: float) -> float:
    return a % TWO_PI


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def fin_gain_schedule(speed: float, speed_ref: float) -> float:
    """(U_ref / U)^2 clamped: fin lift ~ U^2, so the loop gain stays constant across speeds."""
    u = speed if speed > 0.1 else 0.1
    return clamp((speed_ref / u) ** 2, GAIN_SCHEDULE_MIN, GAIN_SCHEDULE_MAX)


class FinPid:
    """PID with rate feedback on a fin, saturating, with conditional integration (anti-windup).

    out = s(U) * (KP * e - KD * rate) + I,  dI = s(U) * KI * e * dt unless the output is saturated in the
    direction of the error or integration is switched off (far from the target).
    """

    __slots__ = ("integral",)

    def __init__(self) -> None:
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, e: float, rate: float, s: float, kp: float, ki: float, kd: float, imax: float,
             limit: float, dt: float, integrate: bool = True) -> float:
        raw = s * (kp * e - kd * rate) + self.integral
        saturated = (raw >= limit and e > 0.0) or (raw <= -limit and e < 0.0)
        if integrate and not saturated:
            self.integral = clamp(self.integral + s * ki * e * dt, -imax, imax)
        return clamp(raw, -limit, limit)


class HeadingController(FinPid):
    """Heading autopilot on the rudder (Fossen 2021, Sec. 15.3): PID on e = ssa(psi_d - psi), clipped to
    +-HDG_ERR_MAX, with yaw-rate damping; it integrates only within HEADING_INTEGRATION_BAND of the target."""

    __slots__ = ()

    def update(self, cfg, psi_d: float, psi: float, r: float, speed: float, dt: float, fin_max: float) -> float:
        err_max = math.radians(cfg.HDG_ERR_MAX)
        e = clamp(wrap_pi(psi_d - psi), -err_max, err_max)
        return self.step(e, r, fin_gain_schedule(speed, cfg.SPD_GAIN_REF), cfg.HDG_KP, cfg.HDG_KI, cfg.HDG_KD,
                         cfg.HDG_IMAX, fin_max, dt, abs(e) < HEADING_INTEGRATION_BAND)


class PitchController(FinPid):
    """Pitch loop on the stern planes (inner loop of the depth cascade): PID on theta_d - theta with
    pitch-rate damping. The output is a nose-up fin demand; the autopilot maps it to the plant's sign."""

    __slots__ = ()

    def update(self, cfg, theta_d: float, theta: float, q: float, speed: float, dt: float, fin_max: float) -> float:
        return self.step(theta_d - theta, q, fin_gain_schedule(speed, cfg.SPD_GAIN_REF), cfg.PITCH_KP,
                         cfg.PITCH_KI, cfg.PITCH_KD, cfg.PITCH_IMAX, fin_max, dt)


class DepthController:
    """Outer loop of the cascade depth -> pitch: a depth-rate demand realised by pitching.

    A torpedo at forward speed U changes depth at z_dot ~= -U sin(theta) (nose up climbs), so the loop asks
    for z_dot_d = vz_ref - KP * (z - z_d) and turns it into theta_d = -asin(z_dot_d / U), limited to
    +-PITCH_MAX. Dividing by U makes the closed depth loop first order with time constant 1/KP at any speed;
    vz_ref is the feed-forward of a ramping reference. The integrator (within DEPTH_INTEGRATION_BAND) finds
    the trim pitch that a buoyancy offset or a vertical water flow (a vent plume) needs.
    """

    __slots__ = ("integral",)

    def __init__(self) -> None:
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def update(self, cfg, z_d: float, z: float, vz_ref: float, speed: float, dt: float) -> float:
        e = z - z_d
        pitch_max = math.radians(cfg.PITCH_MAX)
        sin_max = math.sin(pitch_max)
        u = speed if speed > 0.3 else 0.3
        z_dot_d = vz_ref - cfg.DEPTH_KP * e
        raw = -math.asin(clamp(z_dot_d / u, -sin_max, sin_max)) + self.integral
        saturated = (raw >= pitch_max and e > 0.0) or (raw <= -pitch_max and e < 0.0)
        if not saturated and abs(e) < DEPTH_INTEGRATION_BAND:
            self.integral = clamp(self.integral + cfg.DEPTH_KI * e * dt, -cfg.DEPTH_IMAX, cfg.DEPTH_IMAX)
        return clamp(raw, -pitch_max, pitch_max)


class SurgeController:
    """Propeller speed from a surge-speed demand: thrust=drag feed-forward plus PI.

    For Fossen's REMUS 100 thrust (KT linear in the advance ratio) and drag are both quadratic in (n, U), so
    the steady-state rpm is proportional to speed: n = SPD_FF * u_d (1525 rpm at 2.5 m/s -> 610 rpm/(m/s)).
    The integrator trims what the map misses (a head or following current: the DVL measures speed over
    ground); it runs near the demand or once the vehicle has stopped accelerating, so a speed step is flown
    by the feed-forward and does not wind it up.
    """

    __slots__ = ("integral", "_u_prev")

    def __init__(self) -> None:
        self.integral = 0.0
        self._u_prev = None

    def reset(self) -> None:
        self.integral = 0.0
        self._u_prev = None

    def update(self, cfg, u_d: float, u: float, dt: float, max_rpm: float, integrate: bool = True) -> float:
        e = u_d - u
        ff = cfg.SPD_FF * u_d
        raw = ff + cfg.SPD_KP * e + self.integral
        saturated = (raw >= max_rpm and e > 0.0) or (raw <= 0.0 and e < 0.0)
        steady = (self._u_prev is not None and dt > 0.0
                  and abs(u - self._u_prev) < SURGE_STEADY_ACCEL * dt)
        self._u_prev = u
        if integrate and not saturated and (abs(e) < SURGE_INTEGRATION_BAND or steady):
            self.integral = clamp(self.integral + cfg.SPD_KI * e * dt, -cfg.SPD_IMAX, cfg.SPD_IMAX)
        return clamp(raw, 0.0, max_rpm)
