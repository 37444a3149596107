"""The SITL parameter store: every autopilot gain and failsafe setting, ArduPilot style.

Each parameter has a name of at most 16 characters (the MAVLink ``param_id`` limit), a default, a range, a
description and whether it is an integer (sent as MAV_PARAM_TYPE_INT32 by the MAVLink layer). The store keeps
definition order, which is the index order of the MAVLink parameter protocol. ``set()`` validates (known
name, finite, in range, integral where it must be) and raises ``InputError(source="param", ...)`` with the
reason. Parameters persist in ArduPilot's ``.parm`` text format: ``NAME,VALUE`` lines (MAVProxy's
``NAME VALUE`` is accepted as well), ``#`` comments, blank lines ignored.
"""

from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass
from typing import Callable, Iterable

from protocols.errors import InputError

log = logging.getLogger(__name__)

PARAM_NAME_MAX = 16                     # MAVLink PARAM_VALUE.param_id is char[16]
_NAME_RULE = re.compile(r"^[A-Z][A-Z0-9_]*$")
_SOURCE = "param"


@dataclass(frozen=True)
class ParamDef:
    name: str
    default: float
    min: float
    max: float
    description: str = ""
    integer: bool = False

    def __post_init__(self) -> None:
        if not (1 <= len(self.name) <= PARAM_NAME_MAX) or not _NAME_RULE.match(self.name):
            raise ValueError(f"parameter name {self.name!r}: 1-{PARAM_NAME_MAX} chars of A-Z, 0-9, _ "
                             "starting with a letter")
        if not all(math.isfinite(v) for v in (self.default, self.min, self.max)):
            raise ValueError(f"parameter {self.name}: default, min and max must be finite")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"parameter {self.name}: default {self.default} outside [{self.min}, {self.max}]")
        if self.integer and any(v != int(v) for v in (self.default, self.min, self.max)):
            raise ValueError(f"parameter {self.name}: integer parameter with fractional default or bounds")


ChangeCallback = Callable[[str, float], None]


class ParameterStore:
    """Named, validated, ordered parameters with change notification and .parm persistence."""

    def __init__(self, defs: Iterable[ParamDef] = ()) -> None:
        self._defs: dict[str, ParamDef] = {}
        self._values: dict[str, float] = {}
        self._order: list[str] = []
        self._callbacks: list[ChangeCallback] = []
        for d in defs:
            self.define(d)

    # -- definition and lookup -------------------------------------------------------------------------
    def define(self, d: ParamDef) -> None:
        """Add a parameter at the next index. Defining the same name twice is an error unless identical."""
        old = self._defs.get(d.name)
        if old is not None:
            if old != d:
                raise ValueError(f"parameter {d.name} already defined differently")
            return
        self._defs[d.name] = d
        self._values[d.name] = float(d.default)
        self._order.append(d.name)

    def definition(self, name: str) -> ParamDef:
        return self._defs[self._known(name)]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name.upper() in self._defs

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        return list(self._order)

    def index_of(self, name: str) -> int:
        return self._order.index(self._known(name))

    def by_index(self, i: int) -> tuple[str, float]:
        if not 0 <= i < len(self._order):
            raise InputError(_SOURCE, None, "index", f"no parameter with index {i} (0..{len(self._order) - 1})")
        name = self._order[i]
        return name, self._values[name]

    def get(self, name: str) -> float:
        return self._values[self._known(name)]

    def values(self) -> dict[str, float]:
        return {n: self._values[n] for n in self._order}

    # -- changes ---------------------------------------------------------------------------------------
    def on_change(self, callback: ChangeCallback) -> None:
        self._callbacks.append(callback)

    def set(self, name: str, value) -> float:
        """Validate and store; returns the stored value. Raises InputError naming the rule broken."""
        key = self._known(name)
        v = self._validated(key, value)
        self._values[key] = v
        for cb in self._callbacks:
            cb(key, v)
        return v

    def reset_defaults(self) -> None:
        for n in self._order:
            self.set(n, self._defs[n].default)

    def _known(self, name: str) -> str:
        key = name.strip().upper() if isinstance(name, str) else name
        if not isinstance(key, str) or key not in self._defs:
            raise InputError(_SOURCE, None, str(name), "unknown parameter name")
        return key

    def _validated(self, key: str, value, source: str = _SOURCE, line: int | None = None) -> float:
        d = self._defs[key]
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InputError(source, line, key, f"value {value!r} is not a number") from None
        if not math.isfinite(v):
            raise InputError(source, line, key, f"value {value!r} is not finite")
        if d.integer:
            if v != round(v):
                raise InputError(source, line, key, f"value {v:g} must be an integer")
            v = float(round(v))
        if not d.min <= v <= d.max:
            raise InputError(source, line, key, f"value {v:g} outside range [{d.min:g}, {d.max:g}]")
        return v

    # -- persistence (ArduPilot .parm) -------------------------------------------------------------------
    def to_parm_text(self) -> str:
        lines = ["# ventnav SITL parameters (ArduPilot .parm: NAME,VALUE)"]
        for n in self._order:
            v = self._values[n]
            lines.append(f"{n},{int(v)}" if self._defs[n].integer else f"{n},{v!r}")
        return "\n".join(lines) + "\n"

    def parse_parm_text(self, text: str, source: str = "<parm>") -> tuple[dict[str, float], list[str]]:
        """Validate a whole .parm text: returns (values by name, warnings). Unknown names are warnings
        (ArduPilot files carry parameters of other subsystems); malformed lines raise InputError."""
        values: dict[str, float] = {}
        warnings: list[str] = []
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = [p for p in re.split(r"[,\s]+", line) if p]
            if len(parts) != 2:
                raise InputError(source, lineno, None, f"expected 'NAME,VALUE', got {raw.strip()!r}")
            name, value = parts[0].upper(), parts[1]
            if len(name) > PARAM_NAME_MAX or not _NAME_RULE.match(name):
                raise InputError(source, lineno, parts[0], f"not a parameter name (A-Z0-9_, <= {PARAM_NAME_MAX} chars)")
            if name not in self._defs:
                warnings.append(f"{source}:{lineno}: unknown parameter {name} ignored")
                continue
            values[name] = self._validated(name, value, source, lineno)
        return values, warnings

    def save(self, path: str | os.PathLike) -> None:
        tmp = f"{os.fspath(path)}.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(self.to_parm_text())
        os.replace(tmp, path)

    def load(self, path: str | os.PathLike) -> list[str]:
        """Apply a .parm file atomically (all lines validated before any value changes); returns warnings."""
        source = os.fspath(path)
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as e:
            raise InputError(source, None, None, f"cannot read parameter file: {e.strerror}") from None
        except UnicodeDecodeError:
            raise InputError(source, None, None, "parameter file is not UTF-8 text") from None
        values, warnings = self.parse_parm_text(text, source)
        for name, v in values.items():
            self.set(name, v)
        for w in warnings:
            log.warning(w)
        return warnings
