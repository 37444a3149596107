"""The not-a-knot spline reference (eqs. 15-18): against scipy, Matlab semantics, pp round trip, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from companion.routes import builtin_route
from protocols.errors import InputError
from protocols.route import route_from_arrays
from protocols.spline import CHANNELS, SplineReference, not_a_knot_coefficients

TOL = 1e-9


def scipy_reference(t, values):
    return CubicSpline(t, values, bc_type="not-a-knot", extrapolate=True)


def sample_times(t, k=200):
    span = t[-1] - t[0]
    return np.concatenate((np.linspace(t[0] - 0.1 * span, t[-1] + 0.1 * span, k), t))


def assert_matches_scipy(t, values, tol=TOL):
    """Values, 1st and 2nd derivatives agree with scipy to tol (relative to the data's scale)."""
    ref = scipy_reference(t, values)
    spl = SplineReference(t, dict(zip(CHANNELS, not_a_knot_coefficients(t, values))))
    tt = sample_times(t)
    for d in range(3):
        got, want = spl.evaluate(tt, d), ref(tt, d)
        scale = max(1.0, float(np.max(np.abs(want))))
        np.testing.assert_allclose(got, want, rtol=0, atol=tol * scale, err_msg=f"derivative {d}")


# ---- against scipy.interpolate.CubicSpline(bc_type="not-a-knot") ------------------------------------------
@pytest.mark.parametrize("n", [2, 3, 4, 5, 8, 50, 215])
def test_matches_scipy_not_a_knot(n):
    rng = np.random.default_rng(n)
    t = np.cumsum(rng.uniform(0.05, 4.0, n))
    assert_matches_scipy(t, rng.normal(0, 20, (n, 4)))


def test_matches_scipy_on_the_builtin_route():
    r = builtin_route()
    values = np.column_stack((r.x, r.y, r.z, r.yaw_rad))
    assert_matches_scipy(r.t, values)
    assert_matches_scipy(r.t[::7], values[::7])


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 30).flatmap(lambda n: st.tuples(
    st.lists(st.floats(0.01, 10.0), min_size=n, max_size=n),
    st.lists(st.lists(st.floats(-100.0, 100.0), min_size=4, max_size=4), min_size=n, max_size=n),
    st.floats(-1000.0, 1000.0))))
def test_matches_scipy_on_random_valid_knots(knots):
    dt, values, t0 = knots
    t = t0 + np.cumsum(dt)
    if np.any(np.diff(t) <= 1e-6):
        return
    assert_matches_scipy(t, np.array(values), tol=1e-8)


# ---- Matlab semantics ------------------------------------------------------------------------------
def test_one_channel_shape_is_matlab_coefs():
    t, y = np.array([0.0, 1.0, 2.0, 4.0]), np.array([1.0, 3.0, 2.0, 0.0])
    c = not_a_knot_coefficients(t, y)
    assert c.shape == (3, 4)
    np.testing.assert_allclose(c, np.asarray(scipy_reference(t, y).c).T, atol=1e-12)
    assert not_a_knot_coefficients(t, np.column_stack((y, y))).shape == (2, 3, 4)


def test_two_points_give_the_straight_line():
    c = not_a_knot_coefficients([1.0, 3.0], [2.0, 6.0])
    np.testing.assert_allclose(c, [[0.0, 0.0, 2.0, 2.0]])


def test_three_points_give_the_parabola():
    t = np.array([0.0, 1.0, 3.0])
    y = 2.0 - t + 0.5 * t ** 2
    c = not_a_knot_coefficients(t, y)
    np.testing.assert_allclose(c[:, 0], 0.0, atol=1e-14)          # no cubic term
    np.testing.assert_allclose(c[:, 1], 0.5)
    np.testing.assert_allclose(c[:, 2], [-1.0, 0.0], atol=1e-14)  # slope of the parabola at 0 and 1
    np.testing.assert_allclose(c[:, 3], [2.0, 1.5])


@pytest.mark.parametrize("n", [4, 5, 9])
def test_a_cubic_is_reproduced_exactly(n):
    """Not-a-knot reproduces any cubic (the property that defines it)."""
    t = np.sort(np.random.default_rng(n).uniform(-3, 5, n))
    f = lambda s: 0.3 * s ** 3 - s ** 2 + 2 * s - 1           # noqa: E731
    spl = SplineReference.fit(t, f(t), 2 * f(t), -f(t), f(t) / 10)
    tt = np.linspace(-5, 7, 101)                               # also extrapolated
    np.testing.assert_allclose(spl.evaluate(tt)[..., 0], f(tt), atol=1e-9)
    np.testing.assert_allclose(spl.evaluate(tt, 3)[..., 0], 1.8, atol=1e-9)


def test_not_a_knot_has_a_continuous_third_derivative_at_the_second_and_penultimate_knots():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.5, 2, 9))
    c = not_a_knot_coefficients(t, rng.normal(size=9))
    assert c[0, 0] == pytest.approx(c[1, 0], rel=1e-9)
    assert c[-1, 0] == pytest.approx(c[-2, 0], rel=1e-9)
    assert c[2, 0] != pytest.approx(c[3, 0], rel=1e-3)


def test_extrapolates_with_the_end_pieces():
    t = np.array([0.0, 1.0, 2.0, 3.0, 5.0])
    spl = SplineReference.fit(t, t ** 2, t, t, 0 * t)
    c = spl.coefs["x"][-1]
    h = 7.0 - 3.0
    assert spl.position(7.0)[0] == pytest.approx(((c[0] * h + c[1]) * h + c[2]) * h + c[3])
    c = spl.coefs["x"][0]
    assert spl.position(-1.0)[0] == pytest.approx(((c[0] * -1 + c[1]) * -1 + c[2]) * -1 + c[3])


# ---- the reference -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def route():
    return builtin_route()


def test_from_route_interpolates_the_kept_rows(route):
    idx = np.array([0, 10, 20, 50, 100, 150, 200, 214])
    spl = SplineReference.from_route(route, idx)
    assert spl.knot_count == 8 and spl.t_start == route.t[0] and spl.t_end == route.t[-1]
    np.testing.assert_allclose(spl.position(route.t[idx]), route.positions[idx], atol=1e-9)
    np.testing.assert_allclose(spl.heading(route.t[idx]), route.yaw_rad[idx], atol=1e-12)
    full = SplineReference.from_route(route)
    assert full.knot_count == route.n
    assert set(full.coefs) == set(CHANNELS) and full.coefs["x"].shape == (route.n - 1, 4)


def test_evaluation_is_vectorised(route):
    spl = SplineReference.from_route(route)
    assert spl.position(100.0).shape == (3,)
    assert spl.heading(100.0).shape == ()
    tt = np.linspace(0, 300, 35).reshape(5, 7)
    for f in (spl.position, spl.velocity, spl.acceleration):
        out = f(tt)
        assert out.shape == (5, 7, 3)
        np.testing.assert_allclose(out[2, 3], f(tt[2, 3]))
    for f in (spl.heading, spl.heading_deg, spl.yaw_rate, spl.surge_speed):
        assert f(tt).shape == (5, 7)


def test_derivatives_are_the_time_derivatives(route):
    spl = SplineReference.from_route(route)
    tt, eps = np.linspace(1, 300, 50), 1e-5
    np.testing.assert_allclose(spl.velocity(tt), (spl.position(tt + eps) - spl.position(tt - eps)) / (2 * eps),
                               atol=1e-6)
    np.testing.assert_allclose(spl.acceleration(tt),
                               (spl.velocity(tt + eps) - spl.velocity(tt - eps)) / (2 * eps), atol=1e-6)
    np.testing.assert_allclose(spl.yaw_rate(tt), (spl.heading(tt + eps) - spl.heading(tt - eps)) / (2 * eps),
                               atol=1e-6)


def test_heading_deg_wraps_and_surge_follows_eq_18(route):
    spl = SplineReference.from_route(route)
    tt = np.linspace(route.t[0], route.t[-1], 400)
    hd = spl.heading_deg(tt)
    assert np.all((hd >= 0) & (hd < 360))
    np.testing.assert_allclose(np.radians(hd), np.mod(spl.heading(tt), 2 * np.pi), atol=1e-12)
    v, psi = spl.velocity(tt), spl.heading(tt)
    np.testing.assert_allclose(spl.surge_speed(tt), v[:, 0] * np.cos(psi) + v[:, 1] * np.sin(psi))
    # the built-in route's yaw is its course, so surge ~ horizontal speed, 0.3-0.5 m/s
    horizontal = np.hypot(v[:, 0], v[:, 1])
    inner = (tt > 5) & (tt < tt[-1] - 5)
    assert np.median(np.abs(spl.surge_speed(tt) - horizontal)[inner]) < 0.01
    assert 0.25 < np.min(spl.surge_speed(tt)[inner]) and np.max(spl.surge_speed(tt)) < 0.55


def test_surge_along_a_straight_leg():
    t = np.arange(5.0)
    spl = SplineReference.fit(t, 0.5 * t, 0 * t, 0 * t + 3, 0 * t)           # north at 0.5 m/s
    assert spl.surge_speed(2.2) == pytest.approx(0.5)
    spl = SplineReference.fit(t, 0 * t, 0.4 * t, 0 * t + 3, 0 * t + np.pi)   # heading south, moving east
    assert spl.surge_speed(2.2) == pytest.approx(0.0, abs=1e-12)


def test_evaluate_rejects_a_bad_derivative_order(route):
    with pytest.raises(ValueError, match="derivative"):
        SplineReference.from_route(route).evaluate(1.0, 4)


# ---- pp form ----------------------------------------------------------------------------------------------
def test_pp_round_trips_through_json(route):
    spl = SplineReference.from_route(route, np.arange(0, route.n, 3).tolist() + [route.n - 1])
    pp = json.loads(json.dumps(spl.to_pp()))
    assert pp["form"] == "pp" and pp["order"] == 4 and len(pp["breaks"]) == spl.knot_count
    assert set(pp["coefs"]) == set(CHANNELS) and len(pp["coefs"]["yaw"]) == spl.knot_count - 1
    back = SplineReference.from_pp(pp)
    np.testing.assert_array_equal(back.breaks, spl.breaks)
    for ch in CHANNELS:
        np.testing.assert_array_equal(back.coefs[ch], spl.coefs[ch])
    tt = np.linspace(0, 310, 77)
    np.testing.assert_array_equal(back.evaluate(tt), spl.evaluate(tt))


def _pp():
    return SplineReference.fit([0.0, 1.0, 2.0, 3.0], [0, 1, 0, 1], [0, 0, 1, 1], [2, 2, 2, 2], [0, 0.1, 0.2, 0.3]
                               ).to_pp()


def _edit(path, value):
    pp = _pp()
    target = pp
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return pp


@pytest.mark.parametrize("pp, field, words", [
    ([1, 2], None, "must be an object"),
    (_edit(("extra",), 1), "extra", "unknown key"),
    (_edit(("breaks",), KeyError), "breaks", "required key is missing"),
    (_edit(("form",), "mkpp"), "form", "must be 'pp'"),
    (_edit(("order",), 3), "order", "must be 4"),
    (_edit(("order",), True), "order", "must be 4"),
    (_edit(("breaks",), [0.0]), "breaks", "at least 2"),
    (_edit(("breaks",), [0.0, 2.0, 1.0, 3.0]), "breaks", "strictly increase"),
    (_edit(("breaks",), [0.0, 1.0, float("nan"), 3.0]), "breaks", "finite"),
    (_edit(("breaks",), "0,1,2,3"), "breaks", "array of numbers"),
    (_edit(("breaks",), [[0.0, 1.0], [2.0, 3.0]]), "breaks", "must be 1-D"),
    (_edit(("coefs",), [1, 2]), "coefs", "must map exactly"),
    (_edit(("coefs", "yaw"), KeyError), "coefs", "must map exactly"),
    (_edit(("coefs", "x"), [[1, 2, 3, 4]] * 2), "coefs.x", "must be (3, 4)"),
    (_edit(("coefs", "y"), [[1, 2, 3]] * 3), "coefs.y", "must be (3, 4)"),
    (_edit(("coefs", "z"), [[1, 2, 3, 4], [1, 2], [1, 2, 3, 4]]), "coefs.z", "rectangular"),
    (_edit(("coefs", "z"), [[1, 2, 3, float("inf")]] * 3), "coefs.z", "finite"),
    (_edit(("coefs", "x"), [[1, 2, 3, "a"]] * 3), "coefs.x", "array of numbers"),
    (_edit(("coefs", "x"), [[1, 2, 3, True]] * 3), "coefs.x", "array of numbers"),
    (_edit(("coefs", "x"), None), "coefs.x", "must be 2-D"),
])
def test_from_pp_rejects_bad_input(pp, field, words):
    with pytest.raises(InputError) as e:
        SplineReference.from_pp(pp, source="ref.json")
    assert e.value.field == field and words in e.value.rule and "\n" not in str(e.value)


# ---- fit / from_route errors --------------------------------------------------------------------------
@pytest.mark.parametrize("t, x, field, words", [
    ([0.0], [1.0], "t", "at least 2"),
    ([0.0, 1.0, 1.0], [1.0, 2.0, 3.0], "t", "strictly increase"),
    ([0.0, 2.0, 1.0], [1.0, 2.0, 3.0], "t", "strictly increase"),
    ([0.0, np.nan, 1.0], [1.0, 2.0, 3.0], "t", "finite"),
    ([0.0, 1.0, 2.0], [1.0, np.inf, 3.0], "x", "finite"),
    ([0.0, 1.0, 2.0], [1.0, 2.0], "x", "has 2 values"),
])
def test_fit_rejects_bad_knots(t, x, field, words):
    n = len(t)
    with pytest.raises(InputError) as e:
        SplineReference.fit(t, x, [0.0] * n, [1.0] * n, [0.0] * n)
    assert e.value.field == field and words in e.value.rule


def test_fit_refuses_knots_whose_spline_overflows():
    for t in ([0, 1e-300, 2e-300, 3e-300], [0, 1e200, 2e200, 3e200]):
        with pytest.raises(InputError, match="knot spacing too small or too large"):
            SplineReference.fit(t, [0, 1, 0, 1], [0] * 4, [1] * 4, [0] * 4)


@pytest.mark.parametrize("indices, words", [
    ([0], "at least 2"), ([0, 5, 5, 9], "strictly increase"), ([3, 1, 9], "strictly increase"),
    ([-1, 4, 9], "strictly increase within 0..9"), ([0, 4, 10], "within 0..9"),
    ([0.0, 4.0, 9.0], "integer"), ([[0, 9]], "integer"),
])
def test_from_route_rejects_bad_indices(indices, words):
    n = 10
    r = route_from_arrays(np.arange(n), np.arange(n), np.zeros(n), np.ones(n), np.zeros(n), source="r.csv")
    with pytest.raises(InputError) as e:
        SplineReference.from_route(r, indices)
    assert e.value.field == "indices" and words in e.value.rule and e.value.source == "r.csv"


@settings(max_examples=100, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.sampled_from(
                        ["form", "order", "breaks", "coefs", "x", "y", "z", "yaw", "q"]), c, max_size=5),
                    max_leaves=30))
def test_from_pp_never_raises_anything_but_input_error(junk):
    try:
        SplineReference.from_pp(junk)
    except InputError as e:
        assert str(e).isprintable()
