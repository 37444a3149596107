"""Sensors: seeded noise and bias as configured, bottom lock, pressure, leak, navigation drift."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.environment import Environment, FlatSeabed
from sitl.plant import ActuatorCommand, Plant
from sitl.sensors import NoiseSpec, SensorConfig, Sensors, wrap_pi

NOISY = SensorConfig(depth=NoiseSpec(0.05, 0.1), attitude=NoiseSpec(math.radians(0.2), math.radians(0.5)),
                     gyro=NoiseSpec(0.002, -0.001), dvl=NoiseSpec(0.01, 0.02), altitude=NoiseSpec(0.03, -0.05),
                     nav=NoiseSpec(0.5, 1.0), temperature=NoiseSpec(0.01, 0.2))


def _readings(config: SensorConfig, n: int, seed: int = 4):
    plant = Plant(environment=Environment(seabed=FlatSeabed(30.0)), eta0=[5.0, -3.0, 20.0, 0.0, 0.0, 1.0],
                  sensor_config=config, seed=seed)
    return plant, [plant.sense() for _ in range(n)]


def test_noise_and_bias_statistics_match_the_configuration():
    n = 20000
    plant, readings = _readings(NOISY, n)
    c = NOISY
    truth_and_spec = {                                    # every noisy channel: (true value, its NoiseSpec)
        "depth_m": (20.0, c.depth), "roll_rad": (0.0, c.attitude), "pitch_rad": (0.0, c.attitude),
        "yaw_rad": (1.0, c.attitude), "p": (0.0, c.gyro), "q": (0.0, c.gyro), "r": (0.0, c.gyro),
        "dvl_u": (0.0, c.dvl), "dvl_v": (0.0, c.dvl), "dvl_w": (0.0, c.dvl), "altitude_m": (10.0, c.altitude),
        "nav_x": (5.0, c.nav), "nav_y": (-3.0, c.nav), "nav_z": (20.0, c.nav), "water_temp_c": (4.0, c.temperature)}
    errors = []
    for name, (true_value, expected) in truth_and_spec.items():
        values = np.array([getattr(r, name) for r in readings])
        assert values.mean() - true_value == pytest.approx(expected.bias, abs=5 * expected.sd / math.sqrt(n)), name
        assert values.std() == pytest.approx(expected.sd, rel=0.03), name
        errors.append((values - values.mean()) / values.std())
    # the errors of all channels are mutually independent (no shared draws)
    corr = np.corrcoef(np.array(errors))
    assert np.max(np.abs(corr - np.identity(len(errors)))) < 0.03


def test_ideal_sensors_report_the_truth():
    plant = Plant(environment=Environment(seabed=FlatSeabed(30.0)), eta0=[1.0, 2.0, 10.0, 0.1, -0.05, 4.0])
    plant.run(ActuatorCommand(rudder_rad=0.1, rpm=1000.0), 5.0)
    r = plant.sense()
    eta, nu = plant.eta, plant.nu
    assert (r.nav_x, r.nav_y, r.nav_z, r.depth_m) == pytest.approx((eta[0], eta[1], eta[2], eta[2]))
    assert (r.roll_rad, r.pitch_rad) == pytest.approx((eta[3], eta[4]))
    assert r.yaw_rad == pytest.approx(wrap_pi(eta[5]))
    assert (r.dvl_u, r.dvl_v, r.dvl_w, r.p, r.q, r.r) == pytest.approx(tuple(nu))
    assert r.altitude_m == pytest.approx(plant.altitude_m)
    assert r.t == plant.t and r.leak is False


def test_pressure_follows_depth_and_yaw_is_wrapped():
    plant, (r,) = _readings(SensorConfig(), 1)
    assert r.pressure_pa == pytest.approx(101325.0 + 1026.0 * 9.81 * 20.0)
    assert wrap_pi(3 * math.pi) == pytest.approx(-math.pi)
    assert wrap_pi(-0.5) == -0.5
    plant.eta = [0, 0, 20.0, 0, 0, 7.0]
    assert -math.pi <= plant.sense().yaw_rad < math.pi


def test_altitude_is_nan_without_bottom_lock():
    plant = Plant(environment=Environment(seabed=FlatSeabed(100.0)), eta0=[0, 0, 20.0, 0, 0, 0],
                  sensor_config=SensorConfig(dvl_max_altitude_m=30.0))
    assert math.isnan(plant.sense().altitude_m)
    plant.eta = [0, 0, 75.0, 0, 0, 0]
    assert plant.sense().altitude_m == pytest.approx(25.0)
    assert math.isnan(Plant(eta0=[0, 0, 5.0, 0, 0, 0]).sense().altitude_m)           # no seabed at all


def test_navigation_drift_is_a_random_walk():
    k = 0.05
    finals = []
    for seed in range(300):
        sensors = Sensors(SensorConfig(nav_drift_m_sqrt_s=k), seed=seed)
        for step in range(401):                                   # read every 0.25 s for 100 s
            r = sensors.read(step * 0.25, [0.0] * 6, [0.0] * 6, math.inf, False, 4.0, 1026.0, 9.81)
        finals.append((r.nav_x, r.nav_z))
    finals = np.array(finals)
    assert np.std(finals[:, 0]) == pytest.approx(k * math.sqrt(100.0), rel=0.15)     # sd grows like sqrt(t)
    assert np.all(finals[:, 1] == 0.0)                                               # horizontal only


def test_sensor_noise_is_seeded():
    _, a = _readings(NOISY, 50, seed=9)
    _, b = _readings(NOISY, 50, seed=9)
    _, c = _readings(NOISY, 50, seed=10)
    assert a == b and a != c
