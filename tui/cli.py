"""ventnav-tui entry point.

The live view subscribes to the companion's zenoh telemetry and the replay reads its MCAP flight log;
neither exists yet, so this entry point says so plainly instead of pretending.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ventnav-tui", description="ventnav terminal UI")
    parser.add_argument("--replay", metavar="LOG.mcap", help="replay an MCAP flight log")
    parser.parse_args(argv)
    print(
        "ventnav-tui: the live view needs the companion's zenoh telemetry, which is not built yet",
        file=sys.stderr,
    )
    return 2
