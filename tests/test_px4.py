"""gcs.core.px4: PX4's modes, parameter wire encoding, MAVLink 2 signing and STATUSTEXT chunks, each checked
against pymavlink's own encoder and parser (hypothesis, seeded) and against numbers written down here."""

from __future__ import annotations

import hashlib
import struct

from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import px4

PROPERTY = settings(derandomize=True, max_examples=150, deadline=None)  # seeded: the same examples every run


def through_the_wire(msg, sender=None, receiver=None):
    """Pack ``msg`` as a MAVLink 2 frame and parse it back, as the other end would."""
    sender = sender or mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    receiver = receiver or mavlink.MAVLink(None)
    out = receiver.parse_buffer(msg.pack(sender))
    return out[0] if out else None


def test_modes_on_the_wire_with_numbers():
    assert px4.encode_mode(px4.OFFBOARD_MODE) == 6 << 16  # PX4's custom_mode for OFFBOARD
    assert px4.encode_mode(px4.HOLD) == 4 << 16 | 3 << 24  # AUTO.LOITER
    assert px4.decode_mode(4 << 16 | 6 << 24) == px4.LAND
    assert [px4.mode_name(m) for m in (px4.POSITION, px4.TAKEOFF, px4.HOLD, px4.RETURN, px4.LAND,
                                       px4.OFFBOARD_MODE)] == ["Position", "Takeoff", "Hold", "Return", "Land",
                                                               "Offboard"]
    assert px4.mode_name((1, 0)) == "Manual" and px4.mode_name((4, 7)) == "Auto.7" and px4.mode_name((9, 0)) == "Mode 9"


@PROPERTY
@given(main=st.integers(0, 255), sub=st.integers(0, 255))
def test_mode_round_trip_through_a_heartbeat(main, sub):
    msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.encode_mode((main, sub)),
                                            mavlink.MAV_STATE_STANDBY, 3)
    assert px4.decode_mode(through_the_wire(msg).custom_mode) == (main, sub)


def test_enum_names_come_from_pymavlink():
    states = px4.enum_names("MAV_STATE")
    assert states[mavlink.MAV_STATE_STANDBY] == "standby" and states[mavlink.MAV_STATE_CRITICAL] == "critical"
    assert px4.enum_names("MAV_LANDED_STATE")[mavlink.MAV_LANDED_STATE_ON_GROUND] == "on_ground"
    assert "enum_end" not in states.values()


@PROPERTY
@given(value=st.integers(-2**31, 2**31 - 1))
def test_integer_parameters_travel_byte_wise(value):
    bits = value & 0xFFFFFFFF
    # a signalling-NaN bit pattern (exponent all ones, quiet bit clear) is quieted by any float32 -> Python float
    # conversion, pymavlink's included: no PX4 parameter holds one (they are 2139095041..2143289343 and
    # -8388607..-4194305), and no Python station could carry them
    assume(not (bits & 0x7F800000 == 0x7F800000 and bits & 0x007FFFFF and not bits & 0x00400000))
    raw = px4.encode_param(value, is_int=True)
    assert struct.pack("<f", raw) == struct.pack("<i", value)  # the float's four bytes are the int32's
    got = through_the_wire(mavlink.MAVLink_param_value_message(b"SYS_AUTOSTART", raw, px4.param_type(True), 20, 3))
    assert got.param_type in px4.INT_PARAM_TYPES
    decoded = px4.decode_param(got.param_value, got.param_type in px4.INT_PARAM_TYPES)
    assert decoded == value and isinstance(decoded, int)  # SYS_AUTOSTART 4901, not 4901.0, in the API


@PROPERTY
@given(value=st.floats(-1e6, 1e6, width=32))
def test_float_parameters_travel_as_floats(value):
    msg = mavlink.MAVLink_param_value_message(b"COM_OF_LOSS_T", px4.encode_param(value, False), px4.param_type(False),
                                              20, 0)
    got = through_the_wire(msg)
    assert got.param_type not in px4.INT_PARAM_TYPES
    assert px4.decode_param(got.param_value, False) == value  # float32 in, float32 out: exact


def test_signing_epoch_key_and_timestamp_with_numbers():
    assert px4.SIGNING_EPOCH == 1420070400  # 2015-01-01T00:00:00Z in Unix seconds
    assert px4.signing_timestamp(1420070400 + 1.0) == 100_000  # 10 us units
    hex_key = "00112233445566778899aabbccddeeff" * 2
    assert px4.signing_key(hex_key) == bytes.fromhex(hex_key)
    assert px4.signing_key("correct horse") == hashlib.sha256(b"correct horse").digest()
    assert px4.signing_key("abcd") == hashlib.sha256(b"abcd").digest()  # hex, but not 32 bytes: a passphrase


def test_a_signed_message_passes_only_with_the_same_key():
    key = px4.signing_key("formation")
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sender.signing.secret_key, sender.signing.sign_outgoing = key, True
    sender.signing.timestamp = px4.signing_timestamp(1.7e9)
    for secret, accepted in (("formation", True), ("other", False)):
        receiver = mavlink.MAVLink(None)
        receiver.signing.secret_key = px4.signing_key(secret)
        receiver.robust_parsing = True
        msg = mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)
        got = through_the_wire(msg, sender, receiver)
        assert (got is not None and got.get_type() == "HEARTBEAT") == accepted


@PROPERTY
@given(text=st.text(st.characters(min_codepoint=32, max_codepoint=126), min_size=0, max_size=400),
       chunk_id=st.integers(1, 65535))
def test_statustext_round_trip_through_pymavlink(text, chunk_id):
    chunks = px4.split_statustext(text, chunk_id)
    assert all(len(c) <= px4.STATUSTEXT_LENGTH for c, _, _ in chunks)
    assert [seq for _, _, seq in chunks] == list(range(len(chunks)))
    sender, receiver = mavlink.MAVLink(None, srcSystem=1, srcComponent=1), mavlink.MAVLink(None)
    joiner = px4.StatustextJoiner()
    done = []
    for c, i, seq in chunks:
        got = through_the_wire(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, c, i, seq), sender,
                               receiver)
        done.append(joiner.add(got.text, got.id, got.chunk_seq, 0.0, "tag"))
    assert done[-1] == [("tag", text)] and all(d == [] for d in done[:-1])
    assert joiner.flush() == []


def test_statustext_chunking_with_numbers():
    assert px4.split_statustext("short", 7) == [(b"short", 0, 0)]  # one message, id 0
    assert px4.split_statustext("x" * 50, 7) == [(b"x" * 50, 0, 0)]
    long = px4.split_statustext("y" * 120, 7)
    assert [(len(c), i, s) for c, i, s in long] == [(50, 7, 0), (50, 7, 1), (20, 7, 2)]
    exact = px4.split_statustext("z" * 100, 9)  # fills its chunks: an empty one ends it
    assert [(len(c), i, s) for c, i, s in exact] == [(50, 9, 0), (50, 9, 1), (0, 9, 2)]


def _px4_says(joiner, chunks, now=0.0):
    """Each (text, id, chunk_seq) through pymavlink's encoder and parser into ``joiner``; the texts completed."""
    sender, receiver = mavlink.MAVLink(None, srcSystem=1, srcComponent=1), mavlink.MAVLink(None)
    done = []
    for text, i, seq in chunks:
        got = through_the_wire(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, text.encode(), i, seq),
                               sender, receiver)
        done += [t for _, t in joiner.add(got.text, got.id, got.chunk_seq, now)]
    return done


def test_statustext_joined_as_px4_sends_it():
    """PX4 SITL's own chunks (observed): one id a text, counted from 0; no empty chunk after a full one; a tab
    at the end of a text that is also an event."""
    joiner = px4.StatustextJoiner()
    assert _px4_says(joiner, [("[logger] ./log/2026-12-16/18_29_24.ulg\t", 0, 0)]) == [
        "[logger] ./log/2026-12-16/18_29_24.ulg"]  # PX4's first text on a link has id 0
    first = "Arming denied: Resolve system health failures firs"
    assert len(first) == 50
    assert _px4_says(joiner, [(first, 1, 0)]) == []  # a full chunk: more may follow
    assert _px4_says(joiner, [("t\t", 1, 1)]) == ["Arming denied: Resolve system health failures first"]
    rtl = "RTL: start return at 492 m (4 m above destination)"
    assert _px4_says(joiner, [(rtl, 6, 0), ("\t", 6, 1), ("RTL: land at destination\t", 7, 0)]) == [
        rtl, "RTL: land at destination"]  # the tab alone in a chunk of its own
    # a text of exactly 50 bytes ends with its only chunk: the next text (another id) completes it ...
    exact = "x" * 50
    assert _px4_says(joiner, [(exact, 8, 0), ("Landing detected\t", 9, 0)]) == [exact, "Landing detected"]
    # ... and so does a gap of CHUNK_WAIT (0.5 s) with nothing else from the vehicle
    assert _px4_says(joiner, [(exact, 10, 0)], now=100.0) == []
    assert joiner.flush(100.0 + 0.49) == [] and joiner.flush(100.0 + 0.5) == [(None, exact)]
    # a continuation that does not follow (a lost chunk, a wrapped id) ends the held text and starts anew
    assert _px4_says(joiner, [("a" * 50, 11, 0), ("c", 11, 2), ("d", 12, 1)]) == ["a" * 50, "c", "d"]
    # the simulator's form: an empty chunk after full ones
    assert _px4_says(joiner, [("b" * 50, 13, 0), ("b" * 50, 13, 1), ("", 13, 2)]) == ["b" * 100]
    assert joiner.flush() == []


def test_gcs_link_texts_are_recognised():
    for text in ("Connection to ground station lost", "GCS connection regained", "Data link regained"):
        assert px4.is_link_text(text)
    for text in ("Failsafe activated", "RTL: start return at 492 m (4 m above destination)", "No offboard signal"):
        assert not px4.is_link_text(text)
