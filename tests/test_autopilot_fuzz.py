"""Fuzz the Autopilot API with random commands between steps: it never raises, every answer is a
CommandResult, and the actuator commands stay finite and inside the vehicle's limits."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl.autopilot import CommandResult, MissionItem
from tests.test_autopilot_support import make_sim

finite_or_not = st.one_of(st.floats(-1e4, 1e4), st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e30]))
masks = st.one_of(st.integers(0, 4095), st.sampled_from([0b110111111000, 0b110111000111, 0b100111000000]))
frames = st.one_of(st.integers(0, 21), st.sampled_from([1, 6, 8, 9, 11]))

local = st.tuples(st.just("local"), masks, frames, *[finite_or_not] * 11)
global_ = st.tuples(st.just("global"), masks, frames, st.floats(-100, 100), st.floats(-200, 200), finite_or_not,
                    *[finite_or_not] * 3)
attitude = st.tuples(st.just("attitude"), st.integers(0, 255), st.tuples(*[finite_or_not] * 4),
                     st.floats(-1.0, 2.0))
manual = st.tuples(st.just("manual"), *[st.integers(-40000, 40000)] * 4)
mode = st.tuples(st.just("mode"), st.integers(-2, 25))
arming = st.tuples(st.just("arm"), st.booleans(), st.booleans())
mission = st.tuples(st.just("mission"), st.lists(
    st.tuples(st.sampled_from([16, 17, 19, 93, 178, 183]), st.sampled_from([0, 1, 2, 3, 5, 6, 10, 11, 30]),
              finite_or_not, finite_or_not, finite_or_not, finite_or_not), max_size=5))
beat = st.tuples(st.just("beat"), st.integers(0, 255))
actions = st.lists(st.one_of(local, global_, attitude, manual, mode, arming, mission, beat), min_size=1, max_size=25)


def apply(sim, action) -> None:
    ap, now, kind = sim.autopilot, sim.time_s, action[0]
    r = None
    if kind == "local":
        _, m, f, x, y, z, vx, vy, vz, ax, ay, az, yaw, yr = action
        r = ap.set_position_target_local(now, type_mask=m, frame=f, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz, afx=ax,
                                         afy=ay, afz=az, yaw=yaw, yaw_rate=yr)
    elif kind == "global":
        _, m, f, lat, lon, alt, vx, vy, vz = action
        r = ap.set_position_target_global(now, type_mask=m, frame=f, lat_deg=lat, lon_deg=lon, alt_m=alt, vx=vx,
                                          vy=vy, vz=vz, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
    elif kind == "attitude":
        _, m, q, thrust = action
        r = ap.set_attitude_target(now, type_mask=m, q=q, body_roll_rate=0.0, body_pitch_rate=0.0,
                                   body_yaw_rate=0.0, thrust=thrust)
    elif kind == "manual":
        ap.manual_control(now, *action[1:])
    elif kind == "mode":
        r = ap.set_mode(now, action[1])
    elif kind == "arm":
        r = ap.arm(now, force=action[2]) if action[1] else ap.disarm(now)
    elif kind == "mission":
        items = [MissionItem(0, 0, 16)] + [MissionItem(i + 1, f, c, p1, p2, 0.0, 0.0, x, 0.0, z)
                                           for i, (c, f, p1, p2, x, z) in enumerate(action[1])]
        r = ap.set_mission(items)
    else:
        ap.gcs_heartbeat(now, action[1])
    assert r is None or isinstance(r, CommandResult)
    assert r is None or r.accepted or r.reason                       # every rejection says why


def fly_fuzzed(sequence) -> None:
    sim = make_sim(z=10.0, u=1.2, seabed_depth=40.0)
    v = sim.plant.vehicle
    for action in sequence:
        apply(sim, action)
        for _ in range(10):
            cmd = sim.autopilot.update(sim.time_s, sim.sensors)
            for value, limit in ((cmd.rudder_rad, v.max_rudder_rad), (cmd.stern_rad, v.max_stern_rad),
                                 (cmd.rpm, v.max_rpm)):
                assert math.isfinite(value) and abs(value) <= limit + 1e-9
            sim.plant.step(cmd)
            sim._sensors = sim.plant.sense()
            sim.autopilot.observe(sim._sensors)
        st_ = sim.autopilot.status()
        assert len(st_.servo_pwm) == 8 and all(1100 <= p <= 1900 for p in st_.servo_pwm)
        for severity, text in sim.autopilot.drain_statustext():
            assert 0 <= severity <= 7 and len(text) <= 50


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actions)
def test_random_commands_never_break_the_autopilot(sequence):
    fly_fuzzed(sequence)


@pytest.mark.slow
@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actions)
def test_random_commands_never_break_the_autopilot_soak(sequence):
    fly_fuzzed(sequence)
