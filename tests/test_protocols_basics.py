import pytest

from protocols.ardusub import SubMode, mode_name, parse_mode
from protocols.errors import InputError


def test_ardusub_mode_numbers_match_design():
    assert (SubMode.STABILIZE, SubMode.ALT_HOLD, SubMode.AUTO, SubMode.GUIDED) == (0, 2, 3, 4)
    assert (SubMode.SURFACE, SubMode.POSHOLD, SubMode.MANUAL) == (9, 16, 19)


def test_parse_mode_accepts_names_and_numbers():
    assert parse_mode("guided") is SubMode.GUIDED
    assert parse_mode(19) is SubMode.MANUAL
    assert parse_mode("2") is SubMode.ALT_HOLD
    assert mode_name(99) == "MODE(99)"
    with pytest.raises(ValueError, match="unknown ArduSub mode"):
        parse_mode("FLY")


def test_input_error_is_one_line_naming_file_line_field_rule():
    e = InputError("route.csv", 7, "t", "t must increase (previous 3.0, here 2.5)")
    assert str(e) == "route.csv:7: field 't': t must increase (previous 3.0, here 2.5)"
    assert "\n" not in str(e)


def test_input_error_can_be_raised_through_a_context_manager():
    import contextlib

    @contextlib.contextmanager
    def reading():
        yield

    with pytest.raises(InputError) as info:
        with reading():
            raise InputError("mission.toml", None, "limits.max_depth_m", "must be > 0")
    assert info.value.field == "limits.max_depth_m"
    assert str(info.value) == "mission.toml: field 'limits.max_depth_m': must be > 0"
