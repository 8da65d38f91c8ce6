"""The serial protocol: CRC and COBS against published references, message
round trips, and the stream decoder under corruption (hypothesis)."""

import dataclasses
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tsa_jax.hil import protocol as P


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE, bit by bit (an independent reference)."""
    crc = 0xFFFF
    for byte in data:
        for bit in range(7, -1, -1):
            top = (crc >> 15) & 1
            crc = (crc << 1) & 0xFFFF
            if top ^ ((byte >> bit) & 1):
                crc ^= 0x1021
    return crc


def test_crc_check_value():
    # The catalogue's check value for CRC-16/CCITT-FALSE.
    assert P.crc16_ccitt(b"123456789") == 0x29B1
    assert crc_bitwise(b"123456789") == 0x29B1


@given(st.binary(max_size=80))
def test_crc_matches_bitwise_reference(data):
    assert P.crc16_ccitt(data) == crc_bitwise(data)


# Wikipedia's COBS examples (delimiter not included).
SEQ = bytes(range(1, 255))
COBS_VECTORS = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (SEQ, b"\xff" + SEQ),
    (b"\x00" + SEQ, b"\x01\xff" + SEQ),
    (SEQ + b"\xff", b"\xff" + SEQ + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize("raw,enc", COBS_VECTORS)
def test_cobs_reference_vectors(raw, enc):
    assert P.cobs_encode(raw) == enc
    assert P.cobs_decode(enc) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254 + 1
    assert P.cobs_decode(enc) == data


@pytest.mark.parametrize("bad", [b"\x05\x11\x22", b"\x02\x00", b"\x00"])
def test_cobs_decode_rejects_malformed(bad):
    with pytest.raises(P.CobsError):
        P.cobs_decode(bad)


def test_published_vectors():
    # hil/PROTOCOL.md's test vectors.
    assert P.payload(P.Command(1500), 7, 0).hex(" ") == "04 07 00 00 00 00 00 dc 05 43 6a"
    assert P.encode(P.Hello(1), 7, 0).hex(" ") == "03 01 07 01 01 01 01 04 01 7f 88 00"
    assert P.encode(P.Sample(), 7, 0).hex(" ") == "03 05 07 01 01 01 01 03 40 28 00"
    assert P.encode(P.Refused(1, 2), 0, 0).hex(" ") == "02 84 01 01 01 01 01 05 01 02 28 5c 00"


def test_crc_of_whole_payload_is_zero():
    # The CRC is sent big-endian: the residue over payload + CRC is zero.
    assert P.crc16_ccitt(P.payload(P.Command(-1234), 9, 77)) == 0


# --- messages ----------------------------------------------------------------------

i16, u16 = st.integers(-(2**15), 2**15 - 1), st.integers(0, 2**16 - 1)
i32, u32 = st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1)
u8 = st.integers(0, 255)
ascii_id = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=P.FIRMWARE_ID_MAX)

MESSAGES = st.one_of(
    st.builds(P.Hello, u8),
    st.just(P.Arm()),
    st.just(P.Disarm()),
    st.builds(P.Command, i16),
    st.just(P.Sample()),
    st.builds(P.Config, i32, u16, u32),
    st.builds(P.Home, i32, i32),
    st.builds(P.Ready, u8, u16, u32, u16, u16, u16, u16, u16, ascii_id),
    st.builds(P.Ack, u8, u16, u8, u16),
    st.builds(P.Telemetry, i32, i32, i32, i32, i16, u16, u16, u16, u16),
    st.builds(P.Refused, u8, u8),
)


@given(MESSAGES, u16, u32)
def test_message_round_trip(msg, seq, time_us):
    wire = P.encode(msg, seq, time_us)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    assert len(wire) <= P.MAX_ENCODED + 1
    frame = P.decode(wire)
    assert frame == P.Frame(msg, seq, time_us)


def test_every_type_registered_once():
    assert sorted(P.MESSAGES) == sorted(int(t) for t in P.MsgType)


def test_encode_rejects_out_of_range_fields():
    with pytest.raises(ValueError, match="COMMAND"):
        P.encode(P.Command(40000), 0)
    with pytest.raises(ValueError, match="CONFIG"):
        P.encode(P.Config(1, -1, 1), 0)


def test_unknown_type_and_wrong_length_keep_the_header():
    body = P.HEADER.pack(0x42, 5, 6)
    with pytest.raises(P.UnknownTypeError) as e:
        P.decode_payload(body + struct.pack(">H", P.crc16_ccitt(body)))
    assert e.value.header == (0x42, 5, 6)
    body = P.HEADER.pack(P.MsgType.COMMAND, 8, 9) + b"\x01\x02\x03"  # 3 field bytes, not 2
    with pytest.raises(P.LengthError) as e:
        P.decode_payload(body + struct.pack(">H", P.crc16_ccitt(body)))
    assert e.value.header == (P.MsgType.COMMAND, 8, 9)


def test_bad_crc_has_no_header():
    wire = bytearray(P.payload(P.Command(100), 1, 2))
    wire[7] ^= 0x01
    with pytest.raises(P.CrcError) as e:
        P.decode_payload(bytes(wire))
    assert e.value.header is None


# --- the stream decoder ------------------------------------------------------------


def test_decoder_across_chunks_and_empty_frames():
    frames = [P.encode(P.Command(k * 100), k, k) for k in range(5)]
    stream = b"\0\0" + b"".join(frames)
    dec = P.Decoder()
    got = []
    for k in range(0, len(stream), 3):  # three bytes at a time
        got += dec.feed(stream[k : k + 3])
    assert [f.msg.u_mV for f in got] == [0, 100, 200, 300, 400]
    assert dec.dropped == 0


def test_decoder_overlong_frame_dropped_then_resyncs():
    good = P.encode(P.Sample(), 3, 0)
    dec = P.Decoder()
    assert dec.feed(b"\x07" * 200) == []
    assert dec.feed(b"\x07" * 200 + b"\0" + good) == [P.decode(good)]
    assert dec.errors == {"LengthError": 1}


def test_decoder_garbage_before_first_delimiter():
    good = P.encode(P.Command(-5), 1, 0)
    dec = P.Decoder()
    assert dec.feed(b"\x13\x37\xff" + good[3:]) == []  # a frame joined mid-way
    assert dec.feed(good) == [P.decode(good)]
    assert dec.dropped == 1


frame_lists = st.lists(st.tuples(MESSAGES, u16), min_size=1, max_size=12)


# derandomize: a corrupted frame passes a 16-bit CRC with probability 2**-16, so a
# fresh random draw of ~1000 corrupted frames would fail now and then by design.
@settings(max_examples=300, deadline=None, derandomize=True)
@given(frame_lists, st.data())
def test_decoder_under_corruption_never_invents_and_resyncs(msgs, data):
    """Corrupt arbitrary bytes of a stream of frames (replacing, zeroing,
    deleting, inserting). The decoder must return only frames that were sent,
    in order, and every frame untouched by corruption, whose preceding delimiter
    is untouched too, must come out."""
    wires = [P.encode(m, seq, 1000 * k) for k, (m, seq) in enumerate(msgs)]
    originals = [P.decode(w) for w in wires]
    stream = bytearray(b"".join(wires))
    n = len(stream)
    # per-byte corruption plan: position -> operation
    positions = data.draw(st.sets(st.integers(0, n - 1), max_size=6))
    ops = {p: data.draw(st.sampled_from(["replace", "zero", "delete", "insert"])) for p in positions}
    spans, start = [], 0
    for w in wires:
        spans.append((start, start + len(w)))  # bytes [start, end), delimiter at end - 1
        start += len(w)
    out = bytearray()
    for k in range(n):
        op = ops.get(k)
        if op is None:
            out.append(stream[k])
        elif op == "replace":
            out.append((stream[k] + data.draw(st.integers(1, 255))) % 256)
        elif op == "zero":
            out.append(0)
            if stream[k] == 0:  # a no-op: not a corruption
                ops.pop(k)
        elif op == "delete":
            pass
        else:
            out += bytes([data.draw(st.integers(0, 255))]) + bytes([stream[k]])
    chunk = data.draw(st.integers(1, 50))
    dec = P.Decoder()
    got = []
    for k in range(0, len(out), chunk):
        got += dec.feed(bytes(out[k : k + chunk]))

    # Only frames that were sent, as a subsequence in order.
    it = iter(originals)
    assert all(any(g == o for o in it) for g in got)
    # Every intact frame after an intact delimiter (or at the start) is recovered.
    touched = set(ops)
    for k, (a, b) in enumerate(spans):
        prev_ok = k == 0 or (spans[k - 1][1] - 1) not in touched
        # an insertion at position a puts a byte before this frame: after the
        # previous delimiter, so it corrupts this frame
        if prev_ok and not any(a <= p < b for p in touched):
            assert originals[k] in got


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_decoder_survives_any_bytes(noise):
    dec = P.Decoder()
    frames = dec.feed(noise)
    for f in frames:  # anything it accepts re-encodes to exactly what it read
        assert P.decode(P.encode(f.msg, f.seq, f.time_us)) == f
    good = P.encode(P.Sample(), 1, 2)
    assert dec.feed(b"\0" + good)[-1] == P.decode(good)


def test_frame_dataclasses_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.Command(1).u_mV = 2


def test_fault_names():
    s = P.Status.ARMED | P.Status.FAULT_WATCHDOG | P.Status.FAULT_FORCE
    assert P.fault_names(int(s)) == ["FAULT_WATCHDOG", "FAULT_FORCE"]
    assert P.fault_names(int(P.Status.ARMED | P.Status.RX_ERROR)) == []
