"""Terrain following on the DVL altitude: GUIDED ABOVE_TERRAIN pos+vel targets and terrain-frame mission legs."""

from __future__ import annotations

import numpy as np

from protocols.ardusub import SubMode
from protocols.geo import ned_to_geodetic
from sitl.autopilot import MissionItem
from sitl.autopilot.types import (
    MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)
from tests.test_autopilot_support import POSITION_MASK, POSVEL_MASK, armed_in, fly, make_sim


class RisingSeabed:
    """Seabed at 20 m under x = 0, rising 1 m every 20 m northwards."""

    def depth_at(self, x, y):
        return 20.0 - 0.05 * x


def altitude(rows):
    return (20.0 - 0.05 * rows[:, 1]) - rows[:, 3]


def send_terrain(sim, mask, x, y, alt, vx=0.0, vy=0.0):
    lat, lon, _ = ned_to_geodetic(*sim.home, x, y, 0.0)
    return sim.autopilot.set_position_target_global(
        sim.time_s, type_mask=mask, frame=MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, lat_deg=lat, lon_deg=lon, alt_m=alt,
        vx=vx, vy=vy, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)


def test_guided_terrain_target_keeps_the_height_above_a_sloping_seabed():
    sim = armed_in(make_sim(z=10.0, u=1.2, seabed=RisingSeabed()), SubMode.GUIDED)
    start = sim.time_s
    rows = fly(sim, 120.0, lambda s: send_terrain(s, POSVEL_MASK, 5.0 + 1.2 * (s.time_s - start), 0.0, 4.0,
                                                  vx=1.2))
    late = rows[:, 0] > 50.0
    assert np.abs(altitude(rows[late]) - 4.0).max() < 0.3           # 4 m above the seabed as it rises
    assert rows[late, 3].max() - rows[late, 3].min() > 2.5          # ... so the depth changed by metres
    st = sim.autopilot.status()
    assert st.guided_kind == "posvel" and abs(st.position_target.z - sim.plant.eta[2]) < 0.5


def test_terrain_targets_need_a_velocity_and_a_positive_height():
    sim = armed_in(make_sim(z=10.0, seabed=RisingSeabed()), SubMode.GUIDED)
    r = send_terrain(sim, POSITION_MASK, 50.0, 0.0, 4.0)
    assert not r.accepted and "velocity" in r.reason
    r = send_terrain(sim, POSVEL_MASK, 50.0, 0.0, -4.0, vx=1.0)
    assert not r.accepted and "above the seabed" in r.reason


def test_terrain_mission_leg_and_no_bottom_lock_holds_depth():
    sim = make_sim(z=10.0, u=1.5, seabed=RisingSeabed())
    ap = sim.autopilot
    lat, lon, _ = ned_to_geodetic(*sim.home, 120.0, 0.0, 0.0)
    items = [MissionItem(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT),
             MissionItem(1, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, lat, lon,
                         3.0)]
    assert ap.set_mission(items).accepted
    armed_in(sim, SubMode.AUTO)
    rows = fly(sim, 75.0)
    late = (rows[:, 0] > 30.0) & (rows[:, 1] < 110.0)
    assert np.abs(altitude(rows[late]) - 3.0).max() < 0.5

    deep = armed_in(make_sim(z=10.0, u=1.2, seabed_depth=200.0), SubMode.GUIDED)   # beyond DVL range
    rows = fly(deep, 20.0, lambda s: send_terrain(s, POSVEL_MASK, 20.0 + 1.2 * s.time_s, 0.0, 4.0, vx=1.2))
    assert np.abs(rows[:, 3] - 10.0).max() < 0.3
    assert "Terrain: no bottom lock, holding depth" in [t for _, t in deep.autopilot.drain_statustext()]
