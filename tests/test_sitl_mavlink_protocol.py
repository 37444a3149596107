"""Unit tests of the SITL MAVLink protocol layers that need no vehicle: clock, link faults, endpoints,
stream scheduling, signing, per-link parsing and the mission / parameter state machines."""

from __future__ import annotations

import hashlib
import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.errors import InputError
from sitl.clock import LOCKSTEP_EPOCH_S, SimClock, parse_speed
from sitl.mavlink import mission_service as ms
from sitl.mavlink.endpoint import EndpointSpec, parse_endpoint
from sitl.mavlink.faults import LinkFaultConfig, LinkFaults, parse_outage
from sitl.mavlink.link import Link
from sitl.mavlink.signing import SigningPolicy, key_from_bytes, signing_timestamp_now
from sitl.mavlink.streams import EXTRA1, POSITION, StreamScheduler


def client(sysid=255, compid=190):
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def frame(msg, mav=None) -> bytes:
    return bytes(msg.pack(mav or client()))


# --- clock ---------------------------------------------------------------------------------------------
def test_parse_speed_accepts_numbers_and_max_and_rejects_rest():
    assert parse_speed("1") == 1.0 and parse_speed("10") == 10.0
    assert math.isinf(parse_speed("max"))
    for bad in ("0", "-2", "fast", "nan"):
        with pytest.raises(ValueError):
            parse_speed(bad)


def test_paced_clock_runs_speed_times_faster_than_wall():
    wall = [100.0]
    clock = SimClock(dt=0.02, speed=10.0, wall=lambda: wall[0])
    assert clock.steps_due(0) == 1  # step 0 due at start
    wall[0] += 0.01  # 10 ms wall at x10 = 0.1 s SITL = 5 steps (indices 0..5 due)
    assert clock.steps_due(1) == 5
    assert clock.wait_s(6) == pytest.approx(0.002)


def test_paced_clock_slips_instead_of_bursting_after_a_stall():
    wall = [0.0]
    clock = SimClock(dt=0.02, speed=1.0, wall=lambda: wall[0])
    wall[0] += 5.0
    assert clock.steps_due(1) == 1 and clock.slips == 1
    assert clock.steps_due(2) == 0  # re-anchored: the next step is due dt later


def test_lockstep_has_fixed_epoch_and_never_waits():
    clock = SimClock(dt=0.02, speed="max")
    assert clock.lockstep and clock.wait_s(123) == 0.0 and clock.steps_due(5) == 1
    assert clock.unix_time_s(1.5) == LOCKSTEP_EPOCH_S + 1.5


# --- link faults ---------------------------------------------------------------------------------------
def _run_faults(config, seed, n=2000, keep_order=False):
    f = LinkFaults(config, seed=seed, keep_order=keep_order)
    out = []
    for i in range(n):
        t = i * 0.01
        f.submit(t, i.to_bytes(4, "little"))
        out.extend((t, p) for p in f.release(t))
    out.extend((1e9, p) for p in f.release(1e9))
    return f, out


def test_faults_are_seeded_and_loss_rate_matches():
    cfg = LinkFaultConfig(loss_pct=10.0)
    f1, out1 = _run_faults(cfg, seed=7)
    _, out2 = _run_faults(cfg, seed=7)
    _, out3 = _run_faults(cfg, seed=8)
    assert out1 == out2 and out1 != out3
    assert 0.07 < f1.stats.lost / 2000 < 0.13


def test_delay_jitter_and_order_on_streams():
    cfg = LinkFaultConfig(delay_ms=100.0, jitter_ms=50.0)
    _, out = _run_faults(cfg, seed=1, n=500)
    delays = [t - 0.01 * int.from_bytes(p, "little") for t, p in out if t < 1e9]
    assert min(delays) >= 0.05 - 1e-9 and max(delays) <= 0.16
    seq_udp = [int.from_bytes(p, "little") for _, p in out]
    assert seq_udp != sorted(seq_udp)  # UDP may reorder under jitter
    _, out_tcp = _run_faults(cfg, seed=1, n=500, keep_order=True)
    seq_tcp = [int.from_bytes(p, "little") for _, p in out_tcp]
    assert seq_tcp == sorted(seq_tcp) and len(seq_tcp) == 500


def test_duplication_corruption_and_outage():
    f, out = _run_faults(LinkFaultConfig(dup_pct=20.0), seed=3)
    assert len(out) == 2000 + f.stats.duplicated and 300 < f.stats.duplicated < 500
    f, out = _run_faults(LinkFaultConfig(corrupt_pct=100.0), seed=3, n=50)
    for i, (_, p) in enumerate(out):
        diff = int.from_bytes(p, "little") ^ i
        assert bin(diff).count("1") == 1  # exactly one flipped bit
    f, out = _run_faults(LinkFaultConfig(outages=((5.0, 2.0),)), seed=3)
    assert f.stats.outage_dropped == 200 and len(out) == 1800


def test_outage_option_parsing():
    assert parse_outage("60:5") == (60.0, 5.0)
    for bad in ("60", "a:b", "-1:5", "10:0", "1:2:3", "inf:1"):
        with pytest.raises(InputError) as err:
            parse_outage(bad)
        assert "--link-outage" in str(err.value)


# --- endpoints -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, role, spec", [
    ("tcp:127.0.0.1:5760", "listen", EndpointSpec("tcpin", "127.0.0.1", 5760)),
    ("tcpin:0.0.0.0:5760", "listen", EndpointSpec("tcpin", "0.0.0.0", 5760)),
    ("udpin:127.0.0.1:14550", "listen", EndpointSpec("udpin", "127.0.0.1", 14550)),
    ("udp:127.0.0.1:14550", "out", EndpointSpec("udpout", "127.0.0.1", 14550)),
    ("udpout:10.0.0.2:14550", "out", EndpointSpec("udpout", "10.0.0.2", 14550)),
    ("tcp:127.0.0.1:5800", "out", EndpointSpec("tcpout", "127.0.0.1", 5800)),
    ("/dev/ttyUSB0,57600", "listen", EndpointSpec("serial", device="/dev/ttyUSB0", baud=57600)),
])
def test_parse_endpoint(text, role, spec):
    assert parse_endpoint(text, role) == spec


@pytest.mark.parametrize("text", ["tcp:5760", "bogus:1.2.3.4:5", "udpin:127.0.0.1:99999", "tcp:host:port",
                                  "/dev/ttyS0,fast", "127.0.0.1:5760"])
def test_parse_endpoint_rejects_with_one_line(text):
    with pytest.raises(InputError) as err:
        parse_endpoint(text, "listen")
    assert "\n" not in str(err.value) and str(err.value).startswith("--listen")


def test_instance_offsets_ports_but_not_serial():
    assert parse_endpoint("tcp:127.0.0.1:5760", "listen").offset(2).port == 5780
    assert parse_endpoint("/dev/ttyS0,115200", "listen").offset(2).device == "/dev/ttyS0"
    assert parse_endpoint("udp:127.0.0.1:65525", "out").offset(1).port == 65535
    with pytest.raises(InputError, match="instance 2 moves udpout:127.0.0.1:65525 to port 65545"):
        parse_endpoint("udp:127.0.0.1:65525", "out").offset(2)


# --- streams -------------------------------------------------------------------------------------------
def _count_due(sched, seconds, dt=0.02):
    counts = {}
    for k in range(int(round(seconds / dt))):
        for name in sched.due(k * dt):
            counts[name] = counts.get(name, 0) + 1
    return counts


def test_default_stream_rates_follow_ardusub_groups():
    counts = _count_due(StreamScheduler(), 10.0)
    assert counts["HEARTBEAT"] == 10
    assert counts["ATTITUDE"] == 100 and counts["VFR_HUD"] == 100
    assert counts["GLOBAL_POSITION_INT"] == 30 and counts["SYS_STATUS"] == 20


def test_set_message_interval_and_request_data_stream():
    s = StreamScheduler()
    assert s.set_message_interval(mavlink2.MAVLINK_MSG_ID_ATTITUDE, 50_000)  # 20 Hz
    assert s.set_message_interval(mavlink2.MAVLINK_MSG_ID_VFR_HUD, -1)
    assert not s.set_message_interval(mavlink2.MAVLINK_MSG_ID_VFR_HUD, -5)
    assert not s.set_message_interval(999_999, 1000)  # no such message
    assert s.set_stream_rate(POSITION, 5.0, True)
    counts = _count_due(s, 10.0)
    assert counts["ATTITUDE"] == 200 and "VFR_HUD" not in counts and counts["LOCAL_POSITION_NED"] == 50
    assert s.set_message_interval(mavlink2.MAVLINK_MSG_ID_ATTITUDE, 0)  # back to the EXTRA1 default
    assert s.interval_s("ATTITUDE") == pytest.approx(0.1)
    assert s.set_stream_rate(EXTRA1, 0.0, False) and math.isinf(s.interval_s("ATTITUDE"))
    assert not s.set_stream_rate(99, 1.0, True)


# --- signing and per-link parsing ----------------------------------------------------------------------
def test_signing_key_formats():
    raw = bytes(range(32))
    assert key_from_bytes(raw) == raw
    assert key_from_bytes((raw.hex() + "\n").encode()) == raw
    assert key_from_bytes(b"my secret\n") == hashlib.sha256(b"my secret").digest()
    with pytest.raises(InputError):
        key_from_bytes(b"  \n")


def _link(signing=None):
    sent = []
    return Link("test", sent.append, sysid=1, link_id=1, signing=signing), sent


def test_link_survives_garbage_truncation_and_unknown_ids():
    link, _ = _link()
    hb = frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    ping = frame(mavlink2.MAVLink_ping_message(1, 2, 0, 0))
    garbage = bytes(range(256)) * 3
    truncated = hb[: len(hb) // 2]
    bad_crc = bytearray(hb)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(hb)
    unknown[7:10] = (60000).to_bytes(3, "little")  # an id no dialect knows (CRC also wrong)
    msgs = link.receive_bytes(garbage + truncated + bytes(bad_crc) + bytes(unknown) + hb + ping, 0.0)
    kinds = [m.get_type() for m in msgs]
    assert kinds[-2:] == ["HEARTBEAT", "PING"]
    assert link.stats.bad_data > 0


@settings(max_examples=300, deadline=None)
@example(noise=b"\xfd\xff\x00", split=700)  # a false v2 header claiming 255 bytes right before good frames
@example(noise=b"\xfe\xff", split=3)
@given(noise=st.binary(max_size=600), split=st.integers(min_value=0, max_value=700))
def test_link_recovers_every_good_frame_after_any_noise(noise, split):
    """Whatever line noise precedes them, and however the bytes are chunked, good frames come through."""
    link, _ = _link()
    hb = frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    ping = frame(mavlink2.MAVLink_ping_message(1, 2, 0, 0))
    stream = noise + hb + ping + hb
    msgs = link.receive_bytes(stream[:split], 0.0) + link.receive_bytes(stream[split:], 0.0)
    kinds = [m.get_type() for m in msgs]
    assert kinds[-3:] == ["HEARTBEAT", "PING", "HEARTBEAT"]


def test_signing_rejects_unsigned_commands_accepts_heartbeat_and_signed():
    key = bytes(range(32))
    policy = SigningPolicy(key)
    link, sent = _link(policy)
    cmd = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    unsigned = frame(cmd) + frame(hb)
    got = [m.get_type() for m in link.receive_bytes(unsigned, 0.0)]
    assert got == ["HEARTBEAT"] and policy.rejected_by_msg == {"COMMAND_LONG": 1}
    signer = client()
    signer.signing.secret_key = key
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = signing_timestamp_now()
    got = [m.get_type() for m in link.receive_bytes(frame(cmd, signer), 0.0)]
    assert got == ["COMMAND_LONG"]
    wrong = client()
    wrong.signing.secret_key = bytes(32)
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = signing_timestamp_now()
    assert link.receive_bytes(frame(cmd, wrong), 0.0) == []
    link.send(hb, 0.0)
    assert sent and sent[0][2] & mavlink2.MAVLINK_IFLAG_SIGNED  # our frames are signed too


# --- mission protocol state machine --------------------------------------------------------------------
class Outbox:
    def __init__(self):
        self.sent, self.texts = [], []

    def send_to(self, link, msg):
        self.sent.append((link, msg))

    def broadcast(self, msg):
        self.sent.append((None, msg))

    def statustext(self, severity, text):
        self.texts.append(text)

    def last(self, kind):
        return [m for _, m in self.sent if m.get_type() == kind]


class FakeLink:
    name = "fake"
    closed = False


def _msg(m, sysid=255, compid=190):
    """A message as the server would see it after decoding (source ids set)."""
    mav = client(sysid, compid)
    return mav.decode(bytearray(m.pack(mav)))


def _item(seq, mission_type=0, lat=20.83, lon=-109.1, z=-10.0, frame=6):
    return mavlink2.MAVLink_mission_item_int_message(1, 1, seq, frame, 16, 0, 1, 0, 2.0, 0, 0,
                                                     int(lat * 1e7), int(lon * 1e7), z, mission_type)


@pytest.fixture
def service():
    box = Outbox()
    committed = {}

    def commit(mission_type, items):
        committed[mission_type] = items
        return True, ""
    return ms.MissionService(box, commit, sysid=1), box, committed


def test_mission_upload_download_and_clear(service):
    svc, box, committed = service
    link = FakeLink()
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    for seq in range(3):
        req = box.last("MISSION_REQUEST_INT")[-1]
        assert req.seq == seq and req.target_system == 255 and req.target_component == 190
        svc.handle(link, _msg(_item(seq)), 0.1 * seq)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_ACCEPTED
    assert len(committed[0]) == 3 and committed[0][1].xy_float()[0] == pytest.approx(20.83)
    svc.handle(link, _msg(mavlink2.MAVLink_mission_request_list_message(1, 1, 0)), 1.0)
    assert box.last("MISSION_COUNT")[-1].count == 3
    svc.handle(link, _msg(mavlink2.MAVLink_mission_request_int_message(1, 1, 2, 0)), 1.0)
    assert box.last("MISSION_ITEM_INT")[-1].x == int(20.83 * 1e7)
    svc.handle(link, _msg(mavlink2.MAVLink_mission_request_message(1, 1, 1, 0)), 1.0)  # legacy -> float item
    assert box.last("MISSION_ITEM")[-1].x == pytest.approx(20.83)
    svc.handle(link, _msg(mavlink2.MAVLink_mission_request_int_message(1, 1, 7, 0)), 1.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_INVALID_SEQUENCE
    svc.handle(link, _msg(mavlink2.MAVLink_mission_clear_all_message(1, 1, 0)), 2.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_ACCEPTED and committed[0] == []
    svc.handle(link, _msg(mavlink2.MAVLink_mission_request_list_message(1, 1, 0)), 2.0)
    assert box.last("MISSION_COUNT")[-1].count == 0  # a download after the clear finds nothing


def test_fence_and_rally_are_stored_separately(service):
    svc, box, _ = service
    link = FakeLink()
    for mission_type, n in ((1, 2), (2, 1)):
        svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, n, mission_type)), 0.0)
        for seq in range(n):
            svc.handle(link, _msg(_item(seq, mission_type, frame=5)), 0.0)
    assert [len(svc.stores[t]) for t in (0, 1, 2)] == [0, 2, 1]

    def counts():
        for t in (1, 2):
            svc.handle(link, _msg(mavlink2.MAVLink_mission_request_list_message(1, 1, t)), 0.0)
        return [m.count for m in box.last("MISSION_COUNT")[-2:]]
    assert counts() == [2, 1]
    svc.handle(link, _msg(mavlink2.MAVLink_mission_clear_all_message(1, 1, 1)), 0.0)  # the fence only
    assert box.last("MISSION_ACK")[-1].mission_type == 1 and counts() == [0, 1]
    svc.handle(link, _msg(mavlink2.MAVLink_mission_clear_all_message(1, 1, mavlink2.MAV_MISSION_TYPE_ALL)), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_ACCEPTED and counts() == [0, 0]
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 1, 9)), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_UNSUPPORTED


def test_upload_rerequests_after_1s_and_cancels_after_8s(service):
    svc, box, committed = service
    link = FakeLink()
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    svc.handle(link, _msg(_item(0)), 0.5)
    n0 = len(box.last("MISSION_REQUEST_INT"))
    t = 0.5
    while t < 8.4:
        t += 0.1
        svc.service(t)
    requests = box.last("MISSION_REQUEST_INT")[n0:]
    assert len(requests) == 7 and all(r.seq == 1 for r in requests)
    svc.service(8.6)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_OPERATION_CANCELLED
    assert 0 not in committed and not svc.receiving(0)


def test_upload_duplicates_wrong_sequence_other_peer_and_bad_items(service):
    svc, box, committed = service
    link = FakeLink()
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    svc.handle(link, _msg(_item(0)), 0.0)
    svc.handle(link, _msg(_item(0)), 0.0)  # duplicate: ignored, item 1 re-requested
    assert box.last("MISSION_REQUEST_INT")[-1].seq == 1 and not box.last("MISSION_ACK")
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 5, 0), sysid=7), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_DENIED  # another peer mid-upload
    svc.handle(link, _msg(_item(3)), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_INVALID_SEQUENCE
    svc.handle(link, _msg(_item(1, lat=95.0)), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_INVALID_PARAM5_X
    assert 0 not in committed and not svc.receiving(0)
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 1, 0)), 0.0)
    svc.handle(link, _msg(_item(0, z=float("nan"))), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_INVALID_PARAM7
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 10_000, 0)), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_NO_SPACE


def test_legacy_mission_item_upload_and_refused_commit():
    box = Outbox()
    svc = ms.MissionService(box, lambda t, items: (False, "waypoint below max depth"), sysid=1)
    link = FakeLink()
    svc.handle(link, _msg(mavlink2.MAVLink_mission_count_message(1, 1, 1, 0)), 0.0)
    legacy = mavlink2.MAVLink_mission_item_message(1, 1, 0, 1, 16, 0, 1, 0, 0, 0, 0, 12.5, -3.25, 4.0, 0)
    svc.handle(link, _msg(legacy), 0.0)
    assert box.last("MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_ERROR
    assert "waypoint below max depth" in box.texts[-1]
    assert svc.stores[0] == []
    item, result = ms.item_from_message(_msg(legacy))
    assert result == mavlink2.MAV_MISSION_ACCEPTED and item.xy_float() == (12.5, -3.25)


# --- input recordings ----------------------------------------------------------------------------------
def test_input_recording_round_trip_and_bad_lines():
    from sitl.mavlink.replay import HEADER, format_input, parse_inputs

    text = HEADER + "\n" + format_input(3, 1, "tcp:127.0.0.1:5000", b"\xfd\x01") + format_input(3, 2, "x y", b"")
    items = parse_inputs(text, "rec.txt")
    assert [(i.step, i.link_id, i.link_name, i.data) for i in items] == [
        (3, 1, "tcp:127.0.0.1:5000", b"\xfd\x01"), (3, 2, "x_y", b"")]
    for bad, line in ((HEADER + "\n5 1 a zz\n", 2), (HEADER + "\n5 1 a 0\n", 2), ("7 1 a 00\n", 1),
                      (HEADER + "\n5 1 a 00\n4 1 a 00\n", 3)):
        with pytest.raises(InputError) as err:
            parse_inputs(bad, "rec.txt")
        assert str(err.value).startswith(f"rec.txt:{line}")


def test_statustext_chunking_follows_the_mavlink_rule():
    from sitl.mavlink.server import statustext_messages

    assert [m.id for m in statustext_messages(4, "short", 9)] == [0]
    chunks = statustext_messages(4, "x" * 100, 9)
    assert [(m.id, m.chunk_seq, len(m.text)) for m in chunks] == [(9, 0, 50), (9, 1, 50), (9, 2, 0)]
    assert len(statustext_messages(4, "y" * 1000, 1)) == 4  # capped


def test_a_message_that_cannot_be_packed_is_logged_not_raised():
    link, sent = _link()
    link.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 2**40, 0, 3), 0.0)  # custom_mode beyond uint32
    link.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    assert link.stats.pack_errors == 1 and len(sent) == 1


def test_signed_frame_behind_a_false_header_is_accepted_once():
    """Regression: the frame found behind a false header must not be decoded twice (pymavlink's replay
    check would then reject the signed message as old)."""
    key = bytes(range(32))
    link, _ = _link(SigningPolicy(key))
    signer = client()
    signer.signing.secret_key = key
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = signing_timestamp_now()
    cmd = frame(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), signer)
    got = link.receive_bytes(b"\xfd\xff\x00" + cmd, 0.0)
    assert [m.get_type() for m in got] == ["COMMAND_LONG"] and got[0].get_signed()
