"""ParameterStore: definition rules, validated set with reasons, index order, change callbacks, .parm files."""

from __future__ import annotations

import math

import pytest

from protocols.errors import InputError
from sitl.autopilot import AUTOPILOT_PARAMS, define_autopilot_params
from sitl.params import PARAM_NAME_MAX, ParamDef, ParameterStore


def store() -> ParameterStore:
    return define_autopilot_params(ParameterStore())


def test_every_autopilot_param_is_well_formed_and_ardusub_names_are_kept():
    s = store()
    assert len(s) == len(AUTOPILOT_PARAMS) and len(set(s.names())) == len(s)
    for d in AUTOPILOT_PARAMS:
        assert len(d.name) <= PARAM_NAME_MAX and d.description
        assert s.get(d.name) == d.default
    for name in ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_LEAK_ENABLE", "FS_CRASH_CHECK", "WPNAV_SPEED",
                 "WPNAV_RADIUS", "SURFACE_DEPTH", "SYSID_MYGCS", "ARMING_CHECK"):
        assert name in s
    assert s.get("FS_GCS_TIMEOUT") == 5.0 and s.get("GUID_TIMEOUT") == 3.0 and s.get("GUID_ATT_TMO") == 1.0


def test_index_order_and_lookup():
    s = store()
    names = s.names()
    for i in (0, 5, len(s) - 1):
        name, value = s.by_index(i)
        assert name == names[i] and s.index_of(name) == i and value == s.get(name)
    with pytest.raises(InputError, match="no parameter with index"):
        s.by_index(len(s))
    assert "hdg_kp" in s and "NOPE" not in s and 3 not in s
    assert s.get("hdg_kp") == s.get("HDG_KP")                  # case-insensitive like ArduPilot tools


def test_define_is_public_and_keeps_order_for_other_subsystems():
    s = store()
    n = len(s)
    s.define(ParamDef("SIM_LINK_LOSS", 0.0, 0.0, 100.0, "Link loss percent"))
    assert s.names()[-1] == "SIM_LINK_LOSS" and s.index_of("SIM_LINK_LOSS") == n
    s.define(ParamDef("SIM_LINK_LOSS", 0.0, 0.0, 100.0, "Link loss percent"))      # identical: no-op
    with pytest.raises(ValueError, match="already defined"):
        s.define(ParamDef("SIM_LINK_LOSS", 1.0, 0.0, 100.0))
    for bad in (dict(name="TOO_LONG_NAME_XXXX"), dict(name="lower"), dict(default=200.0), dict(max=math.inf)):
        kw = dict(name="GOOD", default=1.0, min=0.0, max=10.0) | bad
        with pytest.raises(ValueError):
            ParamDef(**kw)
    with pytest.raises(ValueError, match="integer"):
        ParamDef("INTP", 0.5, 0.0, 1.0, integer=True)


@pytest.mark.parametrize("name, value, words", [
    ("NOT_A_PARAM", 1.0, "unknown parameter"),
    ("HDG_KP", math.nan, "not finite"),
    ("HDG_KP", math.inf, "not finite"),
    ("HDG_KP", "abc", "not a number"),
    ("HDG_KP", -1.0, "outside range"),
    ("FS_GCS_ENABLE", 9, "outside range"),
    ("FS_GCS_ENABLE", 1.5, "must be an integer"),
])
def test_set_rejects_with_a_reason(name, value, words):
    s = store()
    before = dict(s.values())
    with pytest.raises(InputError) as e:
        s.set(name, value)
    assert words in str(e.value) and e.value.source == "param" and "\n" not in str(e.value)
    assert s.values() == before


def test_set_stores_validated_values_and_notifies():
    s = store()
    seen = []
    s.on_change(lambda n, v: seen.append((n, v)))
    assert s.set("hdg_kp", "2.5") == 2.5 and s.get("HDG_KP") == 2.5
    assert s.set("FS_GCS_ENABLE", 3.0) == 3.0
    assert seen == [("HDG_KP", 2.5), ("FS_GCS_ENABLE", 3.0)]


def test_parm_round_trip(tmp_path):
    a = store()
    a.set("HDG_KP", 2.718281828459045)
    a.set("FS_GCS_ENABLE", 4)
    a.set("LOS_LOOKAHEAD", 12.5)
    path = tmp_path / "sitl.parm"
    a.save(path)
    text = path.read_text()
    assert "FS_GCS_ENABLE,4\n" in text and text.startswith("#")
    b = store()
    assert b.load(path) == []
    assert b.values() == a.values()


def test_parm_load_accepts_mavproxy_spacing_comments_and_warns_on_unknown_names(tmp_path):
    path = tmp_path / "mixed.parm"
    path.write_text("# saved by MAVProxy\n\nHDG_KP     2.0\nFS_GCS_ENABLE,1  # warn\nCOMPASS_USE,1\n")
    s = store()
    warnings = s.load(path)
    assert s.get("HDG_KP") == 2.0 and s.get("FS_GCS_ENABLE") == 1.0
    assert len(warnings) == 1 and "COMPASS_USE" in warnings[0] and ":5:" in warnings[0]


@pytest.mark.parametrize("line, words", [
    ("HDG_KP", "expected 'NAME,VALUE'"),
    ("HDG_KP,1,2", "expected 'NAME,VALUE'"),
    ("HDG_KP,fast", "not a number"),
    ("HDG_KP,-3", "outside range"),
    ("9LIVES,1", "not a parameter name"),
    ("FS_GCS_ENABLE,2.5", "must be an integer"),
])
def test_bad_parm_lines_are_one_line_errors_with_the_line_number(tmp_path, line, words):
    path = tmp_path / "bad.parm"
    path.write_text(f"# header\nHDG_KP,2.0\n{line}\n")
    s = store()
    before = dict(s.values())
    with pytest.raises(InputError) as e:
        s.load(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}:3") and words in msg and "\n" not in msg
    assert s.values() == before                                # atomic: nothing applied


def test_unreadable_parm_file(tmp_path):
    with pytest.raises(InputError, match="cannot read parameter file"):
        store().load(tmp_path / "missing.parm")
    binary = tmp_path / "binary.parm"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="not UTF-8"):
        store().load(binary)
