"""The MAVLink parameter micro-service over the SITL's ParameterStore.

- PARAM_REQUEST_LIST: every parameter in the store's index order, paced (``PARAMS_PER_TICK`` per
  service tick) so a UDP peer's receive buffer does not overflow, each with the right param_count/index;
- PARAM_REQUEST_READ: by name (param_index -1) or by index; an unknown name/index gets a STATUSTEXT;
- PARAM_SET: validated by the store (known name, finite, in range); the new value is broadcast as
  PARAM_VALUE on every link (as ArduPilot does) and, with ``--params FILE``, saved at once. A rejected set
  is logged, answered with a STATUSTEXT giving the reason and a PARAM_VALUE with the unchanged value, so
  the sender's retry logic sees that the value did not take.
Values travel as float (ArduPilot's PARAM_VALUE encoding, not byte-wise); param_type is INT32 for integer
parameters, REAL32 otherwise.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.errors import InputError

log = logging.getLogger(__name__)

PARAMS_PER_TICK = 40
PARAM_ID_LEN = 16


class Outbox(Protocol):
    def send_to(self, link, msg) -> None: ...
    def broadcast(self, msg) -> None: ...
    def statustext(self, severity: int, text: str) -> None: ...


def decode_param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


def param_type(store, name: str) -> int:
    """INT32 for integer parameters (``ParamDef.integer``), REAL32 otherwise."""
    if store.definition(name).integer:
        return mavlink2.MAV_PARAM_TYPE_INT32
    return mavlink2.MAV_PARAM_TYPE_REAL32


class ParamService:
    def __init__(self, store, outbox: Outbox, save_path: str | None = None):
        self.store = store
        self.outbox = outbox
        self.save_path = save_path
        self._queues: dict[int, tuple[object, deque]] = {}  # id(link) -> (link, indices to send)

    def value_message(self, name: str, index: int | None = None):
        if index is None:
            index = self.store.index_of(name)
        value = float(self.store.get(name))
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii")[:PARAM_ID_LEN], value, param_type(self.store, name), len(self.store), index)

    # --- handlers ------------------------------------------------------------------------------------
    def handle(self, link, msg) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self._queues[id(link)] = (link, deque(range(len(self.store))))
        elif kind == "PARAM_REQUEST_READ":
            self._read(link, msg)
        elif kind == "PARAM_SET":
            self._set(link, msg)

    def _read(self, link, msg) -> None:
        index = int(msg.param_index)
        if index >= 0:
            if index >= len(self.store):
                self._reject(f"param index {index} out of range (0..{len(self.store) - 1})")
                return
            name, _ = self.store.by_index(index)
        else:
            name = decode_param_id(msg.param_id)
            if name not in self.store:
                self._reject(f"unknown param {name!r}")
                return
        self.outbox.send_to(link, self.value_message(name))

    def _set(self, link, msg) -> None:
        name = decode_param_id(msg.param_id)
        if name not in self.store:
            self._reject(f"PARAM_SET unknown param {name!r}")
            return
        value = msg.param_value
        try:
            if not math.isfinite(value):
                raise InputError("param", None, name, f"value {value} is not finite")
            self.store.set(name, value)
        except InputError as exc:
            self._reject(f"PARAM_SET rejected: {exc.rule}" if exc.rule else str(exc), log_line=str(exc))
            self.outbox.send_to(link, self.value_message(name))
            return
        log.info("%s: param %s set to %s", link.name, name, self.store.get(name))
        self.outbox.broadcast(self.value_message(name))
        if self.save_path:
            try:
                self.store.save(self.save_path)
            except OSError as exc:
                log.error("could not save parameters to %s: %s", self.save_path, exc)
                self.outbox.statustext(mavlink2.MAV_SEVERITY_ERROR, f"Param save failed: {exc.strerror}")

    def _reject(self, text: str, log_line: str | None = None) -> None:
        log.warning("param: %s", log_line or text)
        self.outbox.statustext(mavlink2.MAV_SEVERITY_WARNING, text)

    # --- paced list sending --------------------------------------------------------------------------
    def service(self) -> None:
        for key in list(self._queues):
            link, queue = self._queues[key]
            if getattr(link, "closed", False):
                del self._queues[key]
                continue
            for _ in range(min(PARAMS_PER_TICK, len(queue))):
                index = queue.popleft()
                if index < len(self.store):
                    name, _ = self.store.by_index(index)
                    self.outbox.send_to(link, self.value_message(name, index))
            if not queue:
                del self._queues[key]

    @property
    def busy(self) -> bool:
        return bool(self._queues)
