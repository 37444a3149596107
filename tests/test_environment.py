"""Current, vent plume (Morton-Taylor-Turner), Gauss-Markov turbulence and seabed of the SITL."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.environment import (Current, CurrentLayer, Environment, FlatSeabed, GaussMarkovTurbulence, GridSeabed,
                              VentPlume)


def test_uniform_current_flows_towards_its_direction():
    env = Environment(current=Current(0.15, 60.0))
    assert np.allclose(env.current_ned(5.0), [0.15 * math.cos(math.radians(60)), 0.15 * math.sin(math.radians(60)), 0])
    assert np.allclose(env.water_velocity(1.0, 2.0, 30.0, 7.0), env.current_ned(0.0))
    assert np.allclose(Environment(current=Current(0.2, 270.0)).current_ned(0.0), [0.0, -0.2, 0.0], atol=1e-12)


def test_layered_current_interpolates_components_in_depth_and_holds_beyond_the_ends():
    current = Current(layers=[CurrentLayer(10.0, 0.1, 0.0), CurrentLayer(0.0, 0.3, 90.0)])
    assert current.north_east(-1.0) == pytest.approx((0.0, 0.3), abs=1e-12)
    assert current.north_east(0.0) == pytest.approx((0.0, 0.3), abs=1e-12)
    assert current.north_east(5.0) == pytest.approx((0.05, 0.15))
    assert current.north_east(2.5) == pytest.approx((0.025, 0.225))      # a quarter of the way down
    assert current.north_east(50.0) == pytest.approx((0.1, 0.0), abs=1e-12)


def _plume(**kw) -> VentPlume:
    values = dict(x_m=10.0, y_m=-5.0, vent_depth_m=30.0, speed_m_s=0.18, reference_height_m=2.0, tilt_deg=2.5,
                  tilt_direction_deg=60.0, entrainment_alpha=0.1, source_radius_m=0.2, max_height_m=40.0)
    values.update(kw)
    return VentPlume(**values)


def _axis_point(plume: VentPlume, height: float) -> tuple[float, float, float]:
    lean = height * math.tan(math.radians(plume.tilt_deg))
    az = math.radians(plume.tilt_direction_deg)
    return plume.x_m + lean * math.cos(az), plume.y_m + lean * math.sin(az), plume.vent_depth_m - height


def test_plume_centreline_speed_and_direction_at_reference_height():
    plume = _plume()
    v = np.array(plume.velocity(*_axis_point(plume, 2.0)))
    assert np.linalg.norm(v) == pytest.approx(0.18, rel=1e-9)
    assert v[2] < 0                                                    # rising
    assert math.degrees(math.atan2(math.hypot(v[0], v[1]), -v[2])) == pytest.approx(2.5)   # 2.5 deg from vertical
    assert math.degrees(math.atan2(v[1], v[0])) == pytest.approx(60.0)   # leaning the way it was told


def test_plume_similarity_laws():
    plume = _plume(entrainment_inflow=False)
    h0 = plume.source_radius_m / (1.2 * plume.entrainment_alpha)
    # centreline speed ~ H^(-1/3), radius 6/5 alpha H, with H measured from the virtual origin
    w4, w16 = (np.linalg.norm(plume.velocity(*_axis_point(plume, h))) for h in (4.0, 16.0))
    assert w16 / w4 == pytest.approx(((4 + h0) / (16 + h0)) ** (1 / 3))
    assert plume.radius_m(10.0) == pytest.approx(1.2 * 0.1 * (10.0 + h0))
    assert plume.radius_m(0.0) == pytest.approx(plume.source_radius_m)
    # Gaussian radial profile: exp(-1) of the centreline at r = b
    x, y, z = _axis_point(plume, 10.0)
    b = plume.radius_m(10.0)
    on = np.linalg.norm(plume.velocity(x, y, z))
    off = np.linalg.norm(plume.velocity(x + b * math.cos(0.3), y + b * math.sin(0.3), z))
    assert off / on == pytest.approx(math.exp(-1.0))


def test_plume_is_felt_near_its_axis_and_not_far_from_it():
    plume = _plume()
    env = Environment(plume=plume)
    x, y, z = _axis_point(plume, 3.0)
    assert env.plume_velocity(x, y, z)[2] < -0.1
    assert abs(env.plume_velocity(x + 30.0, y, z)[2]) < 1e-12
    assert np.allclose(env.plume_velocity(x, y, plume.vent_depth_m + 1.0), 0.0)   # below the vent
    assert np.allclose(env.plume_velocity(x, y, plume.vent_depth_m - 45.0), 0.0)  # above the rise height
    assert np.allclose(Environment().plume_velocity(x, y, z), 0.0)


def test_plume_entrainment_draws_water_in_at_about_alpha_times_centreline_speed():
    plume = _plume()
    x, y, z = _axis_point(plume, 10.0)
    b = plume.radius_m(10.0)
    w_c = plume.centreline_speed(10.0)
    radial, _, _ = plume.velocity(x + b, y, z)            # a point north of the axis: radial = north component
    assert radial < 0                                                      # inwards
    assert abs(radial) == pytest.approx(plume.entrainment_alpha * w_c, rel=0.15)
    far_n, _, _ = plume.velocity(x + 20 * b, y, z)
    assert abs(far_n) < abs(radial) / 10


def test_plume_flow_rises_smoothly_to_zero_at_the_rise_height():
    plume = _plume(tilt_deg=0.0)
    speeds = [abs(plume.velocity(10.0, -5.0, 30.0 - h)[2]) for h in np.linspace(30.0, 40.0, 50)]
    assert speeds[0] > 0 and speeds[-1] == pytest.approx(0.0, abs=1e-6)
    assert np.all(np.diff(speeds) <= 1e-12)


def test_plume_temperature_anomaly_decays_with_height():
    plume = _plume(temperature_anomaly_c=2.0)
    env = Environment(plume=plume, water_temperature_c=3.0)
    assert env.temperature_c(*_axis_point(plume, 2.0)) == pytest.approx(5.0)
    assert 3.0 < env.temperature_c(*_axis_point(plume, 10.0)) < 3.5
    assert env.temperature_c(100.0, 100.0, 10.0) == 3.0


def test_turbulence_statistics_and_correlation_time():
    turb = GaussMarkovTurbulence(0.05, time_constant_s=2.0, vertical_sigma_m_s=0.01, seed=3)
    samples = np.array([turb.sample(0.1 * k) for k in range(1, 200001)])
    assert np.std(samples[:, 0]) == pytest.approx(0.05, rel=0.05)
    assert np.std(samples[:, 2]) == pytest.approx(0.01, rel=0.05)
    lag = 20                                                                # 2 s = one correlation time
    x = samples[:, 1] - samples[:, 1].mean()
    rho = float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)


def test_turbulence_is_seeded_and_resets():
    a = GaussMarkovTurbulence(0.05, 2.0, seed=11)
    b = GaussMarkovTurbulence(0.05, 2.0, seed=11)
    c = GaussMarkovTurbulence(0.05, 2.0, seed=12)
    pa = [a.sample(0.02 * k) for k in range(100)]
    assert pa == [b.sample(0.02 * k) for k in range(100)]
    assert pa != [c.sample(0.02 * k) for k in range(100)]
    assert a.sample(0.5) == pa[-1]                                          # no running backwards
    a.reset()
    assert [a.sample(0.02 * k) for k in range(100)] == pa


def test_grid_seabed_matches_the_shipped_site_and_flat_seabed():
    from protocols.site import builtin_seabed
    shipped = builtin_seabed()
    grid = GridSeabed(shipped.x, shipped.y, shipped.depth)
    rng = np.random.default_rng(0)
    xs = rng.uniform(shipped.x[0] - 5, shipped.x[-1] + 5, 200)
    ys = rng.uniform(shipped.y[0] - 5, shipped.y[-1] + 5, 200)
    ours = np.array([grid.depth_at(x, y) for x, y in zip(xs, ys)])
    assert np.allclose(ours, shipped.depth_at(xs, ys), atol=1e-9)
    env = Environment(seabed=FlatSeabed(12.0))
    assert env.depth_of_seabed(3.0, 4.0) == 12.0
    assert Environment().depth_of_seabed(0.0, 0.0) == math.inf
