"""TOML configuration files of the SITL (vehicles, scenarios) read through one validation path.

Every rule broken becomes ``protocols.errors.InputError`` naming the file, the line of the key (found in
the text, since ``tomllib`` keeps no positions), the dotted field and the rule, so a user mistake is one
clear line and never a traceback.
"""

from __future__ import annotations

import importlib.resources
import math
import re
from pathlib import Path
from typing import Any

from protocols.errors import InputError
from protocols.mission_config import parse_toml_document
from protocols.route import printable

MAX_SHOWN_PATH_CHARS = 300

_REQUIRED = object()


def builtin_names(folder: str) -> list[str]:
    """Names of the built-in TOML files in ``sitl/<folder>/``."""
    directory = importlib.resources.files("sitl") / folder
    return sorted(p.name[:-5] for p in directory.iterdir() if p.name.endswith(".toml"))


def resolve_config_path(name_or_path: str, folder: str, kind: str) -> Path:
    """A file path as given (contains ``/`` or ends in ``.toml``), else the built-in ``sitl/<folder>/NAME.toml``;
    an unknown built-in name is an InputError listing the known ones."""
    if "/" in name_or_path or name_or_path.endswith(".toml"):
        return Path(name_or_path)
    resource = importlib.resources.files("sitl") / folder / f"{name_or_path}.toml"
    if not resource.is_file():
        raise InputError(name_or_path, None, None,
                         f"no such {kind}; built-in {kind}s: {', '.join(builtin_names(folder))}")
    return Path(str(resource))


def read_toml(path: str | Path) -> "ConfigTable":
    """Parse a TOML file into a root ``ConfigTable``; missing file or bad syntax -> InputError."""
    path = Path(path)
    source = printable(str(path), MAX_SHOWN_PATH_CHARS)        # a newline in a file name stays escaped
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(source, None, None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(source, None, None, f"cannot read file ({exc.__class__.__name__})") from None
    return parse_toml_text(text, source)


def parse_toml_text(text: str, source: str) -> "ConfigTable":
    """Syntax errors come back as one InputError line with their line (protocols' one TOML path)."""
    return ConfigTable(parse_toml_document(text, source), source, text.splitlines(), ())


class ConfigTable:
    """One TOML table with typed, range-checked getters; ``finish()`` rejects keys nobody asked for."""

    def __init__(self, data: dict, source: str, lines: list[str], path: tuple[str, ...],
                 occurrence: int = 0) -> None:
        self.data = data
        self.source = source
        self._lines = lines
        self.path = path
        self._occurrence = occurrence      # index among [[path]] array-of-tables headers
        self._used: set[str] = set()

    # -- locating keys in the text ------------------------------------------------------------------
    def _field(self, key: str) -> str:
        """The dotted key as error messages show it (control characters in quoted keys escaped)."""
        return ".".join(printable(name) for name in self.path + (key,))

    def _table_span(self) -> tuple[int, int]:
        """0-based [start, end) line range of this table's own body in the file."""
        header = re.compile(r"^\s*\[\[?\s*" + r"\s*\.\s*".join(map(re.escape, self.path)) + r"\s*\]\]?\s*(#.*)?$")
        any_header = re.compile(r"^\s*\[")
        start = 0
        if self.path:
            seen = -1
            for i, text in enumerate(self._lines):
                if header.match(text):
                    seen += 1
                    if seen == self._occurrence:
                        start = i + 1
                        break
            else:
                return 0, 0
        end = len(self._lines)
        for i in range(start, len(self._lines)):
            if any_header.match(self._lines[i]):
                end = i
                break
        return start, end

    def line_of(self, key: str | None = None) -> int | None:
        """1-based line of ``key`` in this table (or of the table header when key is None)."""
        start, end = self._table_span()
        if key is None:
            return start if self.path and start else None
        pattern = re.compile(r"^\s*(" + re.escape(key) + r'|"' + re.escape(key) + r'")\s*=')
        for i in range(start, end):
            if pattern.match(self._lines[i]):
                return i + 1
        sub_header = re.compile(r"^\s*\[\[?\s*" + r"\s*\.\s*".join(map(re.escape, self.path + (key,))) + r"\s*[\].]")
        for i, text in enumerate(self._lines):       # a sub-table given by its own [path.key] header
            if sub_header.match(text):
                return i + 1
        return self.line_of(None)

    def error(self, key: str | None, rule: str) -> InputError:
        return InputError(self.source, self.line_of(key),
                          self._field(key) if key else ".".join(map(printable, self.path)) or None, rule)

    # -- typed getters ------------------------------------------------------------------------------
    def has(self, key: str) -> bool:
        return key in self.data

    def _raw(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                raise InputError(self.source, self.line_of(None), self._field(key), "required key is missing")
            return default
        return self.data[key]

    def number(self, key: str, default: Any = _REQUIRED, *, minimum: float | None = None,
               maximum: float | None = None, positive: bool = False) -> float:
        value = self._raw(key, default)
        if value is None:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, "must be finite")
        if positive and value <= 0.0:
            raise self.error(key, f"must be > 0, got {value:g}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum:g}, got {value:g}")
        if maximum is not None and value > maximum:
            raise self.error(key, f"must be <= {maximum:g}, got {value:g}")
        return value

    def integer(self, key: str, default: Any = _REQUIRED, *, minimum: int | None = None) -> int:
        value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {type(value).__name__}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value}")
        return value

    def string(self, key: str, default: Any = _REQUIRED, *, choices: tuple[str, ...] | None = None) -> str:
        value = self._raw(key, default)
        if value is None:
            return value
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {type(value).__name__}")
        if not value.isprintable():          # names and paths end up in one-line logs and messages
            raise self.error(key, f"'{printable(value)}' contains control characters (line breaks, tabs...)")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}; got '{printable(value)}'")
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self._raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {type(value).__name__}")
        return value

    def vector(self, key: str, length: int, default: Any = _REQUIRED) -> tuple[float, ...]:
        value = self._raw(key, default)
        if value is None:
            return value
        if (not isinstance(value, list) or len(value) != length
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise self.error(key, f"must be a list of {length} numbers")
        if not all(math.isfinite(v) for v in value):
            raise self.error(key, "must hold finite numbers")
        return tuple(float(v) for v in value)

    def table(self, key: str, *, required: bool = False) -> "ConfigTable | None":
        value = self._raw(key, _REQUIRED if required else None)
        if value is None:
            return None
        if not isinstance(value, dict):
            raise self.error(key, "must be a table")
        return ConfigTable(value, self.source, self._lines, self.path + (key,))

    def tables(self, key: str) -> list["ConfigTable"]:
        """An array of tables ``[[key]]`` (empty list when absent)."""
        value = self._raw(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(key, "must be an array of tables [[...]]")
        return [ConfigTable(v, self.source, self._lines, self.path + (key,), i) for i, v in enumerate(value)]

    def finish(self) -> None:
        """Reject keys this table does not know (a misspelt key must not be silently ignored)."""
        for key in self.data:
            if key not in self._used:
                raise self.error(key, "unknown key")
