"""Route files: read them safely and hand the text to the one validation path in `protocols.route`.

File problems (missing, a directory, unreadable, larger than `MAX_ROUTE_BYTES`, not UTF-8) become
`protocols.errors.InputError` like every other input mistake. ``builtin`` / ``builtin:hydrothermal`` name the
shipped route. A mission TOML's ``route`` is relative to the TOML file's directory.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

from companion.builtin import load_builtin_route
from protocols.errors import InputError
from protocols.mission_config import MissionConfig, parse_mission_toml
from protocols.route import BUILTIN_ROUTE_NAMES, MAX_ROUTE_BYTES, MAX_ROUTE_ROWS, Route, parse_route_csv, printable
from protocols.site import MISSION_FILE, builtin_mission_text

log = logging.getLogger(__name__)

MAX_MISSION_BYTES = 1024 * 1024
MAX_SHOWN_PATH_CHARS = 300


def shown_path(path: str | os.PathLike) -> str:
    """A path as error messages show it: control characters (a newline in a file name) escaped."""
    return printable(os.fspath(path), MAX_SHOWN_PATH_CHARS)


def read_text_file(path: str | os.PathLike, max_bytes: int) -> str:
    """The UTF-8 text of a file no larger than ``max_bytes`` (checked before reading), or InputError."""
    source = shown_path(path)
    try:
        size = os.stat(path).st_size
    except FileNotFoundError:
        raise InputError(source, None, None, "file not found") from None
    except OSError as e:
        raise InputError(source, None, None, f"cannot access file: {e.strerror or e}") from None
    if Path(path).is_dir():
        raise InputError(source, None, None, "is a directory, not a file")
    if size > max_bytes:
        raise InputError(source, None, None, f"file is {size} bytes, larger than the {max_bytes} byte limit")
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise InputError(source, None, None, f"cannot read file: {e.strerror or e}") from None
    if len(data) > max_bytes:      # grew after stat (or a device file)
        raise InputError(source, None, None, f"file is larger than the {max_bytes} byte limit")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise InputError(source, line, None, f"not UTF-8 text (bad byte 0x{data[e.start]:02x})") from None


def is_builtin_route(name: str | os.PathLike) -> bool:
    return str(name) in BUILTIN_ROUTE_NAMES


def load_route(path: str | os.PathLike, *, max_rows: int = MAX_ROUTE_ROWS) -> Route:
    """Load and validate a route CSV file (or the built-in route by name)."""
    if is_builtin_route(path):
        return builtin_route()
    if str(path).startswith("builtin:"):
        raise InputError(str(path), None, None, f"unknown built-in route (known: {', '.join(BUILTIN_ROUTE_NAMES)})")
    route = parse_route_csv(read_text_file(path, MAX_ROUTE_BYTES), source=shown_path(path), max_rows=max_rows)
    log.info("loaded route %s: %d points over %.1f s", path, route.n, route.duration)
    return route


def builtin_route() -> Route:
    """The shipped 215-point hydrothermal route (package data)."""
    return load_builtin_route()


def load_mission(path: str | os.PathLike) -> MissionConfig:
    """Load and validate a mission TOML; its ``route`` comes back resolved against the TOML's directory."""
    config = parse_mission_toml(read_text_file(path, MAX_MISSION_BYTES), source=shown_path(path))
    if config.route_is_builtin:
        return config
    route = Path(config.route).expanduser()
    if not route.is_absolute():
        route = Path(path).resolve().parent / route
    return dataclasses.replace(config, route=str(route))


def builtin_mission() -> MissionConfig:
    """The shipped example mission (flies the built-in route)."""
    return parse_mission_toml(builtin_mission_text(), source=f"builtin:{MISSION_FILE}")


def load_mission_route(config: MissionConfig) -> Route:
    """The route a (loaded) mission names."""
    return load_route(config.route)
