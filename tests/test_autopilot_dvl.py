"""A DVL dropout (velocity NaN) does not make the outputs neutral: the loops fly on the rpm map's speed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from protocols.ardusub import SubMode
from tests.test_autopilot_support import DEPTH_MASK, armed_in, make_sim, send_local

NAN = math.nan


def _fly_with_dvl_dropout(sim, seconds: float, dropout: tuple[float, float], send, every: float = 0.5,
                          at=None):
    """Step plant and autopilot directly, blanking the DVL velocity inside the ``dropout`` window (s)."""
    ap, plant = sim.autopilot, sim.plant
    k_send = int(round(every / plant.dt))
    rows = []
    for i in range(int(round(seconds / plant.dt))):
        s = plant.sense()
        if dropout[0] <= s.t < dropout[1]:
            s = dataclasses.replace(s, dvl_u=NAN, dvl_v=NAN, dvl_w=NAN)
        ap.observe(s)
        if i % k_send == 0:
            assert send(sim).accepted
        if at is not None:
            at(sim)
        plant.step(ap.update(plant.t, s))
        st = ap.status()
        rows.append((plant.t, plant.eta[2], plant.eta[5], plant.nu[0], plant.actuators[2], st.aspd_error))
    return np.array(rows)


def test_dvl_velocity_dropout_keeps_depth_heading_and_speed():
    sim = armed_in(make_sim(z=10.0, u=1.5), SubMode.GUIDED, speed=1.5)
    rows = _fly_with_dvl_dropout(sim, 60.0, (20.0, 50.0),
                                 lambda s: send_local(s, DEPTH_MASK, z=12.0, yaw=math.radians(30.0)))
    t, z, psi, u, rpm, aspd = rows.T
    said = [text for _, text in sim.autopilot.drain_statustext()]
    assert "DVL velocity lost: flying the rpm map" in said and "DVL velocity back" in said
    assert "Sensors invalid: outputs neutral" not in said
    blind = (t > 30.0) & (t < 50.0)
    assert np.abs(z[blind] - 12.0).max() < 0.1                     # the depth step is finished and held
    assert np.abs(np.degrees(psi[blind]) - 30.0).max() < 1.0       # the heading step too
    assert np.abs(u[blind] - 1.5).max() < 0.1                      # the rpm map keeps the speed (still water)
    assert rpm[blind].min() > 800.0                                # the propeller never stopped
    assert np.all(np.isfinite(aspd))                               # telemetry never NaN
    assert abs(u[-1] - 1.5) < 0.05                                 # and the DVL loop takes over again


def test_speed_change_without_dvl_velocity_follows_the_rpm_map():
    sim = armed_in(make_sim(z=10.0, u=1.5), SubMode.GUIDED, speed=1.5)
    slow_down = lambda s: s.time_s >= 15.0 and s.autopilot.speed_override == 1.5 and \
        s.autopilot.change_speed(s.time_s, 1, 1.0)
    rows = _fly_with_dvl_dropout(sim, 45.0, (10.0, 60.0), lambda s: send_local(s, DEPTH_MASK, z=10.0, yaw=0.0),
                                 at=slow_down)
    t, u = rows[:, 0], rows[:, 3]
    assert abs(u[t > 40.0].mean() - 1.0) < 0.08                    # blind, yet at the new speed
