"""Inner loops settle on step commands without sustained oscillation (SITL at dt 0.02, true plant state)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocols.ardusub import SubMode
from tests.test_autopilot_support import (
    DEPTH_MASK, VELOCITY_MASK, armed_in, fly, make_sim, send_local, settling,
)

STEP_AT = 5.0
# "no sustained oscillation": over the last 10 s the fins stay still (a fin limit cycle or chatter shows here
# even when the hull filters it out of the heading and depth) and pitch is steady
FIN_PTP_MAX = 0.002          # rad (~0.1 deg); a settled loop moves its fins ~1e-4 rad
PITCH_PTP_MAX = 0.1          # deg


def _assert_quiet(rows, seconds=10.0):
    last = rows[:, 0] > rows[-1, 0] - seconds
    assert np.ptp(rows[last, 8]) < FIN_PTP_MAX, "rudder still moving"
    assert np.ptp(rows[last, 9]) < FIN_PTP_MAX, "stern planes still moving"
    assert np.ptp(np.degrees(rows[last, 5])) < PITCH_PTP_MAX, "pitch still oscillating"


def _depth_heading_step(yaw_deg_after: float, depth_after: float, speed: float = 1.5, seconds: float = 60.0):
    sim = armed_in(make_sim(z=10.0, u=speed), SubMode.GUIDED, speed=speed)

    def send(s):
        after = s.time_s >= STEP_AT
        return send_local(s, DEPTH_MASK, z=depth_after if after else 10.0,
                          yaw=math.radians(yaw_deg_after if after else 0.0))
    return fly(sim, seconds, send)


@pytest.mark.parametrize("step_deg, settle_s", [(30.0, 12.0), (90.0, 25.0)])
def test_heading_step_settles(step_deg, settle_s):
    rows = _depth_heading_step(step_deg, 10.0)
    t, psi = rows[:, 0], np.degrees(rows[:, 6])
    overshoot = max(0.0, psi[t >= STEP_AT].max() - step_deg)
    assert overshoot < 0.1 * step_deg
    assert settling(t, psi, step_deg, STEP_AT, band=0.05 * step_deg) < settle_s
    last = t > t[-1] - 10.0
    assert np.ptp(psi[last]) < 0.3                       # no sustained oscillation
    assert abs(psi[-1] - step_deg) < 0.5
    assert np.abs(rows[:, 3] - 10.0).max() < 0.5         # depth held through the turn
    _assert_quiet(rows)


def test_depth_step_settles():
    rows = _depth_heading_step(0.0, 12.0)
    t, z = rows[:, 0], rows[:, 3]
    assert z[t >= STEP_AT].max() - 12.0 < 0.2            # overshoot < 10 % of 2 m
    assert settling(t, z, 12.0, STEP_AT, band=0.1) < 20.0
    last = t > t[-1] - 10.0
    assert np.ptp(z[last]) < 0.015
    assert abs(z[-1] - 12.0) < 0.05
    assert np.abs(np.degrees(rows[:, 6])).max() < 1.0     # heading held through the dive
    _assert_quiet(rows)


def test_surge_step_settles():
    sim = armed_in(make_sim(z=10.0, u=0.5), SubMode.GUIDED)

    step_at = 15.0        # the propeller starts at rest: let the 0.5 m/s run settle first

    def send(s):
        return send_local(s, VELOCITY_MASK, vx=1.0 if s.time_s >= step_at else 0.5)
    rows = fly(sim, 50.0, send)
    t, u = rows[:, 0], rows[:, 7]
    assert abs(u[(t > step_at - 3.0) & (t < step_at)].mean() - 0.5) < 0.02
    assert u[t >= step_at].max() - 1.0 < 0.1
    assert settling(t, u, 1.0, step_at, band=0.05) < 10.0
    last = t > t[-1] - 10.0
    assert np.ptp(u[last]) < 0.02
    assert abs(u[-1] - 1.0) < 0.02
    assert np.ptp(rows[last, 10]) < 10.0                   # rpm steady (feed-forward ~610 rpm at 1 m/s)
    _assert_quiet(rows)


def test_loops_hold_under_sensor_noise():
    """With realistic sensor noise the loops still hold depth and heading closely (no noise-driven limit cycle)."""
    from sitl.sensors import NoiseSpec, SensorConfig
    noisy = SensorConfig(depth=NoiseSpec(0.02), attitude=NoiseSpec(math.radians(0.2)),
                         gyro=NoiseSpec(math.radians(0.2)), dvl=NoiseSpec(0.02), nav=NoiseSpec(0.3))
    sim = armed_in(make_sim(z=10.0, u=1.5, sensors=noisy, seed=3), SubMode.GUIDED, speed=1.5)
    rows = fly(sim, 40.0, lambda s: send_local(s, DEPTH_MASK, z=10.0, yaw=0.0))
    late = rows[:, 0] > 20.0
    assert np.abs(rows[late, 3] - 10.0).max() < 0.1
    assert np.abs(np.degrees(rows[late, 6])).max() < 1.0
