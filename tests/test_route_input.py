"""Route CSV input: one test per rule, file-level errors, round trips, hypothesis on valid/invalid routes."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.routes import builtin_route, load_route, read_text_file
from protocols.errors import InputError
from protocols.route import (HEADER, MAX_ROUTE_BYTES, MAX_ROUTE_ROWS, Route, parse_route_csv,
                             route_from_arrays)

GOOD = "t,x,y,z,yaw\n0,0,0,1,10\n1,1,0,1.5,20\n2.5,2,1,2,30\n4,3,2,2,40\n"


def error_of(text: str, **kw) -> InputError:
    with pytest.raises(InputError) as e:
        parse_route_csv(text, "r.csv", **kw)
    assert str(e.value).isprintable()
    return e.value


# ---- the good path ----------------------------------------------------------------------------------------
def test_parses_a_good_route():
    r = parse_route_csv(GOOD, "r.csv")
    assert r.n == len(r) == 4 and r.source == "r.csv"
    np.testing.assert_array_equal(r.t, [0, 1, 2.5, 4])
    assert r.positions.shape == (4, 3)
    np.testing.assert_array_equal(r.positions[2], [2, 1, 2])
    np.testing.assert_allclose(r.yaw_rad, np.radians([10, 20, 30, 40]))
    assert r.duration == 4.0
    assert r.t.dtype == np.float64 and not r.t.flags.writeable


def test_to_csv_round_trips_exactly():
    r = parse_route_csv("t,x,y,z,yaw\n0,0.1,0.2,0.3,359\n0.1,1e-3,-2.5,7,1\n0.3,3,3,3,3\n1,4,4,4,4\n")
    back = parse_route_csv(r.to_csv())
    for name in ("t", "x", "y", "z", "yaw_deg"):
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name))
    assert r.to_csv().splitlines()[0] == HEADER


def test_builtin_route_round_trips():
    r = builtin_route()
    assert r.n == 215
    np.testing.assert_array_equal(parse_route_csv(r.to_csv()).positions, r.positions)


# ---- header rule: exactly t,x,y,z,yaw in this order -----------------------------------------------------
@pytest.mark.parametrize("header, field, words", [
    ("t,x,y,z", "yaw", "missing column"),
    ("t,x,y,z,yaw,speed", "speed", "unknown column"),
    ("t,x,y,z,heading", "heading", "unknown column"),
    ("t,x,y,z,yaw,yaw", "yaw", "repeated column"),
    ("t,y,x,z,yaw", None, "columns out of order"),
    ("time,x,y,z,yaw", "time", "unknown column"),
])
def test_header_must_be_exactly_the_five_columns_in_order(header, field, words):
    e = error_of(GOOD.replace("t,x,y,z,yaw", header, 1))
    assert e.line == 1 and e.field == field and words in e.rule


def test_control_characters_in_a_column_name_are_escaped():
    e = error_of("t,x,y,z,y\x1bw\n0,0,0,1,0\n")
    assert e.field == "y\\x1bw" and str(e).isprintable()


def test_bare_cr_line_breaks_are_refused():
    e = error_of("t,x,y,z,yaw\r0,0,0,1,0\r1,1,0,1,0\r2,2,0,1,0\r3,3,0,1,0\r")
    assert e.line == 1 and "bare CR" in e.rule


def test_header_spaces_are_ignored():
    assert parse_route_csv(GOOD.replace("t,x,y,z,yaw", " t , x ,y,z , yaw")).n == 4


# ---- row rules -----------------------------------------------------------------------------------------
def test_row_with_a_missing_field():
    e = error_of(GOOD.replace("1,1,0,1.5,20", "1,1,0,1.5"))
    assert (e.line, e.field) == (3, "yaw") and "missing value" in e.rule
    assert str(e) == "r.csv:3: field 'yaw': missing value: row has 4 fields, expected 5 (t,x,y,z,yaw)"


def test_row_with_an_extra_field():
    e = error_of(GOOD.replace("1,1,0,1.5,20", "1,1,0,1.5,20,9"))
    assert e.line == 3 and "extra values" in e.rule


@pytest.mark.parametrize("bad", ["abc", "", "1.2.3", "0x10", "1,5", "1_000", "\u0663", "--1"])
def test_text_where_a_number_belongs(bad):
    row = f"2.5,2,{bad},2,30"
    e = error_of(GOOD.replace("2.5,2,1,2,30", row))
    assert e.line == 4
    if bad == "1,5":
        assert "extra values" in e.rule
    else:
        assert e.field == "y" and "is not a number" in e.rule


@pytest.mark.parametrize("bad", ["nan", "NaN", "inf", "-inf", "Infinity", "1e999"])
def test_nan_and_inf_are_refused(bad):
    e = error_of(GOOD.replace("2.5,2,1,2,30", f"2.5,2,1,{bad},30"))
    assert (e.line, e.field) == (4, "z") and "not a finite number" in e.rule


def test_decreasing_t():
    e = error_of(GOOD.replace("2.5,2,1,2,30", "0.5,2,1,2,30"))
    assert str(e) == "r.csv:4: field 't': t must increase (previous 1.0, here 0.5)"


def test_duplicate_t():
    e = error_of(GOOD.replace("2.5,2,1,2,30", "1,2,1,2,30"))
    assert (e.line, e.field) == (4, "t") and "duplicate t 1.0 (same as line 3)" in e.rule


def test_fewer_than_four_points():
    e = error_of("t,x,y,z,yaw\n0,0,0,1,0\n1,1,0,1,0\n2,2,0,1,0\n")
    assert e.line is None and "3 points, at least 4" in e.rule


@pytest.mark.parametrize("row, field", [("2.5,2,1,-0.5,30", "z"), ("2.5,2,1,12000,30", "z"),
                                        ("2.5,2e6,1,2,30", "x"), ("2.5,2,-3e6,2,30", "y")])
def test_positions_out_of_range(row, field):
    e = error_of(GOOD.replace("2.5,2,1,2,30", row))
    assert (e.line, e.field) == (4, field) and "outside" in e.rule


def test_t_steps_under_a_microsecond_are_refused():
    e = error_of("t,x,y,z,yaw\n0,0,0,1,0\n1,0,0,1,0\n1.0000000001,1,0,1,0\n2,0,0,1,0\n")
    assert (e.line, e.field) == (4, "t") and "less than 1e-06 s" in str(e)
    with pytest.raises(InputError, match="row 2: t steps by 1e-300 s"):
        route_from_arrays([0, 1e-300, 2e-300, 3e-300], [0, 1, 0, 1], [0] * 4, [1] * 4, [0] * 4)


def test_absurd_times_are_refused():
    e = error_of("t,x,y,z,yaw\n0,0,0,1,0\n1,0,0,1,0\n2,0,0,1,0\n3e9,0,0,1,0\n")
    assert (e.line, e.field) == (5, "t") and "outside [-1e+09, 1e+09] s" in str(e)


def test_absurd_yaw_is_refused():
    e = error_of("t,x,y,z,yaw\n0,0,0,1,0\n1,0,0,1,0\n2,0,0,1,0\n3,0,0,1,1e308\n")
    assert (e.line, e.field) == (5, "yaw") and "outside [-1e+06, 1e+06] deg" in str(e)


def test_a_long_bad_value_is_quoted_cut_short():
    e = error_of("t,x,y,z,yaw\n0,0,0,1," + "a" * 100_000 + "\n")
    assert (e.line, e.field) == (2, "yaw") and len(str(e)) < 120 and "aaa...' is not a number" in str(e)


def test_yaw_wraps_are_unwrapped():
    r = parse_route_csv("t,x,y,z,yaw\n0,0,0,1,350\n1,0,0,1,10\n2,0,0,1,100\n3,0,0,1,-100\n4,0,0,1,179\n")
    np.testing.assert_allclose(r.yaw_deg, [350, 370, 460, 620, 539])
    # exactly 180 deg is not a wrap; already unwrapped yaw is kept
    r = parse_route_csv("t,x,y,z,yaw\n0,0,0,1,0\n1,0,0,1,180\n2,0,0,1,350\n3,0,0,1,520\n4,0,0,1,690\n")
    np.testing.assert_allclose(r.yaw_deg, [0, 180, 350, 520, 690])


# ---- sizes ---------------------------------------------------------------------------------------------
def test_too_many_rows():
    rows = "".join(f"{i},0,0,1,0\n" for i in range(11))
    e = error_of("t,x,y,z,yaw\n" + rows, max_rows=10)
    assert e.line == 12 and "more than 10" in e.rule
    assert MAX_ROUTE_ROWS == 100_000


def test_default_row_limit_is_100000():
    rows = "\n".join(f"{i},0,0,1,0" for i in range(MAX_ROUTE_ROWS + 1))
    e = error_of("t,x,y,z,yaw\n" + rows)
    assert e.line == MAX_ROUTE_ROWS + 2 and "more than 100000" in e.rule


def test_text_over_the_byte_limit_is_refused():
    e = error_of(GOOD + "#" * MAX_ROUTE_BYTES)
    assert "byte limit" in e.rule


def test_file_over_the_byte_limit_is_refused_before_reading(tmp_path, monkeypatch):
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(MAX_ROUTE_BYTES + 1)          # sparse: cheap to make
    import builtins
    opened = []
    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda p, *a, **k: opened.append(p) or real_open(p, *a, **k))
    with pytest.raises(InputError, match="larger than the .* byte limit"):
        load_route(big)
    assert str(big) not in map(str, opened)


@pytest.mark.parametrize("text", ["", "\n\n  \n", "\ufeff", "\ufeff\n"])
def test_empty_file(text):
    assert "file is empty" in error_of(text).rule


def test_comments_only_means_no_header():
    assert "no header" in error_of("# just a comment\n\n# another\n").rule


def test_header_without_rows():
    e = error_of("t,x,y,z,yaw\n\n")
    assert e.line == 2 and "no data rows" in e.rule


# ---- tolerated -------------------------------------------------------------------------------------------
def test_blank_lines_comments_bom_and_crlf_are_fine():
    text = "\ufeff# survey 3\r\nt,x,y,z,yaw\r\n0,0,0,1,10\r\n\r\n# mid comment\r\n1,1,0,1.5,20\r\n" \
           "2.5,2,1,2,30\r\n  4 , 3 , 2 , 2 , 40 \r\n\r\n\r\n"
    r = parse_route_csv(text)
    np.testing.assert_array_equal(r.t, [0, 1, 2.5, 4])


def test_line_numbers_count_comment_and_blank_lines():
    e = error_of("# c\n\nt,x,y,z,yaw\n0,0,0,1,0\n\n# c\n1,zz,0,1,0\n")
    assert e.line == 7


# ---- arrays use the same rules ------------------------------------------------------------------------------
def test_route_from_arrays_validates_like_csv():
    r = route_from_arrays([0, 1, 2, 3], [0, 1, 2, 3], [0, 0, 0, 0], [1, 1, 1, 1], [350, 10, 20, 30])
    np.testing.assert_allclose(r.yaw_deg, [350, 370, 380, 390])
    with pytest.raises(InputError, match="row 3: t must increase"):
        route_from_arrays([0, 1, 0.5, 3], [0] * 4, [0] * 4, [1] * 4, [0] * 4)
    with pytest.raises(InputError, match="row 3: duplicate t 1.0 \\(same as row 2\\)"):
        route_from_arrays([0, 1, 1, 3], [0] * 4, [0] * 4, [1] * 4, [0] * 4)
    with pytest.raises(InputError, match="field 'x': row 2: nan is not a finite"):
        route_from_arrays([0, 1, 2, 3], [0, np.nan, 0, 0], [0] * 4, [1] * 4, [0] * 4)
    with pytest.raises(InputError, match="field 'z': has 3 values but t has 4"):
        route_from_arrays([0, 1, 2, 3], [0] * 4, [0] * 4, [1] * 3, [0] * 4)
    with pytest.raises(InputError, match="one-dimensional"):
        route_from_arrays(np.zeros((4, 2)), [0] * 4, [0] * 4, [1] * 4, [0] * 4)
    with pytest.raises(InputError, match="array of numbers"):
        route_from_arrays(["a", "b", "c", "d"], [0] * 4, [0] * 4, [1] * 4, [0] * 4)
    with pytest.raises(InputError, match="2 points"):
        route_from_arrays([0, 1], [0] * 2, [0] * 2, [1] * 2, [0] * 2)
    n = MAX_ROUTE_ROWS + 1
    with pytest.raises(InputError, match="too many rows: 100001 > 100000"):
        route_from_arrays(np.arange(n), np.zeros(n), np.zeros(n), np.ones(n), np.zeros(n))
    with pytest.raises(InputError, match="field 'z': row 2: -1.0 is outside"):
        route_from_arrays([0, 1, 2, 3], [0] * 4, [0] * 4, [1, -1, 1, 1], [0] * 4)


def test_route_arrays_are_read_only():
    r = parse_route_csv(GOOD)
    with pytest.raises(ValueError):
        r.x[0] = 5.0


def test_route_subset():
    r = parse_route_csv(GOOD + "5,4,3,2,50\n")
    s = r.subset([0, 2, 3, 4])
    np.testing.assert_array_equal(s.t, [0, 2.5, 4, 5])


# ---- files -------------------------------------------------------------------------------------------------
def test_load_route_file_and_builtin_name(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text(GOOD)
    assert load_route(p).n == 4 and load_route(p).source == str(p)
    assert load_route("builtin").n == 215 and load_route("builtin:hydrothermal").n == 215


def test_unknown_builtin_route_name():
    with pytest.raises(InputError, match="builtin:atlantis: unknown built-in route"):
        load_route("builtin:atlantis")


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_route(tmp_path / "nope.csv")


def test_a_file_name_with_a_line_break_stays_on_one_line(tmp_path):
    p = tmp_path / "two\nlines.csv"
    p.write_text("t,x,y,z,yaw\n0,0,0,1,0\n")
    e = pytest.raises(InputError, load_route, p).value
    assert str(e).isprintable() and "two\\nlines.csv: route has 1 points" in str(e)
    e = pytest.raises(InputError, load_route, tmp_path / "gone\n.csv").value
    assert str(e).isprintable() and "file not found" in str(e)


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        load_route(tmp_path)


def test_unreadable_file(tmp_path, monkeypatch):
    p = tmp_path / "r.csv"
    p.write_text(GOOD)
    import builtins

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(builtins, "open", denied)       # chmod 0 does not stop root
    with pytest.raises(InputError, match="cannot read file: Permission denied"):
        load_route(p)


def test_not_utf8(tmp_path):
    p = tmp_path / "r.csv"
    p.write_bytes(b"t,x,y,z,yaw\n0,0,0,1,0\n1,\xff,0,1,0\n")
    e = pytest.raises(InputError, load_route, p).value
    assert e.line == 3 and "not UTF-8" in e.rule


def test_read_text_file_refuses_a_growing_special_file():
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    with pytest.raises(InputError, match="byte limit"):
        read_text_file("/dev/zero", 1000)


def test_bad_route_file_gives_one_line_and_nonzero_exit_not_a_traceback(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("t,x,y,z,yaw\n0,0,0,1,0\n1,nan,0,1,0\n")
    code = ("import sys\nfrom companion.routes import load_route\nfrom protocols.errors import InputError\n"
            "try:\n    load_route(sys.argv[1])\nexcept InputError as e:\n"
            "    print(e, file=sys.stderr); sys.exit(2)\n")
    out = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == f"{p}:3: field 'x': 'nan' is not a finite number (NaN/inf not allowed)"


# ---- properties ------------------------------------------------------------------------------------------
finite = st.floats(-1e5, 1e5, allow_nan=False, allow_infinity=False)


@st.composite
def valid_routes(draw):
    n = draw(st.integers(4, 40))
    dt = draw(st.lists(st.floats(1e-3, 100.0), min_size=n - 1, max_size=n - 1))
    t0 = draw(st.floats(-1e4, 1e4))
    t = t0 + np.concatenate(([0.0], np.cumsum(dt)))
    cols = [draw(st.lists(finite, min_size=n, max_size=n)) for _ in range(2)]
    z = draw(st.lists(st.floats(0.0, 10_000.0), min_size=n, max_size=n))
    yaw = draw(st.lists(st.floats(-720.0, 720.0), min_size=n, max_size=n))
    return t, np.array(cols[0]), np.array(cols[1]), np.array(z), np.array(yaw)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(valid_routes())
def test_valid_routes_parse_and_round_trip(arrays):
    t, x, y, z, yaw = arrays
    if np.any(np.diff(t) <= 0):          # float addition can collapse tiny steps at large t0
        return
    r = route_from_arrays(t, x, y, z, yaw)
    back = parse_route_csv(r.to_csv())
    for name in ("t", "x", "y", "z", "yaw_deg"):
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name))
    assert np.all(np.abs(np.diff(r.yaw_deg)) <= 180.0 + 1e-9)
    # unwrapping only adds whole turns
    turns = (r.yaw_deg - yaw) / 360.0
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)


def _mutations():
    cell = st.sampled_from(["nan", "inf", "x", "", "1e999", "--1", "1,2", "\x00", "٣", "0x1"])
    return st.one_of(
        st.tuples(st.just("cell"), st.integers(0, 6), st.integers(0, 4), cell),
        st.tuples(st.just("drop_row"), st.integers(0, 6), st.just(0), st.just("")),
        st.tuples(st.just("swap_t"), st.integers(1, 5), st.just(0), st.just("")),
        st.tuples(st.just("header"), st.integers(0, 4), st.just(0), st.sampled_from(["", "q", "T", "X", "tt"])),
        st.tuples(st.just("truncate"), st.integers(0, 3), st.just(0), st.just("")),
    )


@settings(max_examples=150, deadline=None)
@given(_mutations(), st.text(max_size=30))
def test_invalid_routes_always_raise_a_one_line_input_error(mutation, noise):
    kind, i, j, value = mutation
    rows = [[str(k), "0", "0", "1", str(10 * k)] for k in range(7)]
    header = ["t", "x", "y", "z", "yaw"]
    if kind == "cell":
        rows[i][j] = value
    elif kind == "drop_row":
        rows = rows[:3]
    elif kind == "swap_t":
        rows[i][0], rows[i + 1][0] = rows[i + 1][0], rows[i][0]
    elif kind == "header":
        header[i] = value
    elif kind == "truncate":
        rows = rows[:i]
    text = ",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + "\n"
    with pytest.raises(InputError) as e:
        parse_route_csv(text, "fuzz.csv")
    assert "\n" not in str(e.value) and str(e.value).startswith("fuzz.csv")
    # arbitrary text appended anywhere never escapes as another exception type
    try:
        parse_route_csv(text[: len(text) // 2] + noise + text[len(text) // 2:], "fuzz.csv")
    except InputError as err:
        assert str(err).isprintable()


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_arbitrary_text_never_raises_anything_but_input_error(text):
    try:
        r = parse_route_csv(text, "any.csv")
    except InputError as e:
        assert str(e).isprintable()
    else:
        assert isinstance(r, Route) and r.n >= 4 and all(map(math.isfinite, r.t))
