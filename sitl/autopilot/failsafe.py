"""Failsafe monitors: GCS heartbeat loss, pilot input, leak, depth envelope, crash check (ArduSub failsafe.cpp).

Each monitor latches when it triggers, reports one STATUSTEXT with the reason and returns the action for the
autopilot to take; it clears (with a notice) when the condition goes away. Actions by parameter:

* GCS loss (FS_GCS_ENABLE, after FS_GCS_TIMEOUT s without a heartbeat from the controlling station, once one
  has been seen, only while armed as in ArduSub): 1 warn, 2 disarm, 3 depth hold (ALT_HOLD), 4 SURFACE.
* Leak (FS_LEAK_ENABLE): 1 warn, 2 SURFACE.
* Depth envelope (FS_DEPTH_ENABLE, deeper than FS_DEPTH_MAX): 1 warn, 2 hold FS_DEPTH_MARGIN shallower than the
  envelope (ALT_HOLD), 3 SURFACE. Separately, every depth reference is clamped to the envelope.
* Pilot input (FS_PILOT_INPUT, no MANUAL_CONTROL for FS_PILOT_TIMEOUT s while armed; ArduSub's default is
  2 = disarm, here 0 = off because a companion flying GUIDED/AUTO sends no joystick): 1 warn, 2 disarm.
* Crash (FS_CRASH_CHECK): seabed contact (altitude < FS_CRASH_ALT for 0.5 s) or, outside MANUAL, a pitch-loop
  error or roll beyond FS_CRASH_ANGLE for FS_CRASH_TIME s (ArduSub crash_check.cpp uses 30 deg / 2 s on the
  attitude error; a torpedo's heading error is large in every turn, so only pitch and roll count): 1 warn,
  2 disarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.autopilot.config import (
    FS_CRASH_DISABLED, FS_CRASH_DISARM, FS_DEPTH_DISABLED, FS_DEPTH_HOLD, FS_DEPTH_SURFACE, FS_GCS_DEPTH_HOLD,
    FS_GCS_DISABLED, FS_GCS_DISARM, FS_GCS_SURFACE, FS_LEAK_DISABLED, FS_LEAK_SURFACE, FS_PILOT_DISABLED,
    FS_PILOT_DISARM,
)
from sitl.autopilot.types import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_EMERGENCY, MAV_SEVERITY_NOTICE

ACTION_WARN, ACTION_DISARM, ACTION_DEPTH_HOLD, ACTION_SURFACE = "warn", "disarm", "depth_hold", "surface"
SEABED_CONTACT_S = 0.5


@dataclass(frozen=True)
class FailsafeEvent:
    kind: str          # 'gcs', 'pilot', 'leak', 'depth', 'crash'
    action: str        # one of ACTION_*; 'clear' when the condition went away
    severity: int
    text: str          # STATUSTEXT, <= 50 chars
    depth: float = math.nan   # for depth holds: the depth to hold


class FailsafeMonitor:
    def __init__(self) -> None:
        self.gcs = self.leak = self.depth = self.crash = self.pilot = False
        self.last_gcs_heartbeat: float | None = None
        self._attitude_bad_since: float | None = None
        self._seabed_since: float | None = None

    def gcs_heartbeat(self, now: float) -> None:
        self.last_gcs_heartbeat = now

    def reset_crash(self) -> None:
        self.crash = False
        self._attitude_bad_since = self._seabed_since = None

    @property
    def any(self) -> bool:
        return self.gcs or self.leak or self.depth or self.crash or self.pilot

    def check(self, now: float, s, cfg, *, armed: bool, manual: bool, pitch_error: float | None,
              last_pilot_input: float = -math.inf) -> list[FailsafeEvent]:
        events: list[FailsafeEvent] = []
        self._check_gcs(now, cfg, armed, events)
        self._check_pilot(now, cfg, armed, last_pilot_input, events)
        self._check_leak(s, cfg, armed, events)
        self._check_depth(s, cfg, armed, events)
        self._check_crash(now, s, cfg, armed, manual, pitch_error, events)
        return events

    def _check_gcs(self, now: float, cfg, armed: bool, events: list) -> None:
        enabled = int(cfg.FS_GCS_ENABLE)
        if enabled == FS_GCS_DISABLED or self.last_gcs_heartbeat is None:
            if self.gcs:
                self.gcs = False
            return
        lost = now - self.last_gcs_heartbeat > cfg.FS_GCS_TIMEOUT
        if lost and not self.gcs and armed:
            self.gcs = True
            action = {FS_GCS_DISARM: ACTION_DISARM, FS_GCS_DEPTH_HOLD: ACTION_DEPTH_HOLD,
                      FS_GCS_SURFACE: ACTION_SURFACE}.get(enabled, ACTION_WARN)
            events.append(FailsafeEvent("gcs", action, MAV_SEVERITY_CRITICAL,
                                        f"Failsafe: GCS heartbeat lost, {action.replace('_', ' ')}"))
        elif not lost and self.gcs:
            self.gcs = False
            events.append(FailsafeEvent("gcs", "clear", MAV_SEVERITY_NOTICE, "GCS failsafe cleared"))

    def _check_pilot(self, now: float, cfg, armed: bool, last_input: float, events: list) -> None:
        """ArduSub failsafe_pilot_input_check: no MANUAL_CONTROL within FS_PILOT_TIMEOUT while armed.
        ``last_input`` counts arming as an input, so a vehicle armed without a joystick gets the timeout."""
        enabled = int(cfg.FS_PILOT_INPUT)
        if enabled == FS_PILOT_DISABLED or not armed or now - last_input <= cfg.FS_PILOT_TIMEOUT:
            self.pilot = False
            return
        if not self.pilot:
            self.pilot = True
            action = ACTION_DISARM if enabled == FS_PILOT_DISARM else ACTION_WARN
            events.append(FailsafeEvent("pilot", action, MAV_SEVERITY_CRITICAL, "Lost manual control"))

    def _check_leak(self, s, cfg, armed: bool, events: list) -> None:
        enabled = int(cfg.FS_LEAK_ENABLE)
        if not s.leak:
            if self.leak:
                self.leak = False
                events.append(FailsafeEvent("leak", "clear", MAV_SEVERITY_NOTICE, "Leak cleared"))
            return
        if self.leak or enabled == FS_LEAK_DISABLED:
            return
        self.leak = True
        action = ACTION_SURFACE if enabled == FS_LEAK_SURFACE and armed else ACTION_WARN
        text = "Leak Detected: surfacing" if action == ACTION_SURFACE else "Leak Detected"
        events.append(FailsafeEvent("leak", action, MAV_SEVERITY_CRITICAL, text))

    def _check_depth(self, s, cfg, armed: bool, events: list) -> None:
        enabled = int(cfg.FS_DEPTH_ENABLE)
        if enabled == FS_DEPTH_DISABLED:
            self.depth = False
            return
        limit = cfg.FS_DEPTH_MAX
        if s.depth_m > limit and not self.depth:
            self.depth = True
            action = {FS_DEPTH_HOLD: ACTION_DEPTH_HOLD, FS_DEPTH_SURFACE: ACTION_SURFACE}.get(enabled, ACTION_WARN)
            if not armed:
                action = ACTION_WARN
            events.append(FailsafeEvent("depth", action, MAV_SEVERITY_CRITICAL,
                                        f"Failsafe: depth {s.depth_m:.1f} m > max {limit:.0f} m",
                                        depth=max(0.0, limit - cfg.FS_DEPTH_MARGIN)))
        elif self.depth and s.depth_m < limit - cfg.FS_DEPTH_MARGIN:
            self.depth = False
            events.append(FailsafeEvent("depth", "clear", MAV_SEVERITY_NOTICE, "Depth failsafe cleared"))

    def _check_crash(self, now: float, s, cfg, armed: bool, manual: bool, pitch_error: float | None,
                     events: list) -> None:
        if int(cfg.FS_CRASH_CHECK) == FS_CRASH_DISABLED or not armed:
            self._attitude_bad_since = self._seabed_since = None
            return
        if self.crash:
            return
        alt = s.altitude_m
        touching = alt == alt and alt < cfg.FS_CRASH_ALT            # alt == alt: not NaN (no bottom lock)
        self._seabed_since = (self._seabed_since if self._seabed_since is not None else now) if touching else None
        limit = math.radians(cfg.FS_CRASH_ANGLE)
        bad_attitude = not manual and (abs(s.roll_rad) > limit or (pitch_error is not None and abs(pitch_error) > limit))
        self._attitude_bad_since = ((self._attitude_bad_since if self._attitude_bad_since is not None else now)
                                    if bad_attitude else None)
        reason = None
        if self._seabed_since is not None and now - self._seabed_since >= SEABED_CONTACT_S:
            reason = "seabed contact"
        elif self._attitude_bad_since is not None and now - self._attitude_bad_since >= cfg.FS_CRASH_TIME:
            reason = "attitude error"
        if reason is None:
            return
        self.crash = True
        disarm = int(cfg.FS_CRASH_CHECK) == FS_CRASH_DISARM
        events.append(FailsafeEvent("crash", ACTION_DISARM if disarm else ACTION_WARN, MAV_SEVERITY_EMERGENCY,
                                    f"Crash: {reason}{', disarming' if disarm else ''}"))
