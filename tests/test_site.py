"""The built-in hydrothermal site: seabed grid, the 215-point route, shipped package data."""

from __future__ import annotations

import numpy as np
import pytest

from companion import builtin
from protocols.errors import InputError
from protocols.site import (END_DEPTH_M, N_ROUTE_POINTS, SITE_SEED, VENT_XY, Seabed, builtin_seabed,
                            hydrothermal_route, hydrothermal_seabed)


@pytest.fixture(scope="module")
def site():
    seabed = hydrothermal_seabed(SITE_SEED)
    return hydrothermal_route(seabed, seed=SITE_SEED), seabed


# ---- shipped data ---------------------------------------------------------------------------------------
def test_shipped_files_equal_the_seeded_generator():
    assert builtin.shipped_matches_generator() == []


def test_shipped_route_and_seabed_load(site):
    route, seabed = site
    shipped = builtin.load_builtin_route()
    assert shipped.n == N_ROUTE_POINTS
    np.testing.assert_array_equal(shipped.positions, route.positions)
    np.testing.assert_array_equal(builtin_seabed().depth, seabed.depth)


def test_regenerated_files_are_byte_identical(tmp_path):
    a = builtin.write_site(tmp_path / "a")
    b = builtin.write_site(tmp_path / "b")
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]


def test_check_cli_reports_agreement(capsys):
    assert builtin.main(["--check"]) == 0


def test_unwritable_output_is_one_line_and_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert builtin.main(["--write", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("companion.builtin: cannot write")


def test_plot_writes_a_png(tmp_path):
    out = tmp_path / "site.png"
    assert builtin.main(["--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- the route looks like the paper's (Section 4.1, Fig. 6; Section 6) -----------------------------------
def test_route_has_215_points_at_survey_speeds(site):
    route, _ = site
    assert route.n == 215
    speed = np.linalg.norm(np.diff(route.positions, axis=0), axis=1) / np.diff(route.t)
    assert 0.28 <= speed.min() and speed.max() <= 0.5
    assert 200.0 < route.duration < 500.0


def test_route_headings_and_depths_match_the_pool_test(site):
    route, seabed = site
    assert route.yaw_deg[0] == pytest.approx(-58.0, abs=1.0)
    assert route.yaw_deg[-1] % 360 == pytest.approx(150.0, abs=2.0)
    assert 4.3 <= route.z[0] <= 5.7
    assert route.z[-1] == pytest.approx(END_DEPTH_M, abs=0.1)
    lowest = int(np.argmin(route.yaw_deg))
    assert route.yaw_deg[-1] - route.yaw_deg[lowest] > 260.0       # the spiral turn
    assert np.all(np.diff(route.yaw_deg[lowest:]) >= 0)            # clockwise, heading increasing
    assert 5.5 <= seabed.depth.min() and seabed.depth.max() <= 10.0        # pool scale, vent top shallowest
    assert np.percentile(seabed.depth, 1) >= 6.0


def test_route_descends_the_slope_then_follows_the_field_at_2m(site):
    route, seabed = site
    altitude = seabed.altitude(route.x, route.y, route.z)
    field = (route.t > 60) & (route.t < 240)
    assert np.median(altitude[field]) == pytest.approx(2.0, abs=0.05)
    assert altitude.min() >= 1.5
    # the deposit field is bumpy: its seabed varies by more than a metre under the route
    bottom = seabed.depth_at(route.x[field], route.y[field])
    assert np.ptp(bottom) > 1.0
    first = route.t < 60
    assert np.all(np.diff(route.z[first]) >= -1e-3)                # descending the slope


def test_spiral_circles_the_vent(site):
    route, _ = site
    lowest = int(np.argmin(route.yaw_deg))
    sx, sy = route.x[lowest:] - VENT_XY[0], route.y[lowest:] - VENT_XY[1]
    r = np.hypot(sx, sy)
    assert 3.0 < r.min() and r.max() < 6.0
    bearing = np.unwrap(np.arctan2(sy, sx))
    assert np.degrees(bearing[-1] - bearing[0]) > 250.0


def test_yaw_is_the_path_tangent(site):
    route, _ = site
    course = np.degrees(np.arctan2(np.gradient(route.y, route.t), np.gradient(route.x, route.t)))
    error = (route.yaw_deg - course + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(error[1:-1])) < 6.0
    assert np.median(np.abs(error)) < 1.0


def test_waypoint_timing_is_irregular_and_denser_in_curves(site):
    route, _ = site
    dt = np.diff(route.t)
    assert dt.std() / dt.mean() > 0.2
    spacing = np.linalg.norm(np.diff(route.positions[:, :2], axis=0), axis=1)
    straight = route.t[1:] < 60
    spiral = np.arange(1, route.n) > int(np.argmin(route.yaw_deg))
    assert spacing[spiral].mean() < 0.7 * spacing[straight].mean()


def test_site_is_deterministic_for_a_seed():
    a, b, c = hydrothermal_seabed(3), hydrothermal_seabed(3), hydrothermal_seabed(4)
    np.testing.assert_array_equal(a.depth, b.depth)
    assert not np.array_equal(a.depth, c.depth)
    np.testing.assert_array_equal(hydrothermal_route(a, seed=3).t, hydrothermal_route(b, seed=3).t)
    assert not np.array_equal(hydrothermal_route(a, seed=3).t, hydrothermal_route(a, seed=4).t)


# ---- Seabed ----------------------------------------------------------------------------------------------
def _plane_seabed():
    x = np.array([0.0, 1.0, 3.0])
    y = np.array([-1.0, 0.0, 2.0, 5.0])
    X, Y = np.meshgrid(x, y, indexing="ij")
    return Seabed(x, y, 7.0 + 0.5 * X - 0.25 * Y + 0.1 * X * Y)


def test_depth_at_is_bilinear_and_vectorised():
    sb = _plane_seabed()
    rng = np.random.default_rng(0)
    px, py = rng.uniform(0, 3, (5, 7)), rng.uniform(-1, 5, (5, 7))
    got = sb.depth_at(px, py)
    assert got.shape == (5, 7)
    np.testing.assert_allclose(got, 7.0 + 0.5 * px - 0.25 * py + 0.1 * px * py, atol=1e-12)
    assert sb.depth_at(1.0, 2.0) == pytest.approx(sb.depth[1, 2])


def test_depth_outside_the_grid_extends_the_edge():
    sb = _plane_seabed()
    assert sb.depth_at(-10.0, 0.0) == pytest.approx(sb.depth_at(0.0, 0.0))
    assert sb.depth_at(1.0, 99.0) == pytest.approx(sb.depth_at(1.0, 5.0))
    assert not sb.contains(-10.0, 0.0) and sb.contains(1.0, 1.0)
    assert sb.bounds == (0.0, 3.0, -1.0, 5.0)


def test_seabed_npz_round_trip():
    sb = _plane_seabed()
    back = Seabed.from_npz_bytes(sb.to_npz_bytes())
    np.testing.assert_array_equal(back.depth, sb.depth)
    assert sb.to_npz_bytes() == sb.to_npz_bytes()


@pytest.mark.parametrize("data", [b"", b"not a zip at all", b"PK\x03\x04garbage"])
def test_unreadable_seabed_npz_is_an_input_error(data):
    with pytest.raises(InputError, match="not a readable seabed npz"):
        Seabed.from_npz_bytes(data, source="bad.npz")


def test_seabed_npz_missing_array_is_an_input_error():
    import io
    buf = io.BytesIO()
    np.savez(buf, x=np.arange(3.0), y=np.arange(3.0))
    with pytest.raises(InputError, match="field 'depth': missing array"):
        Seabed.from_npz_bytes(buf.getvalue(), source="bad.npz")


@pytest.mark.parametrize("x, y, depth, field", [
    ([0.0, 0.0, 1.0], [0.0, 1.0], np.zeros((3, 2)), "x"),
    ([0.0, 1.0], [0.0], np.zeros((2, 1)), "y"),
    ([0.0, 1.0], [0.0, 1.0], np.zeros((3, 2)), "depth"),
    ([0.0, 1.0], [0.0, 1.0], [[0.0, np.nan], [1.0, 1.0]], "depth"),
])
def test_bad_seabed_grids_are_input_errors(x, y, depth, field):
    with pytest.raises(InputError) as e:
        Seabed(np.array(x), np.array(y), np.array(depth), source="grid")
    assert e.value.field == field
