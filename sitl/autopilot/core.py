"""The ArduSub-like autopilot of a torpedo AUV: modes, GUIDED targets, AUTO missions, failsafes, inner loops.

Modes (ArduSub numbers, ``protocols.ardusub.SubMode``) and how an under-actuated torpedo realises them:

* MANUAL 19: sticks drive the actuators directly: x -> propeller (+-max rpm), r -> rudder, z (500 = centre)
  -> stern planes (stick up = nose up). y (lateral) has no actuator and is ignored.
* STABILIZE 0: attitude hold with manual throttle: heading hold (yaw stick = heading rate, PILOT_YAW_RATE at
  full stick), pitch from the z stick (centre = level, full = +-PITCH_MAX), propeller from x as in MANUAL.
* ALT_HOLD 2 (depth hold): heading hold as STABILIZE, depth hold (z stick = depth rate up to
  WPNAV_SPEED_UP/DN), surge speed from x (centre = LOIT_SPEED; a torpedo needs way on to hold depth).
  Without live pilot input (none for FS_PILOT_TIMEOUT, as in the GCS failsafe's depth hold) it holds (orbits)
  where the input stopped, at the depth-hold target, instead of running straight on.
* SURFACE 9: heading hold, climb with the depth loop at cruise speed; once shallower than SURFACE_DEPTH
  ("Surfaced") the propeller stops and the fins centre; if it sinks 0.5 m again it climbs again.
* GUIDED 4: fly the latest target (see ``sitl.autopilot.guided``); without one, or after it expires, hold.
* AUTO 3: fly the uploaded mission (``sitl.autopilot.mission``); at the end hold at the last waypoint.
* POSHOLD 16: hold where the mode was entered.

"Hold" for a torpedo, which cannot hover: a clockwise orbit of radius LOIT_RADIUS at LOIT_SPEED and the hold
depth (depth hold + circle guidance with a U/R turn-rate feed-forward), centred one radius to starboard of
where the hold began, so the vehicle is on the circle at once and passes the hold point every lap; the
heading is corrected for the measured sideslip, and the hold speed rises to LOIT_CUR_RATIO times the estimated
current, so the orbit still closes in a drift (see ``_hold_speed``).

GUIDED position/velocity targets expire after GUID_TIMEOUT (3 s), attitude targets after GUID_ATT_TMO (1 s)
(ArduSub mode_guided.cpp); then the vehicle holds where it is. ArduSub itself keeps a pure position target
until it is reached; GUID_POS_EXPIRE = 0 restores that.

The loops: heading -> rudder (PID with rate damping), depth -> pitch -> stern planes (cascade), surge ->
propeller (thrust=drag feed-forward + PI); fins gain-scheduled with speed. ``update`` is plain float math.
"""

from __future__ import annotations

import logging
import math
from collections import deque

from protocols.ardusub import SubMode
from protocols.geo import DEFAULT_HOME
from sitl.autopilot.config import Config
from sitl.autopilot.controllers import (
    DepthController, HeadingController, PitchController, SurgeController, clamp, wrap_2pi, wrap_pi,
)
from sitl.autopilot.failsafe import (
    ACTION_DEPTH_HOLD, ACTION_DISARM, ACTION_SURFACE, FailsafeEvent, FailsafeMonitor,
)
from sitl.autopilot.guidance import (
    approach_speed, course_from_velocity, heading_from_course, los_to_point, moving_target_guidance,
    orbit_course,
)
from sitl.autopilot.guided import (
    KIND_ATTITUDE, KIND_DEPTH, KIND_POSITION, KIND_POSVEL, KIND_VELOCITY, GuidedTarget, decode_attitude,
    decode_global, decode_local,
)
from sitl.autopilot.mission import PHASE_DONE, MissionExecutor, convert_items
from sitl.autopilot.types import (
    MAV_RESULT_DENIED, MAV_RESULT_FAILED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_NOTICE, MAV_SEVERITY_WARNING, MAV_STATE_ACTIVE,
    MAV_STATE_BOOT, MAV_STATE_CRITICAL, MAV_STATE_STANDBY, ACC_IGNORE, VEL_IGNORE, YAW_IGNORE,
    YAW_RATE_IGNORE, Z_IGNORE, AutopilotStatus, CommandResult, FailsafeFlags, MissionItem, PositionTarget,
    SERVO_PWM_MAX, SERVO_PWM_MIN, SERVO_PWM_TRIM,
)
from sitl.params import ParameterStore
from sitl.plant import ActuatorCommand

log = logging.getLogger(__name__)

# The plant's stern-plane convention (sitl/vehicle.py): positive delta_s pitches the bow DOWN. The pitch
# loop computes a nose-up fin demand, so the command sent is its negative.
STERN_NOSE_UP_SIGN = -1.0

SUPPORTED_MODES = (SubMode.MANUAL, SubMode.STABILIZE, SubMode.ALT_HOLD, SubMode.AUTO, SubMode.GUIDED,
                   SubMode.SURFACE, SubMode.POSHOLD)
STATUSTEXT_MAX = 50
STATUSTEXT_QUEUE = 64
STICK_INVALID = 32767             # MANUAL_CONTROL: INT16_MAX marks an axis as unused
STICK_DEADZONE = 50               # of 1000
PILOT_HEADING_LEAD = math.radians(30.0)
SURFACE_RESUME_M = 0.5
TRACK_MIN_SPEED = 0.05            # m/s: slower horizontal velocity targets are treated as "no course"
DT_MAX = 0.5
SPEED_MODEL_TC = 3.0              # s: speed lag of the rpm-map speed estimate without DVL velocity
TERRAIN_TC = 2.0                  # s: seabed-depth filter of the terrain follower
CRAB_MAX_YAW_RATE = 0.2         # rad/s: no sideslip estimate in violent manoeuvres (steady turns count)
SAME_TARGET_M = 0.5               # a re-sent position target this close to the last one is the same target
ORBIT_GAIN_RATIO = 0.5          # orbit guidance distance Delta / radius

# vertical / lateral / thrust control kinds
V_DEPTH, V_PITCH, V_STERN = "depth", "pitch", "stern"
L_HEADING, L_RUDDER = "heading", "rudder"
T_SPEED, T_RPM = "speed", "rpm"


def _integers(**fields) -> tuple[int, ...] | CommandResult:
    """Integer message fields, or a rejection naming the one that is not an integer."""
    out = []
    for name, value in fields.items():
        try:
            if isinstance(value, float) and value != int(value):
                raise ValueError
            out.append(int(value))
        except (TypeError, ValueError, OverflowError):
            return CommandResult.denied(f"field {name} must be an integer, got {value!r}")
    return tuple(out)


class Autopilot:
    """ArduSub-like flight controller for a torpedo AUV (see the module docstring for the modes)."""

    def __init__(self, params: ParameterStore | None = None, *, vehicle=None,
                 home: tuple[float, float, float] = DEFAULT_HOME) -> None:
        self.params = params if params is not None else ParameterStore()
        self.cfg = Config(self.params)
        self.home = tuple(float(v) for v in home)
        self.max_rpm = float(getattr(vehicle, "max_rpm", 1525.0))
        self.max_rudder = float(getattr(vehicle, "max_rudder_rad", math.radians(15.0)))
        self.max_stern = float(getattr(vehicle, "max_stern_rad", math.radians(15.0)))
        self.mode: SubMode = SubMode.MANUAL
        self.armed = False
        self.heading_loop = HeadingController()
        self.pitch_loop = PitchController()
        self.depth_loop = DepthController()
        self.surge_loop = SurgeController()
        self.failsafe = FailsafeMonitor()
        self.mission_exec = MissionExecutor(self._say)
        self._texts: deque[tuple[int, str]] = deque(maxlen=STATUSTEXT_QUEUE)
        self._sensors = None
        self._t_last: float | None = None
        self._pilot = (0, 0, 500, 0)
        self._pilot_t = -math.inf
        self._buttons_held = 0
        self._armed_t = -math.inf
        self._sideslip = 0.0
        self._current_n = self._current_e = 0.0   # drift (current) estimate in NED, m/s
        self._speed = 0.0                          # surge speed the loops use (DVL, else rpm map)
        self._dvl_ok = True
        self.guided: GuidedTarget | None = None
        self._guided_reached = False
        self._sensors_bad = False
        self._dt = 0.0
        self.speed_override = 0.0
        self._reset_demands()
        self._cmd = (0.0, 0.0, 0.0)

    # ==== contract: state ===========================================================================
    @property
    def system_status(self) -> int:
        if self.failsafe.any:
            return MAV_STATE_CRITICAL
        if self.armed:
            return MAV_STATE_ACTIVE
        return MAV_STATE_STANDBY if self._sensors is not None else MAV_STATE_BOOT

    @property
    def mission(self) -> list[MissionItem]:
        return list(self.mission_exec.items)

    @property
    def mission_current(self) -> int:
        return self.mission_exec.current

    @property
    def mission_last_reached(self) -> int:
        """Sequence number of the last waypoint reached (-1: none); for MISSION_ITEM_REACHED."""
        return self.mission_exec.last_reached

    def drain_statustext(self) -> list[tuple[int, str]]:
        out = list(self._texts)
        self._texts.clear()
        return out

    def _say(self, severity: int, text: str) -> None:
        text = text[:STATUSTEXT_MAX]
        log.info("statustext %d: %s", severity, text)
        self._texts.append((severity, text))

    # ==== contract: commands ==========================================================================
    def arm(self, now: float, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult.ok("already armed")
        s = self._sensors
        if not force and self.cfg.ARMING_CHECK:
            reason = None
            if s is None:
                return self._refuse_arm("Arm: no sensor data yet", MAV_RESULT_TEMPORARILY_REJECTED)
            if s.leak:
                reason = "Arm: leak detected"
            elif not all(math.isfinite(v) for v in (s.depth_m, s.yaw_rad, s.pitch_rad, s.nav_x, s.nav_y)):
                reason = "Arm: navigation not healthy"
            elif s.depth_m > self.cfg.FS_DEPTH_MAX:
                reason = "Arm: deeper than FS_DEPTH_MAX"
            if reason is not None:
                return self._refuse_arm(reason, MAV_RESULT_DENIED)
        if s is None:
            return self._refuse_arm("Arm: no sensor data yet", MAV_RESULT_TEMPORARILY_REJECTED)
        self.armed = True
        self._armed_t = now
        self.failsafe.reset_crash()
        self._reset_loops()
        self._enter_mode(self.mode, now)
        self._say(MAV_SEVERITY_INFO, "Armed" + (" (forced)" if force else ""))
        return CommandResult.ok()

    def _refuse_arm(self, reason: str, result: int) -> CommandResult:
        self._say(MAV_SEVERITY_CRITICAL, reason)
        return CommandResult.denied(reason, result)

    def disarm(self, now: float, force: bool = False) -> CommandResult:
        if not self.armed:
            return CommandResult.ok("already disarmed")
        self._disarm("Disarmed")
        return CommandResult.ok()

    def _disarm(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        self.armed = False
        self._reset_loops()
        self._cmd = (0.0, 0.0, 0.0)
        self._say(severity, text)

    def set_mode(self, now: float, mode: int) -> CommandResult:
        try:
            m = SubMode(int(mode))
        except (ValueError, TypeError):
            return CommandResult.denied(f"unknown mode {mode!r}")
        if m not in SUPPORTED_MODES:
            return CommandResult.denied(f"mode {m.name} not supported by this vehicle", MAV_RESULT_UNSUPPORTED)
        if m == SubMode.AUTO and not self.mission_exec.flyable:
            return CommandResult.denied("AUTO needs a mission (home + 1 item)", MAV_RESULT_FAILED)
        if m in (SubMode.GUIDED, SubMode.AUTO, SubMode.POSHOLD, SubMode.ALT_HOLD, SubMode.SURFACE) \
                and self._sensors is None:
            return CommandResult.denied("no navigation data yet", MAV_RESULT_TEMPORARILY_REJECTED)
        if m == self.mode:                 # ArduSub Sub::set_mode: the same mode is accepted, not re-entered
            return CommandResult.ok("already in " + m.name)
        self._enter_mode(m, now)
        return CommandResult.ok()

    def change_speed(self, now: float, speed_type: int, speed: float) -> CommandResult:
        """MAV_CMD_DO_CHANGE_SPEED as ArduSub handles it: ground/air speed types only, speed > 0 (m/s)."""
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0.0):
            return CommandResult.denied("speed must be > 0")
        ints = _integers(speed_type=speed_type)
        if isinstance(ints, CommandResult):
            return ints
        if ints[0] not in (0, 1):
            return CommandResult.denied("only airspeed/groundspeed types are supported")
        self.speed_override = min(float(speed), self._max_speed())
        self.mission_exec.speed_override = self.speed_override
        return CommandResult.ok()

    def manual_control(self, now: float, x: int, y: int, z: int, r: int, buttons: int = 0) -> None:
        def axis(v, lo, hi, centre):
            try:
                v = int(v)
            except (TypeError, ValueError, OverflowError):
                return centre
            return centre if v == STICK_INVALID else max(lo, min(hi, v))
        self._pilot = (axis(x, -1000, 1000, 0), axis(y, -1000, 1000, 0), axis(z, 0, 1000, 500),
                       axis(r, -1000, 1000, 0))
        self._pilot_t = now
        self._buttons(now, buttons)

    def _buttons(self, now: float, buttons) -> None:
        """ArduSub's default joystick button functions (joystick.cpp default_js_buttons), acted on when a
        button is pressed (not while it is held): 1 MANUAL, 2 depth hold (ALT_HOLD), 3 STABILIZE, 4 disarm,
        6 arm (with the arming checks). The BTNn_FUNCTION remapping and the shift layer are not modelled."""
        try:
            b = int(buttons) & 0xFFFF
        except (TypeError, ValueError, OverflowError):
            return
        pressed = b & ~self._buttons_held
        self._buttons_held = b
        for bit, action in JOYSTICK_BUTTONS:
            if pressed & (1 << bit):
                r = action(self, now)
                if not r.accepted:
                    self._say(MAV_SEVERITY_WARNING, f"Button {bit}: {r.reason}"[:STATUSTEXT_MAX])

    def gcs_heartbeat(self, now: float, sysid: int) -> None:
        my = int(self.cfg.SYSID_MYGCS)
        if my == 0 or sysid == my:
            self.failsafe.gcs_heartbeat(now)

    # ---- GUIDED ----------------------------------------------------------------------------------
    def set_position_target_local(self, now: float, *, type_mask: int, frame: int, x, y, z, vx, vy, vz, afx,
                                  afy, afz, yaw, yaw_rate) -> CommandResult:
        if self.mode != SubMode.GUIDED:
            return CommandResult.denied("position targets need GUIDED mode")
        s = self._sensors
        if s is None:
            return CommandResult.denied("no navigation data yet", MAV_RESULT_TEMPORARILY_REJECTED)
        ints = _integers(type_mask=type_mask, frame=frame)
        if isinstance(ints, CommandResult):
            return ints
        t = decode_local(now, type_mask=ints[0], frame=ints[1], x=x, y=y, z=z, vx=vx, vy=vy, vz=vz,
                         yaw=yaw, yaw_rate=yaw_rate, pos_x=s.nav_x, pos_y=s.nav_y, pos_z=s.depth_m,
                         psi=s.yaw_rad)
        return self._accept_target(t, now)

    def set_position_target_global(self, now: float, *, type_mask: int, frame: int, lat_deg, lon_deg, alt_m,
                                   vx, vy, vz, afx, afy, afz, yaw, yaw_rate) -> CommandResult:
        ints = _integers(type_mask=type_mask, frame=frame)
        if isinstance(ints, CommandResult):
            return ints
        mask, frame = ints
        if self.mode == SubMode.ALT_HOLD:
            if mask & Z_IGNORE:
                return CommandResult.denied("ALT_HOLD accepts only a depth (z) target")
            if not (isinstance(alt_m, (int, float)) and math.isfinite(alt_m)):
                return CommandResult.denied("field alt is not finite")
            return self._accept_depth_hold(-float(alt_m))
        if self.mode != SubMode.GUIDED:
            return CommandResult.denied("global targets need GUIDED (or ALT_HOLD for depth)")
        if self._sensors is None:
            return CommandResult.denied("no navigation data yet", MAV_RESULT_TEMPORARILY_REJECTED)
        t = decode_global(now, type_mask=mask, frame=frame, lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m,
                          vx=vx, vy=vy, vz=vz, home=self.home)
        return self._accept_target(t, now)

    def set_attitude_target(self, now: float, *, type_mask: int, q, body_roll_rate=0.0, body_pitch_rate=0.0,
                            body_yaw_rate=0.0, thrust=0.5) -> CommandResult:
        if self.mode != SubMode.GUIDED:
            return CommandResult.denied("attitude targets need GUIDED mode")
        ints = _integers(type_mask=type_mask)
        if isinstance(ints, CommandResult):
            return ints
        t = decode_attitude(now, type_mask=ints[0], q=q, thrust=thrust)
        return self._accept_target(t, now)

    def _accept_target(self, t: GuidedTarget | CommandResult, now: float) -> CommandResult:
        if isinstance(t, CommandResult):
            return t
        limit = self._depth_limit()
        if t.kind in (KIND_POSITION, KIND_POSVEL, KIND_DEPTH) and t.z > limit:
            return CommandResult.denied(f"target depth {t.z:.1f} m beyond envelope {limit:.1f} m")
        previous = self.guided
        if t.kind == KIND_VELOCITY:
            # the depth reference integrates vz: continue from the running reference, not from the sensor
            keep = previous is not None and previous.kind == KIND_VELOCITY
            t.z = previous.z if keep else self._sensors.depth_m
        if t.yaw is None and t.yaw_rate is not None:
            t.yaw = previous.yaw if (previous is not None and previous.yaw is not None) else self._ref_heading
        same_point = (previous is not None and previous.kind == t.kind == KIND_POSITION
                      and math.hypot(previous.x - t.x, previous.y - t.y) < SAME_TARGET_M)
        self.guided = t
        self._guided_reached = self._guided_reached and same_point   # a re-sent point stays reached
        self.target_timeout = False
        return CommandResult.ok()

    def _accept_depth_hold(self, depth: float) -> CommandResult:
        limit = self._depth_limit()
        if depth > limit:
            return CommandResult.denied(f"target depth {depth:.1f} m beyond envelope {limit:.1f} m")
        self._ref_depth = max(0.0, depth)
        return CommandResult.ok()

    # ---- missions --------------------------------------------------------------------------------
    def set_mission(self, items: list[MissionItem]) -> CommandResult:
        items = list(items)
        if not all(isinstance(it, MissionItem) for it in items):
            return CommandResult.denied("mission items must be MissionItem values")
        steps = convert_items(items, self.home, self._depth_limit())
        if isinstance(steps, CommandResult):
            return steps
        self.mission_exec.load(items, steps)
        if self.mode == SubMode.AUTO and self._sensors is not None:
            if self.mission_exec.flyable:
                s = self._sensors
                self.mission_exec.start(s.nav_x, s.nav_y, s.depth_m)
            else:
                self._say(MAV_SEVERITY_WARNING, "Mission cleared: holding")
        return CommandResult.ok()

    def set_mission_current(self, seq: int) -> CommandResult:
        ints = _integers(seq=seq)
        if isinstance(ints, CommandResult):
            return ints
        r = self.mission_exec.set_current(ints[0])
        if r.accepted and self.mode == SubMode.AUTO and self._sensors is not None:
            s = self._sensors
            self.mission_exec.start(s.nav_x, s.nav_y, s.depth_m)
        return r

    # ==== the control step ==========================================================================
    def observe(self, sensors) -> None:
        """Take the latest sensor readings without running the loops, so commands that arrive between two
        updates (arming checks, body-frame targets) see the present state."""
        self._sensors = sensors

    def update(self, now: float, sensors):
        """One autopilot cycle: failsafes, mode guidance, inner loops -> ActuatorCommand."""
        dt = 0.0 if self._t_last is None else clamp(now - self._t_last, 0.0, DT_MAX)
        self._t_last = now
        self._dt = dt
        s = self._sensors = sensors
        if not self._sensors_valid(s):
            self._cmd = (0.0, 0.0, 0.0)
            return ActuatorCommand(0.0, 0.0, 0.0)
        self._update_speed(s, dt)
        self._update_sideslip(s, dt)
        self._update_current(s, dt)
        pitch_error = (self._ref_pitch - s.pitch_rad) if self._vertical != V_STERN and self.armed else None
        events = self.failsafe.check(now, s, self.cfg, armed=self.armed, manual=self.mode == SubMode.MANUAL,
                                     pitch_error=pitch_error, last_pilot_input=max(self._pilot_t, self._armed_t))
        for ev in events:
            self._apply_failsafe(ev, now)
        if not self.armed:
            self._cmd = (0.0, 0.0, 0.0)
            return ActuatorCommand(0.0, 0.0, 0.0)
        self._run_mode(now, s, dt)
        rudder, stern, rpm = self._inner_loops(s, dt)
        self._cmd = (rudder, stern, rpm)
        return ActuatorCommand(rudder, stern, rpm)

    def _sensors_valid(self, s) -> bool:
        """Navigation and attitude must be finite to fly; otherwise the outputs go neutral (one STATUSTEXT)."""
        ok = (math.isfinite(s.depth_m) and math.isfinite(s.yaw_rad) and math.isfinite(s.pitch_rad)
              and math.isfinite(s.nav_x) and math.isfinite(s.nav_y)
              and math.isfinite(s.q) and math.isfinite(s.r))
        if not ok and not self._sensors_bad:
            self._say(MAV_SEVERITY_CRITICAL, "Sensors invalid: outputs neutral")
        elif ok and self._sensors_bad:
            self._say(MAV_SEVERITY_NOTICE, "Sensors valid again")
            self._reset_loops()
        self._sensors_bad = not ok
        return ok

    def _update_speed(self, s, dt: float) -> None:
        """Surge speed for the loops: the DVL's, or, when the DVL gives no velocity (NaN: a dropout, e.g. in
        a bubbly plume), the rpm map's speed through the water (n = SPD_FF * u in steady state) lagged by
        SPEED_MODEL_TC. Without the DVL the drift and sideslip estimates are frozen and the surge integrator
        holds its trim, so the propeller flies the feed-forward map (dead reckoning on the rpm)."""
        ok = math.isfinite(s.dvl_u) and math.isfinite(s.dvl_v)
        if ok != self._dvl_ok:
            self._say(MAV_SEVERITY_NOTICE if ok else MAV_SEVERITY_WARNING,
                      "DVL velocity back" if ok else "DVL velocity lost: flying the rpm map")
            self._dvl_ok = ok
        if ok:
            self._speed = s.dvl_u
        elif self.cfg.SPD_FF > 0.0:
            self._speed += (self._cmd[2] / self.cfg.SPD_FF - self._speed) * min(1.0, dt / SPEED_MODEL_TC)

    def _update_sideslip(self, s, dt: float) -> None:
        """Low-pass estimate of the sideslip over ground beta = atan2(v, u): the crab angle in a current plus
        the outward sideslip of a steady turn, both of which make the course differ from the heading."""
        if dt <= 0.0 or not self._dvl_ok or s.dvl_u < 0.3 or abs(s.r) > CRAB_MAX_YAW_RATE:
            return
        beta = math.atan2(s.dvl_v, s.dvl_u)
        self._sideslip += (beta - self._sideslip) * min(1.0, dt / self.cfg.CRAB_TC)

    def _update_current(self, s, dt: float) -> None:
        """Low-pass estimate (CUR_EST_TC) of the current in NED: the DVL velocity over ground rotated to NED
        minus the velocity through the water, taken as the rpm-map surge speed (steady-state n = SPD_FF * u_r,
        see SurgeController) along the heading; disarmed (propeller stopped) it is the drift itself."""
        if dt <= 0.0 or self.cfg.SPD_FF <= 0.0 or not self._dvl_ok:
            return
        c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        u_through_water = self._cmd[2] / self.cfg.SPD_FF
        k = min(1.0, dt / self.cfg.CUR_EST_TC)
        self._current_n += ((s.dvl_u - u_through_water) * c - s.dvl_v * sn - self._current_n) * k
        self._current_e += ((s.dvl_u - u_through_water) * sn + s.dvl_v * c - self._current_e) * k

    @property
    def current_estimate(self) -> tuple[float, float]:
        """Estimated current (north, east) in m/s, flowing towards."""
        return self._current_n, self._current_e

    def _hold_speed(self) -> float:
        """LOIT_SPEED, raised in a current: a torpedo turns on a fixed circle R_turn through the water, so a
        ground orbit of radius R only closes while R >= R_turn (1 + |c| / U); below that the downstream half
        is blown wide. Keeping U >= LOIT_CUR_RATIO |c| keeps LOIT_RADIUS feasible."""
        cfg = self.cfg
        drift = math.hypot(self._current_n, self._current_e)
        return min(max(cfg.LOIT_SPEED, cfg.LOIT_CUR_RATIO * drift), self._max_speed())

    def _inner_loops(self, s, dt: float) -> tuple[float, float, float]:
        cfg = self.cfg
        speed = self._speed
        if self._lateral == L_HEADING:
            rudder = self.heading_loop.update(cfg, self._ref_heading, s.yaw_rad, s.r - self._ref_yaw_rate, speed, dt,
                                              self.max_rudder)
        else:
            rudder = clamp(self._direct_rudder, -self.max_rudder, self.max_rudder)
        if self._vertical == V_STERN:
            stern = clamp(self._direct_stern, -self.max_stern, self.max_stern)
        else:
            if self._vertical == V_DEPTH:
                z_d = clamp(self._ref_depth, self._min_depth_ref, self._depth_limit())
                self._ref_pitch = self.depth_loop.update(cfg, z_d, s.depth_m, self._ref_vz, speed, dt)
            nose_up = self.pitch_loop.update(cfg, self._ref_pitch, s.pitch_rad, s.q, speed, dt, self.max_stern)
            stern = STERN_NOSE_UP_SIGN * nose_up
        if self._thrust == T_SPEED:
            rpm = self.surge_loop.update(cfg, self._ref_surge, speed, dt, self.max_rpm, integrate=self._dvl_ok)
        else:
            rpm = clamp(self._direct_rpm, -self.max_rpm, self.max_rpm)
        return rudder, stern, rpm

    # ==== modes =====================================================================================
    def _reset_demands(self) -> None:
        self._lateral, self._vertical, self._thrust = L_RUDDER, V_STERN, T_RPM
        self._direct_rudder = self._direct_stern = self._direct_rpm = 0.0
        self._ref_heading = self._ref_depth = self._ref_pitch = self._ref_vz = self._ref_surge = 0.0
        self._hold = (0.0, 0.0, 0.0, 0.0)         # x, y, depth, radius (0 = LOIT_RADIUS)
        self._target_bearing = self._wp_dist = self._xtrack = 0.0
        self._clear_mode_state()

    def _clear_mode_state(self) -> None:
        """What one mode leaves behind that the next must not inherit."""
        self.guided = None
        self.target_timeout = False
        self._surfaced = False
        self._auto_holding = False
        self._alt_hold_orbit = False
        self._position_target: PositionTarget | None = None
        self._min_depth_ref = 0.0
        self._ref_yaw_rate = 0.0                  # heading-rate feed-forward (orbits, yaw_rate targets), rad/s
        self._hold_altitude = math.nan
        self._seabed_est: float | None = None
        self._terrain_lost = False

    def _reset_loops(self) -> None:
        self.heading_loop.reset()
        self.pitch_loop.reset()
        self.depth_loop.reset()
        self.surge_loop.reset()

    def _enter_mode(self, mode: SubMode, now: float) -> None:
        changed = mode != self.mode
        self.mode = mode
        s = self._sensors
        self._clear_mode_state()
        if s is not None:
            self._ref_heading = wrap_2pi(s.yaw_rad)
            self._ref_depth = s.depth_m
            self._ref_pitch = 0.0
            self._ref_vz = 0.0
            self._hold_here(s)
            if mode == SubMode.AUTO:
                if self.mission_exec.phase == PHASE_DONE:
                    self.mission_exec.current = 1
                self.mission_exec.start(s.nav_x, s.nav_y, s.depth_m)
        if changed:
            log.info("mode -> %s", mode.name)

    def _hold_here(self, s, radius: float = 0.0, depth: float | None = None, altitude: float = math.nan) -> None:
        """Hold where the vehicle is. A torpedo cannot hover, so it orbits clockwise; the orbit centre is one
        radius to starboard, so the vehicle is already on the circle, heading along it, passes through the
        hold point every lap and never strays more than a diameter from it."""
        r = radius if radius > 0.0 else self.cfg.LOIT_RADIUS
        side = s.yaw_rad + 0.5 * math.pi
        z = s.depth_m if depth is None else depth
        self._hold = (s.nav_x + r * math.cos(side), s.nav_y + r * math.sin(side),
                      max(0.0, min(z, self._depth_limit())), r)
        self._hold_altitude = altitude            # NaN: hold the depth; else keep this height above the seabed

    def _terrain_depth(self, s, altitude: float) -> float:
        """Depth reference that keeps ``altitude`` above the seabed seen by the DVL (terrain following).

        The seabed depth (depth + altitude) is low-pass filtered (TERRAIN_TC) so bottom roughness and altimeter
        noise do not reach the fins; without bottom lock the last reference is held, with one STATUSTEXT.
        """
        alt = s.altitude_m
        if alt == alt:                             # bottom lock
            seabed = s.depth_m + alt
            est = self._seabed_est
            self._seabed_est = seabed if est is None else est + (seabed - est) * min(1.0, self._dt / TERRAIN_TC)
            self._terrain_lost = False
        elif not self._terrain_lost:
            self._terrain_lost = True
            self._say(MAV_SEVERITY_WARNING, "Terrain: no bottom lock, holding depth")
        if self._seabed_est is None:
            return self._ref_depth
        return clamp(self._seabed_est - altitude, 0.0, self._depth_limit())

    def _run_mode(self, now: float, s, dt: float) -> None:
        m = self.mode
        if m == SubMode.GUIDED:
            self._run_guided(now, s, dt)
        elif m == SubMode.AUTO:
            self._run_auto(now, s)
        elif m == SubMode.ALT_HOLD:
            self._run_alt_hold(now, s, dt)
        elif m == SubMode.STABILIZE:
            self._run_stabilize(now, s, dt)
        elif m == SubMode.SURFACE:
            self._run_surface(s)
        elif m == SubMode.POSHOLD:
            self._fly_hold(s)
        else:
            self._run_manual(now)

    def _sticks(self, now: float) -> tuple[int, int, int, int]:
        if now - self._pilot_t > self.cfg.FS_PILOT_TIMEOUT:
            return 0, 0, 500, 0
        return self._pilot

    def _pilot_heading(self, now: float, dt: float) -> None:
        r = self._sticks(now)[3]
        if abs(r) > STICK_DEADZONE:
            psi = self._sensors.yaw_rad
            lead = clamp(wrap_pi(self._ref_heading + math.radians(self.cfg.PILOT_YAW_RATE) * r / 1000.0 * dt - psi),
                         -PILOT_HEADING_LEAD, PILOT_HEADING_LEAD)
            self._ref_heading = wrap_2pi(psi + lead)     # the reference never runs far ahead of the vehicle
        self._lateral = L_HEADING
        self._ref_yaw_rate = 0.0

    def _run_manual(self, now: float) -> None:
        x, _, z, r = self._sticks(now)
        self._lateral, self._vertical, self._thrust = L_RUDDER, V_STERN, T_RPM
        self._direct_rpm = x / 1000.0 * self.max_rpm
        self._direct_rudder = r / 1000.0 * self.max_rudder
        self._direct_stern = STERN_NOSE_UP_SIGN * (z - 500) / 500.0 * self.max_stern

    def _run_stabilize(self, now: float, s, dt: float) -> None:
        x, _, z, _ = self._sticks(now)
        self._pilot_heading(now, dt)
        self._vertical, self._thrust = V_PITCH, T_RPM
        self._ref_pitch = (z - 500) / 500.0 * math.radians(self.cfg.PITCH_MAX)
        self._direct_rpm = x / 1000.0 * self.max_rpm

    def _run_alt_hold(self, now: float, s, dt: float) -> None:
        x, _, z, _ = self._sticks(now)
        cfg = self.cfg
        if now - self._pilot_t > cfg.FS_PILOT_TIMEOUT:
            # no pilot (never, or the sticks timed out; e.g. the GCS failsafe's depth hold): an ROV with centred
            # sticks stays put, a torpedo with "centred" sticks would run straight on for ever, so it holds
            # (orbits) where the pilot input stopped, at the depth-hold target
            if not self._alt_hold_orbit:
                self._alt_hold_orbit = True
                self._hold_here(s, depth=self._ref_depth)
            hx, hy, _, r = self._hold
            self._hold = (hx, hy, clamp(self._ref_depth, 0.0, self._depth_limit()), r)
            self._fly_hold(s)
            return
        if self._alt_hold_orbit:                  # the pilot is back: heading hold from where it is now
            self._alt_hold_orbit = False
            self._ref_heading = wrap_2pi(s.yaw_rad)
        self._pilot_heading(now, dt)
        self._vertical, self._thrust = V_DEPTH, T_SPEED
        climb = (z - 500) / 500.0
        if abs(z - 500) > STICK_DEADZONE / 2:
            rate = climb * (cfg.WPNAV_SPEED_UP if climb > 0 else cfg.WPNAV_SPEED_DN) * 0.01
            limit = self._depth_limit()
            self._ref_depth = clamp(self._ref_depth - rate * dt, 0.0, limit)
            self._ref_vz = -rate if 0.0 < self._ref_depth < limit else 0.0   # no feed-forward past a bound
        else:
            self._ref_vz = 0.0
        vmax = self._max_speed()
        self._ref_surge = cfg.LOIT_SPEED + (vmax - cfg.LOIT_SPEED) * x / 1000.0 if x >= 0 else \
            cfg.LOIT_SPEED * (1.0 + x / 1000.0)

    def _run_surface(self, s) -> None:
        cfg = self.cfg
        surfaced_at = -cfg.SURFACE_DEPTH * 0.01
        if s.depth_m <= surfaced_at and not self._surfaced:
            self._surfaced = True
            self._say(MAV_SEVERITY_NOTICE, "Surfaced")
        elif self._surfaced and s.depth_m > surfaced_at + SURFACE_RESUME_M:
            self._surfaced = False
        if self._surfaced:
            self._lateral, self._vertical, self._thrust = L_RUDDER, V_STERN, T_RPM
            self._direct_rudder = self._direct_stern = self._direct_rpm = 0.0
            return
        self._lateral, self._vertical, self._thrust = L_HEADING, V_DEPTH, T_SPEED
        self._ref_yaw_rate = 0.0
        self._min_depth_ref = -1.0              # aim above the surface so the hull breaks it
        self._ref_depth, self._ref_vz = -1.0, 0.0
        self._ref_surge = cfg.WPNAV_SPEED * 0.01

    def _track(self, course: float, surge: float, depth: float, vz_ff: float) -> None:
        """Follow a ground course (crab-compensated) at a surge speed and a depth reference."""
        self._lateral, self._vertical, self._thrust = L_HEADING, V_DEPTH, T_SPEED
        beta = self._sideslip if self.cfg.CRAB_COMP else 0.0
        self._ref_heading = heading_from_course(course, beta)
        self._ref_surge = min(surge, self._max_speed())
        self._ref_depth = depth
        self._ref_vz = vz_ff
        self._ref_yaw_rate = 0.0

    def _steady(self, heading: float, surge: float, depth: float, vz_ff: float, yaw_rate: float = 0.0) -> None:
        """Hold (or turn with ``yaw_rate`` feed-forward) a heading, not a course, at a surge and a depth."""
        self._lateral, self._vertical, self._thrust = L_HEADING, V_DEPTH, T_SPEED
        self._ref_heading, self._ref_surge, self._ref_depth, self._ref_vz = heading, surge, depth, vz_ff
        self._ref_yaw_rate = yaw_rate

    def _fly_hold(self, s) -> None:
        hx, hy, hz, radius = self._hold
        cfg = self.cfg
        r = radius if radius > 0.0 else cfg.LOIT_RADIUS
        course, d = orbit_course(s.nav_x, s.nav_y, hx, hy, r, max(r * ORBIT_GAIN_RATIO, 2.0))
        if self._hold_altitude == self._hold_altitude:
            hz = self._terrain_depth(s, self._hold_altitude)
        speed = self._hold_speed()
        self._track(course, speed, hz, 0.0)
        if abs(d - r) < 0.5 * r:                  # on the circle: turn-rate feed-forward U / R (clockwise)
            self._ref_yaw_rate = speed / r
        self._target_bearing, self._wp_dist = los_to_point(s.nav_x, s.nav_y, hx, hy)
        self._xtrack = 0.0

    def _run_auto(self, now: float, s) -> None:
        d = self.mission_exec.update(now, s.nav_x, s.nav_y, s.depth_m, self.cfg)
        terrain = d.altitude == d.altitude                 # not NaN: keep a height above the seabed
        if d.holding:
            if not self._auto_holding:
                self._hold_here(s, radius=d.hold_radius, depth=s.depth_m if terrain else d.depth,
                                altitude=d.altitude)
            self._auto_holding = True
            self._fly_hold(s)
        else:
            self._auto_holding = False
            if terrain:
                self._track(d.course, d.surge, self._terrain_depth(s, d.altitude), 0.0)
            else:
                self._track(d.course, d.surge, d.depth, d.vz_ff)
            self._target_bearing, self._wp_dist, self._xtrack = d.target_bearing, d.wp_dist, d.xtrack
        self._position_target = PositionTarget(VEL_IGNORE | ACC_IGNORE | YAW_IGNORE | YAW_RATE_IGNORE,
                                               d.target_x, d.target_y, d.target_z, 0.0, 0.0, 0.0, 0.0, 0.0)

    # ---- GUIDED execution ----------------------------------------------------------------------------
    def _guided_expired(self, t: GuidedTarget, now: float) -> bool:
        cfg = self.cfg
        if t.kind == KIND_ATTITUDE:
            return now - t.t_set > cfg.GUID_ATT_TMO
        if t.kind in (KIND_POSITION, KIND_DEPTH) and not cfg.GUID_POS_EXPIRE:
            return False
        return now - t.t_set > cfg.GUID_TIMEOUT

    def _run_guided(self, now: float, s, dt: float) -> None:
        t = self.guided
        if t is not None and self._guided_expired(t, now):
            self.guided = t = None
            self.target_timeout = True
            self._hold_here(s)
            self._say(MAV_SEVERITY_WARNING, "GUIDED target timeout: holding")
        if t is None:
            self._position_target = None
            self._fly_hold(s)
            return
        cfg = self.cfg
        vmax = self._max_speed()
        cruise = self._cruise()
        kind = t.kind
        if t.yaw_rate is not None and t.yaw is not None:
            t.yaw = wrap_2pi(t.yaw + t.yaw_rate * dt)
        if kind == KIND_POSITION:
            bearing, dist = los_to_point(s.nav_x, s.nav_y, t.x, t.y)
            radius = cfg.WPNAV_RADIUS * 0.01
            if dist <= radius and not self._guided_reached:
                self._guided_reached = True
                self._hold_here(s, depth=t.z)
            if self._guided_reached:
                self._fly_hold(s)
            else:
                self._track(bearing, approach_speed(dist, radius, cruise, cfg.LOIT_SPEED), t.z, 0.0)
                self._target_bearing, self._wp_dist, self._xtrack = bearing, dist, 0.0
        elif kind == KIND_POSVEL:
            px, py, pz = t.position_at(now)
            course, surge, along, cross = moving_target_guidance(
                s.nav_x, s.nav_y, px, py, t.vx, t.vy, cfg.LOS_LOOKAHEAD, cfg.GUID_POS_GAIN)
            if course is None:              # the point is (nearly) still: fly to it like a position target
                bearing, dist = los_to_point(s.nav_x, s.nav_y, px, py)
                course, surge = bearing, approach_speed(dist, cfg.WPNAV_RADIUS * 0.01, cruise, cfg.SPD_MIN)
            if t.altitude is not None:
                pz, vz = self._terrain_depth(s, t.altitude), 0.0
            else:
                vz = t.vz
            self._track(course, clamp(surge, cfg.SPD_MIN, vmax), pz, vz)
            self._target_bearing, self._wp_dist = los_to_point(s.nav_x, s.nav_y, px, py)
            self._xtrack = cross
        elif kind == KIND_VELOCITY:
            t.z = clamp(t.z + t.vz * dt, 0.0, self._depth_limit())
            vz = t.vz if 0.0 < t.z < self._depth_limit() else 0.0
            speed = math.hypot(t.vx, t.vy)
            if speed > TRACK_MIN_SPEED:
                self._track(course_from_velocity(t.vx, t.vy), clamp(speed, cfg.SPD_MIN, vmax), t.z, vz)
            else:   # no horizontal velocity: a torpedo cannot hover, so it keeps steerage on a heading
                self._steady(t.yaw if t.yaw is not None else self._ref_heading, cfg.SPD_MIN, t.z, vz)
        elif kind == KIND_DEPTH:
            self._steady(t.yaw if t.yaw is not None else self._ref_heading, cruise, t.z, 0.0,
                         t.yaw_rate if t.yaw_rate is not None else 0.0)
        else:   # attitude
            self._lateral, self._vertical, self._thrust = L_HEADING, V_PITCH, T_SPEED
            pmax = math.radians(cfg.PITCH_MAX)
            self._ref_heading = t.yaw
            self._ref_pitch = clamp(t.pitch, -pmax, pmax)
            self._ref_surge = t.thrust * vmax
        self._position_target = self._report_target(t, now)

    def _report_target(self, t: GuidedTarget, now: float) -> PositionTarget:
        yaw = t.yaw if t.yaw is not None else 0.0
        yaw_rate = t.yaw_rate if t.yaw_rate is not None else 0.0
        x, y, z = t.position_at(now)
        if t.altitude is not None:          # terrain following: report the depth it flies to
            z = self._ref_depth
        return PositionTarget(t.type_mask, x, y, z, t.vx, t.vy, t.vz, yaw, yaw_rate)

    # ---- failsafe actions ----------------------------------------------------------------------------
    def _apply_failsafe(self, ev: FailsafeEvent, now: float) -> None:
        self._say(ev.severity, ev.text)
        if ev.action == ACTION_DISARM and self.armed:
            self._disarm("Disarmed by failsafe", MAV_SEVERITY_CRITICAL)
        elif ev.action == ACTION_SURFACE and self.mode != SubMode.SURFACE:
            self._enter_mode(SubMode.SURFACE, now)
        elif ev.action == ACTION_DEPTH_HOLD:
            self._enter_mode(SubMode.ALT_HOLD, now)
            if math.isfinite(ev.depth):
                self._ref_depth = min(self._ref_depth, ev.depth)

    # ==== helpers ===================================================================================
    def _depth_limit(self) -> float:
        return max(0.0, self.cfg.FS_DEPTH_MAX - self.cfg.FS_DEPTH_MARGIN)

    def _max_speed(self) -> float:
        """Top speed the loops may ask for: 95 % of the speed at max rpm (feed-forward map)."""
        return 0.95 * self.max_rpm / self.cfg.SPD_FF if self.cfg.SPD_FF > 0 else 2.0

    def _cruise(self) -> float:
        return self.speed_override if self.speed_override > 0.0 else self.cfg.WPNAV_SPEED * 0.01

    # ==== telemetry ===================================================================================
    def status(self) -> AutopilotStatus:
        rudder, stern, rpm = self._cmd
        pwm = (self._pwm(rudder, self.max_rudder), self._pwm(stern, self.max_stern), self._pwm(rpm, self.max_rpm),
               SERVO_PWM_TRIM, SERVO_PWM_TRIM, SERVO_PWM_TRIM, SERVO_PWM_TRIM, SERVO_PWM_TRIM)
        s = self._sensors
        active = self.armed
        lateral = active and self._lateral == L_HEADING
        vertical_depth = active and self._vertical == V_DEPTH
        vertical_pitch = active and self._vertical in (V_DEPTH, V_PITCH)
        speed = active and self._thrust == T_SPEED
        depth_ref = clamp(self._ref_depth, self._min_depth_ref, self._depth_limit())
        alt_error = (s.depth_m - depth_ref) if (vertical_depth and s is not None) else 0.0
        aspd_error = (self._ref_surge - self._speed) if (speed and s is not None) else 0.0
        fs = self.failsafe
        guided_kind = None
        if self.mode == SubMode.GUIDED:
            guided_kind = self.guided.kind if self.guided is not None else "hold"
        return AutopilotStatus(
            mode=int(self.mode), armed=self.armed, system_status=self.system_status,
            nav_roll=0.0,
            nav_pitch=math.degrees(self._ref_pitch) if vertical_pitch else 0.0,
            nav_bearing=math.degrees(wrap_2pi(self._ref_heading)) if lateral else
            (math.degrees(wrap_2pi(s.yaw_rad)) if s is not None else 0.0),
            target_bearing=math.degrees(wrap_2pi(self._target_bearing)),
            wp_dist=self._wp_dist, alt_error=alt_error, aspd_error=aspd_error, xtrack_error=self._xtrack,
            position_target=self._position_target if self.mode in (SubMode.GUIDED, SubMode.AUTO) else None,
            servo_pwm=pwm,
            failsafe=FailsafeFlags(gcs=fs.gcs, leak=fs.leak, depth=fs.depth, crash=fs.crash, pilot=fs.pilot,
                                   target_timeout=self.target_timeout),
            target_depth=depth_ref if vertical_depth else None,
            target_heading=math.degrees(wrap_2pi(self._ref_heading)) if lateral else None,
            target_surge=self._ref_surge if speed else None,
            mission_current=self.mission_current, mission_count=len(self.mission_exec.items),
            guided_kind=guided_kind)

    @staticmethod
    def _pwm(value: float, limit: float) -> int:
        if limit <= 0.0:
            return SERVO_PWM_TRIM
        span = SERVO_PWM_MAX - SERVO_PWM_TRIM
        return int(round(clamp(SERVO_PWM_TRIM + span * value / limit, SERVO_PWM_MIN, SERVO_PWM_MAX)))


# ArduSub default joystick buttons (bit, action); see Autopilot._buttons
JOYSTICK_BUTTONS = (
    (1, lambda ap, now: ap.set_mode(now, SubMode.MANUAL)),
    (2, lambda ap, now: ap.set_mode(now, SubMode.ALT_HOLD)),
    (3, lambda ap, now: ap.set_mode(now, SubMode.STABILIZE)),
    (4, lambda ap, now: ap.disarm(now)),
    (6, lambda ap, now: ap.arm(now)),
)
