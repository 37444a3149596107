"""Record the SITL's inbound MAVLink bytes with the physics step they were applied at, and replay them.

``--record-inputs FILE`` writes one line per chunk of received bytes::

    # ventnav-sitl inputs v1
    STEP LINK_ID LINK_NAME HEX

``--replay-inputs FILE`` feeds the same bytes to the same link ids before the same steps. Because the
server applies inbound messages only at step boundaries and everything else depends on SITL time and the
seed, a replay with the same scenario, vehicle, seed and parameters reproduces the recorded run exactly
(vehicle trajectory and every byte sent), at any ``--speed``, without the original clients.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from protocols.errors import InputError

HEADER = "# ventnav-sitl inputs v1"
_LINE = re.compile(r"^(\d+) (\d+) (\S+)(?: ([0-9a-f]*))?$")


@dataclass(frozen=True)
class RecordedInput:
    step: int
    link_id: int
    link_name: str
    data: bytes


def format_input(step: int, link_id: int, link_name: str, data: bytes) -> str:
    return f"{step} {link_id} {link_name.replace(' ', '_')} {bytes(data).hex()}\n"


def parse_inputs(text: str, source: str) -> list[RecordedInput]:
    """Parse a recording; InputError names the line and the rule broken."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != HEADER:
        raise InputError(source, 1, None, f"first line must be '{HEADER}'")
    out: list[RecordedInput] = []
    last_step = 0
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.startswith("#"):
            continue
        m = _LINE.match(line.strip())
        hex_data = (m.group(4) or "") if m is not None else ""
        if m is None or len(hex_data) % 2:
            raise InputError(source, number, None, "expected 'STEP LINK_ID LINK_NAME HEX' (hex of even length)")
        step = int(m.group(1))
        if step < last_step:
            raise InputError(source, number, "STEP", f"steps must not decrease ({step} after {last_step})")
        last_step = step
        out.append(RecordedInput(step, int(m.group(2)), m.group(3), bytes.fromhex(hex_data)))
    return out
