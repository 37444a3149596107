"""Link fault injection for the SITL's MAVLink endpoints: loss, delay + jitter, duplication, corruption
and outage windows, seeded, applied per link and per direction to whole MAVLink packets.

Semantics (all times are SITL seconds, so a run at ``--speed N`` or in lockstep stays reproducible):

- loss:        each packet is dropped with probability ``loss_pct``/100;
- delay:       each surviving packet is held ``delay_ms`` plus a uniform jitter in [-jitter, +jitter]
               (never below 0). On a stream transport (TCP, serial) packets keep their order, as a
               real stream would; on UDP jitter may reorder them;
- duplication: a packet is sent twice with probability ``dup_pct``/100 (the copy 1 ms later);
- corruption:  one random bit of the packet is flipped with probability ``corrupt_pct``/100 (the
               receiver's CRC check rejects it, as a noisy radio would);
- outage:      every packet whose time falls in a window [start, start + duration) is dropped.

The parameters live in the ParameterStore (``SIM_LINK_*``); the CLI flags set those parameters.
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from protocols.errors import InputError

log = logging.getLogger(__name__)

# Parameters (name, default, min, max, description) registered with ParameterStore.define()
LINK_FAULT_PARAMS = (
    ("SIM_LINK_LOSS", 0.0, 0.0, 100.0, "Link fault: packet loss (%)"),
    ("SIM_LINK_DELAY", 0.0, 0.0, 10_000.0, "Link fault: one-way delay (ms)"),
    ("SIM_LINK_JITTER", 0.0, 0.0, 10_000.0, "Link fault: uniform delay jitter (+- ms)"),
    ("SIM_LINK_DUP", 0.0, 0.0, 100.0, "Link fault: packet duplication (%)"),
    ("SIM_LINK_CORRUPT", 0.0, 0.0, 100.0, "Link fault: packets with one flipped bit (%)"),
    ("SIM_LINK_OUT_ST", 0.0, 0.0, 1e7, "Link fault: outage window start (SITL s)"),
    ("SIM_LINK_OUT_DUR", 0.0, 0.0, 1e7, "Link fault: outage window length (s, 0 = none)"),
)
DUPLICATE_GAP_S = 0.001


@dataclass(frozen=True)
class LinkFaultConfig:
    loss_pct: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    dup_pct: float = 0.0
    corrupt_pct: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()

    @property
    def active(self) -> bool:
        return bool(self.loss_pct or self.delay_ms or self.jitter_ms or self.dup_pct or self.corrupt_pct
                    or self.outages)

    def in_outage(self, t: float) -> bool:
        return any(start <= t < start + duration for start, duration in self.outages)

    @classmethod
    def from_params(cls, params, extra_outages: Iterable[tuple[float, float]] = ()) -> "LinkFaultConfig":
        outages = list(extra_outages)
        if params.get("SIM_LINK_OUT_DUR") > 0.0:
            outages.append((params.get("SIM_LINK_OUT_ST"), params.get("SIM_LINK_OUT_DUR")))
        return cls(loss_pct=params.get("SIM_LINK_LOSS"), delay_ms=params.get("SIM_LINK_DELAY"),
                   jitter_ms=params.get("SIM_LINK_JITTER"), dup_pct=params.get("SIM_LINK_DUP"),
                   corrupt_pct=params.get("SIM_LINK_CORRUPT"), outages=tuple(sorted(outages)))


def parse_outage(text: str) -> tuple[float, float]:
    """'START:DURATION' in SITL seconds -> (start, duration); InputError on a bad value."""
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        start, duration = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError("--link-outage", None, None,
                         f"expected START:DURATION in seconds, got {text!r}") from None
    if not (np.isfinite(start) and np.isfinite(duration)) or start < 0.0 or duration <= 0.0:
        raise InputError("--link-outage", None, None,
                         f"START must be >= 0 and DURATION > 0 (finite), got {text!r}")
    return start, duration


@dataclass
class FaultStats:
    passed: int = 0
    lost: int = 0
    outage_dropped: int = 0
    duplicated: int = 0
    corrupted: int = 0


@dataclass
class LinkFaults:
    """Faults for one direction of one link. ``submit`` queues a packet, ``release`` hands out what is due."""

    config: LinkFaultConfig
    seed: int | tuple[int, ...] = 0
    keep_order: bool = False
    stats: FaultStats = field(default_factory=FaultStats)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._queue: list[tuple[float, int, bytes]] = []
        self._count = 0
        self._last_release = 0.0

    def _push(self, t_release: float, packet: bytes, tag) -> None:
        if self.keep_order:
            t_release = max(t_release, self._last_release)
            self._last_release = t_release
        heapq.heappush(self._queue, (t_release, self._count, packet, tag))
        self._count += 1

    def submit(self, now: float, packet: bytes, tag=None) -> None:
        """Queue ``packet`` (with an optional ``tag`` carried along, e.g. its decoded message)."""
        cfg = self.config
        if cfg.outages and cfg.in_outage(now):
            self.stats.outage_dropped += 1
            return
        # one uniform draw per decision, always drawn, so the random stream does not depend on config
        u_loss, u_dup, u_corrupt, u_jitter = self._rng.random(4)
        if u_loss * 100.0 < cfg.loss_pct:
            self.stats.lost += 1
            return
        if u_corrupt * 100.0 < cfg.corrupt_pct and packet:
            bit = int(self._rng.integers(0, 8 * len(packet)))
            mutable = bytearray(packet)
            mutable[bit // 8] ^= 1 << (bit % 8)
            packet = bytes(mutable)
            self.stats.corrupted += 1
        delay_s = max(0.0, cfg.delay_ms + (2.0 * u_jitter - 1.0) * cfg.jitter_ms) / 1000.0
        self.stats.passed += 1
        self._push(now + delay_s, packet, tag)
        if u_dup * 100.0 < cfg.dup_pct:
            self.stats.duplicated += 1
            self._push(now + delay_s + DUPLICATE_GAP_S, packet, tag)

    def release(self, now: float) -> list[bytes]:
        return [packet for packet, _ in self.release_tagged(now)]

    def release_tagged(self, now: float) -> list[tuple[bytes, object]]:
        out = []
        while self._queue and self._queue[0][0] <= now:
            _, _, packet, tag = heapq.heappop(self._queue)
            out.append((packet, tag))
        return out

    @property
    def pending(self) -> int:
        return len(self._queue)
