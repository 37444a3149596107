"""One MAVLink 2 peer: its own pymavlink ``MAVLink`` parser/encoder, signing and link faults.

A ``Link`` does no socket I/O itself: the transport hands it received bytes (``receive_bytes``) and gives
it a ``write`` function for outgoing bytes. Parse errors never escape: garbage, truncated frames, bad CRCs,
unknown message ids and rejected signatures are counted and logged, and parsing resynchronises on the
next start-of-frame byte.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.mavlink.faults import LinkFaultConfig, LinkFaults
from sitl.mavlink.signing import SigningPolicy

log = logging.getLogger(__name__)

AUTOPILOT_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
BAD_DATA_LOG_EVERY = 100  # log the first bad packet of a link, then every Nth
MAX_RX_BUFFER = 4096
STX_V1, STX_V2 = mavlink2.PROTOCOL_MARKER_V1, mavlink2.PROTOCOL_MARKER_V2


def _next_stx(buf: bytearray, start: int) -> int:
    a, b = buf.find(STX_V2, start), buf.find(STX_V1, start)
    if a < 0:
        return b
    return a if b < 0 else min(a, b)


def _frame_length(buf: bytearray, i: int, n: int) -> int | None:
    """Full length of the frame starting at ``i`` (header, payload, CRC, signature), None if unknown yet."""
    if buf[i] == STX_V2:
        if n - i < 3:
            return None
        signed = buf[i + 2] & mavlink2.MAVLINK_IFLAG_SIGNED
        return mavlink2.HEADER_LEN_V2 + buf[i + 1] + 2 + (mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
    if n - i < 2:
        return None
    return mavlink2.HEADER_LEN_V1 + buf[i + 1] + 2


@dataclass
class LinkStats:
    received: int = 0
    sent: int = 0
    bad_data: int = 0
    unknown: int = 0
    not_for_us: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    dropped_tx_bytes: int = 0
    pack_errors: int = 0


class _Sink:
    """The file-like object pymavlink writes packed frames into."""

    __slots__ = ("frames",)

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


@dataclass
class Link:
    """A peer on one transport. ``write(bytes)`` sends on the wire; ``stream`` = TCP/serial (keeps order)."""

    name: str
    write: Callable[[bytes], None]
    sysid: int
    link_id: int = 0
    stream: bool = False
    signing: SigningPolicy | None = None
    faults: LinkFaultConfig = field(default_factory=LinkFaultConfig)
    fault_seed: int = 0
    stats: LinkStats = field(default_factory=LinkStats)

    def __post_init__(self) -> None:
        self._sink = _Sink()
        self.mav = mavlink2.MAVLink(self._sink, srcSystem=self.sysid, srcComponent=AUTOPILOT_COMPONENT_ID)
        self.mav.robust_parsing = True
        self.peer_sysid: int | None = None
        self.peer_compid: int | None = None
        self.closed = False
        self.streams = None  # the server's StreamScheduler for this peer
        self._rx = bytearray()
        self.set_faults(self.faults)
        self.apply_signing()

    # --- configuration -------------------------------------------------------------------------------
    def apply_signing(self) -> None:
        if self.signing is not None:
            self.signing.configure(self.mav, self.link_id, self.name)

    def set_faults(self, config: LinkFaultConfig) -> None:
        self.faults = config
        if not config.active:
            self._tx_faults = self._rx_faults = None
            return
        self._tx_faults = LinkFaults(config, seed=(self.fault_seed, self.link_id, 0), keep_order=self.stream)
        self._rx_faults = LinkFaults(config, seed=(self.fault_seed, self.link_id, 1), keep_order=self.stream)

    # --- receive -------------------------------------------------------------------------------------
    def receive_bytes(self, data: bytes, now: float) -> list:
        """Bytes from the wire -> decoded messages due now (after inbound faults). Never raises.

        Inbound faults act per MAVLink frame, as on the way out: each good frame is lost, delayed,
        duplicated or corrupted on its own (a corrupted frame is then rejected, as its CRC would be)."""
        self.stats.bytes_in += len(data)
        msgs = self._parse(data)
        if self._rx_faults is None:
            return msgs
        for msg in msgs:
            self._rx_faults.submit(now, bytes(msg.get_msgbuf()), msg)
        return self.poll_delayed_rx(now)

    def poll_delayed_rx(self, now: float) -> list:
        if self._rx_faults is None:
            return []
        out = []
        for frame, msg in self._rx_faults.release_tagged(now):
            if frame != bytes(msg.get_msgbuf()):
                self._count_bad("corrupted frame (CRC)")
                continue
            out.append(msg)
        return out

    def _parse(self, data: bytes) -> list:
        """Frame and decode, resynchronising byte by byte after a bad frame (as the C library does).

        pymavlink's own buffer parser skips a whole claimed frame length after a CRC failure, which can
        swallow the good frames behind a false start-of-frame byte in line noise; here a bad frame costs
        only its first byte, and a false header whose claimed length runs past the received data is
        abandoned as soon as a complete, valid frame is found behind it."""
        buf = self._rx
        buf += data
        out: list = []
        i, n = 0, len(buf)
        while i < n:
            j = _next_stx(buf, i)
            if j < 0:
                self._count_bad("no start-of-frame byte")
                i = n
                break
            if j > i:
                self._count_bad("bytes outside a frame")
            i = j
            total = _frame_length(buf, i, n)
            if total is None or n - i < total:
                found = self._valid_frame_after(buf, i, n)
                if found is None:
                    break  # wait for more bytes
                self._count_bad("false start-of-frame")
                # use the frame already decoded: decoding a signed frame twice would fail the replay check
                i, total, msg = found
            else:
                msg = self._decode(buf[i:i + total])
            if msg is None:
                i += 1
                continue
            kind = msg.get_type()
            if kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                self.stats.unknown += 1
                log.debug("%s: ignored unknown message id %s", self.name, msg.get_msgId())
                i += 1
                continue
            i += total
            self.stats.received += 1
            out.append(msg)
        del buf[:i]
        if len(buf) > MAX_RX_BUFFER:
            self._count_bad("receive buffer overflow")
            buf.clear()
        return out

    def _decode(self, frame: bytearray):
        if frame[0] == STX_V2 and frame[2] & ~mavlink2.MAVLINK_IFLAG_SIGNED:
            self._count_bad(f"unknown incompat_flags 0x{frame[2]:02x}")
            return None
        try:
            return self.mav.decode(frame)
        except Exception as exc:  # MAVError, and struct/unicode errors on hostile payloads
            self._count_bad(getattr(exc, "message", None) or repr(exc))
            return None

    def _valid_frame_after(self, buf: bytearray, i: int, n: int) -> tuple[int, int, object] | None:
        """The first complete, valid frame after a false header at ``i``: (start, length, message)."""
        k = _next_stx(buf, i + 1)
        while 0 <= k < n:
            total = _frame_length(buf, k, n)
            if total is not None and n - k >= total:
                try:
                    msg = self.mav.decode(buf[k:k + total])
                except Exception:
                    msg = None
                if msg is not None and not msg.get_type().startswith("UNKNOWN"):
                    return k, total, msg
            k = _next_stx(buf, k + 1)
        return None

    def _count_bad(self, reason: str) -> None:
        self.stats.bad_data += 1
        if self.stats.bad_data % BAD_DATA_LOG_EVERY == 1:
            log.warning("%s: rejected bad data (%s); %d bad so far", self.name, reason, self.stats.bad_data)

    # --- send ----------------------------------------------------------------------------------------
    def send(self, msg, now: float) -> None:
        """Pack ``msg`` for this peer (own sequence numbers and signature) and put it on the wire."""
        if self.closed:
            return
        try:
            self.mav.send(msg)
        except (struct.error, TypeError, ValueError, OverflowError) as exc:  # a field out of its wire range
            self._sink.frames = []
            self.stats.pack_errors += 1
            if self.stats.pack_errors % BAD_DATA_LOG_EVERY == 1:
                log.error("%s: could not pack %s: %s", self.name, msg.get_type(), exc)
            return
        frames, self._sink.frames = self._sink.frames, []
        for frame in frames:
            self.stats.sent += 1
            if self._tx_faults is None:
                self._write(frame)
            else:
                self._tx_faults.submit(now, frame)
        if self._tx_faults is not None:
            self.poll_delayed_tx(now)

    def poll_delayed_tx(self, now: float) -> None:
        if self._tx_faults is None:
            return
        for frame in self._tx_faults.release(now):
            self._write(frame)

    def _write(self, frame: bytes) -> None:
        self.stats.bytes_out += len(frame)
        self.write(frame)

    def fault_stats(self):
        return (self._tx_faults.stats if self._tx_faults else None,
                self._rx_faults.stats if self._rx_faults else None)
