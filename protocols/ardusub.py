"""ArduSub identity and flight-mode numbers (ArduSub's ``mode.h`` / MAVLink ``SUB_MODE``).

Both the SITL and the companion use this table, so a real ArduSub and the SITL agree on every number.
"""

from __future__ import annotations

from enum import IntEnum

MAV_TYPE_SUBMARINE = 12
MAV_AUTOPILOT_ARDUPILOTMEGA = 3

# base_mode flags (MAV_MODE_FLAG)
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128


class SubMode(IntEnum):
    """ArduSub custom_mode numbers."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    CIRCLE = 7
    SURFACE = 9
    POSHOLD = 16
    MANUAL = 19
    MOTOR_DETECT = 20
    SURFTRAK = 21


def mode_name(custom_mode: int) -> str:
    try:
        return SubMode(custom_mode).name
    except ValueError:
        return f"MODE({custom_mode})"


def parse_mode(name_or_number: str | int) -> SubMode:
    """Resolve 'GUIDED', 'guided' or 4 to SubMode.GUIDED; raise ValueError with the known names."""
    if isinstance(name_or_number, int) or str(name_or_number).isdigit():
        return SubMode(int(name_or_number))
    try:
        return SubMode[str(name_or_number).strip().upper()]
    except KeyError:
        known = ", ".join(m.name for m in SubMode)
        raise ValueError(f"unknown ArduSub mode {name_or_number!r}; known: {known}") from None
