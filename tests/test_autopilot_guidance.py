"""Guidance laws and controller building blocks in isolation (signs, limits, anti-windup)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from sitl.autopilot.config import AUTOPILOT_PARAMS
from sitl.autopilot.controllers import (
    DepthController, HeadingController, SurgeController, fin_gain_schedule, wrap_2pi, wrap_pi,
)
from sitl.autopilot.guidance import (
    approach_speed, heading_from_course, los_path, los_to_point, moving_target_guidance, orbit_course,
)

CFG = SimpleNamespace(**{d.name: d.default for d in AUTOPILOT_PARAMS})
DEG = math.pi / 180.0


def test_angle_wrapping():
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_2pi(-0.5) == pytest.approx(2 * math.pi - 0.5)


def test_los_path_steers_back_to_the_track():
    # leg from (0, 0) north to (100, 0); vehicle 10 m east (right) of it
    chi, along, cross, leg = los_path(20.0, 10.0, 0.0, 0.0, 100.0, 0.0, lookahead=10.0)
    assert along == pytest.approx(20.0) and cross == pytest.approx(10.0) and leg == pytest.approx(100.0)
    assert chi == pytest.approx(-math.pi / 4)                      # atan(10/10) to port, back towards it
    chi, _, cross, _ = los_path(20.0, -10.0, 0.0, 0.0, 100.0, 0.0, lookahead=10.0)
    assert cross < 0 and chi == pytest.approx(math.pi / 4)
    chi, _, _, _ = los_path(20.0, 0.0, 0.0, 0.0, 100.0, 0.0, lookahead=10.0)
    assert chi == pytest.approx(0.0)


def test_los_to_point():
    chi, dist = los_to_point(0.0, 0.0, 0.0, 10.0)
    assert chi == pytest.approx(math.pi / 2) and dist == pytest.approx(10.0)


def test_orbit_course_is_clockwise_tangent_on_the_circle_and_points_home_from_far():
    chi, d = orbit_course(0.0, -20.0, 0.0, 0.0, 20.0, 10.0)        # west of the centre
    assert d == pytest.approx(20.0) and chi == pytest.approx(0.0, abs=1e-12)   # heading north = clockwise
    chi, _ = orbit_course(1000.0, 0.0, 0.0, 0.0, 20.0, 10.0)       # far north
    assert abs(wrap_pi(chi - math.pi)) < 0.03                      # nearly straight back south
    chi, _ = orbit_course(5.0, 0.0, 0.0, 0.0, 20.0, 10.0)          # inside: turn outwards
    assert 0.0 < wrap_pi(chi) < math.pi / 2


def test_moving_target_guidance_slows_when_ahead_and_speeds_when_behind():
    chi, surge, along, cross = moving_target_guidance(0.0, 0.0, 10.0, 0.0, 1.0, 0.0, 8.0, 0.2)
    assert along == pytest.approx(10.0) and surge == pytest.approx(3.0) and chi == pytest.approx(0.0)
    chi, surge, along, _ = moving_target_guidance(0.0, 0.0, -10.0, 0.0, 1.0, 0.0, 8.0, 0.2)
    assert along < 0 and surge == pytest.approx(-1.0) and chi == pytest.approx(0.0)   # caller clamps
    chi, _, _, cross = moving_target_guidance(0.0, 5.0, 0.0, 0.0, 1.0, 0.0, 5.0, 0.2)   # 5 m right of track
    assert cross == pytest.approx(5.0) and chi == pytest.approx(-math.pi / 4)
    assert moving_target_guidance(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 8.0, 0.2)[0] is None


def test_crab_compensation_and_approach_speed():
    assert heading_from_course(0.0, 0.1) == pytest.approx(2 * math.pi - 0.1)
    assert approach_speed(100.0, 3.0, 1.5, 0.5) == 1.5
    assert approach_speed(0.0, 3.0, 1.5, 0.5) == 0.5
    assert 0.5 < approach_speed(4.5, 3.0, 1.5, 0.5) < 1.5


def test_fin_gain_schedule_is_inverse_square_and_clamped():
    assert fin_gain_schedule(1.5, 1.5) == pytest.approx(1.0)
    assert fin_gain_schedule(3.0, 1.5) == pytest.approx(0.25)
    assert fin_gain_schedule(0.75, 1.5) == pytest.approx(4.0)
    assert fin_gain_schedule(0.0, 1.5) == 10.0


def test_heading_integrator_does_not_wind_up_in_a_saturated_turn():
    c = HeadingController()
    limit = 15 * DEG
    for _ in range(500):
        out = c.update(CFG, math.pi / 2, 0.0, 0.0, 1.5, 0.02, limit)
    assert out == limit and c.integral == 0.0                    # far from target: no integration
    for _ in range(500):
        c.update(CFG, 2 * DEG, 0.0, 0.0, 1.5, 0.02, limit)
    assert 0.0 < c.integral <= CFG.HDG_IMAX


def test_depth_loop_pitch_signs_and_limits():
    c = DepthController()
    too_deep = c.update(CFG, 10.0, 15.0, 0.0, 1.5, 0.02)
    assert too_deep == pytest.approx(CFG.PITCH_MAX * DEG)        # nose up, limited
    too_shallow = c.update(CFG, 10.0, 9.5, 0.0, 1.5, 0.02)
    assert too_shallow < 0.0
    ramp = c.update(CFG, 10.0, 10.0, 0.2, 1.5, 0.02)             # reference sinking at 0.2 m/s
    assert ramp == pytest.approx(-math.asin(0.2 / 1.5), rel=1e-3)


def test_surge_feed_forward_and_saturation():
    c = SurgeController()
    assert c.update(CFG, 1.0, 1.0, 0.02, 1525.0) == pytest.approx(CFG.SPD_FF)
    assert c.update(CFG, 3.0, 0.0, 0.02, 1525.0) == 1525.0
    assert c.update(CFG, 0.0, 2.0, 0.02, 1525.0) == 0.0         # no reverse thrust from the speed loop
