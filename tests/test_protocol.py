"""quadpf/protocol.py: CRC, frame encoding, the streaming decoder and response helpers.

The CRC is checked against its catalogue check value and against ``binascii.crc_hqx``
(the same polynomial, MSB first, with init 0xFFFF), an independent implementation.
"""
import binascii
import random

import pytest
from common import random_frames

from quadpf import protocol as p


def test_crc16_check_value_and_reference():
    assert p.crc16(b"123456789") == 0x29B1
    assert p.crc16(b"") == 0xFFFF
    rng = random.Random(0)
    for n in [1, 2, 7, 64, 300]:
        data = rng.randbytes(n)
        assert p.crc16(data) == binascii.crc_hqx(data, 0xFFFF)
        # continuing a CRC over a split equals the whole
        assert p.crc16(data[n // 2:], p.crc16(data[:n // 2])) == p.crc16(data)
    assert p.crc16(bytearray(b"123456789")) == p.crc16(memoryview(b"123456789")) == 0x29B1


def test_encode_frame_layout():
    assert p.encode_frame(p.CMD_STATUS) == bytes([0xA5, 0x01, 0x00, 0x00]) + \
        p.crc16(b"\x01\x00\x00").to_bytes(2, "little")
    payload = bytes(k % 256 for k in range(300))
    frame = p.encode_frame(0x7E, payload)
    assert frame[0] == p.SYNC and frame[1] == 0x7E
    assert frame[2:4] == (300).to_bytes(2, "little") and frame[4:-2] == payload
    assert int.from_bytes(frame[-2:], "little") == p.crc16(frame[1:-2])
    assert len(frame) == len(payload) + p.OVERHEAD
    assert len(p.encode_frame(0, bytes(p.MAX_PAYLOAD))) == p.MAX_PAYLOAD + p.OVERHEAD


@pytest.mark.parametrize("call,exc,match", [
    (lambda: p.encode_frame(256), ValueError, "cmd"),
    (lambda: p.encode_frame(-1), ValueError, "cmd"),
    (lambda: p.encode_frame(True), TypeError, "cmd"),
    (lambda: p.encode_frame(1.0), TypeError, "cmd"),
    (lambda: p.encode_frame(1, "text"), TypeError, "bytes-like"),
    (lambda: p.encode_frame(1, [1, 2]), TypeError, "bytes-like"),
    (lambda: p.encode_frame(1, bytes(65536)), ValueError, "65536 bytes"),
    (lambda: p.crc16("123"), TypeError, "bytes-like"),
    (lambda: p.crc16(b"", 0x10000), ValueError, "crc"),
    (lambda: p.FrameDecoder(65536), ValueError, "max_payload"),
    (lambda: p.FrameDecoder(None), TypeError, "max_payload"),
    (lambda: p.FrameDecoder().feed("abc"), TypeError, "bytes-like"),
    (lambda: p.encode_response(0x7F, 0), ValueError, "request_cmd"),
    (lambda: p.encode_response(1, 256), ValueError, "status"),
])
def test_argument_errors(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_constants():
    assert (p.CMD_STATUS, p.CMD_LOAD_PARTICLES, p.CMD_SET_MEASUREMENT, p.CMD_RUN,
            p.CMD_READ_RESULTS, p.CMD_READ_SUMMARY) == (1, 2, 3, 4, 5, 6)
    assert p.STATUS_NAMES == {0: "OK", 1: "BAD_CRC", 2: "BAD_LENGTH", 3: "TRUNCATED",
                              4: "UNKNOWN_CMD", 5: "BAD_ARGUMENT", 6: "BUSY"}
    assert all(getattr(p, f"STATUS_{name}") == code for code, name in p.STATUS_NAMES.items())
    assert all(getattr(p, f"CMD_{name}") == code for code, name in p.CMD_NAMES.items())
    assert p.ERROR_CMD == 0xFF and p.RESPONSE_FLAG == 0x80


def chunks(rng, data):
    """``data`` cut at random points, empty chunks included."""
    cuts = sorted(rng.randrange(len(data) + 1) for _ in range(len(data) // 3))
    return [data[a:b] for a, b in zip([0] + cuts, cuts + [len(data)])]


def test_decoder_round_trip_any_chunking():
    rng = random.Random(1)
    frames = random_frames(rng, 200, 40)
    stream = b"".join(p.encode_frame(c, d) for c, d in frames)
    for trial in range(3):
        dec = p.FrameDecoder()
        got = [f for chunk in chunks(rng, stream) for f in dec.feed(chunk)]
        assert got == frames and dec.pending == 0
        assert all(isinstance(f, p.Frame) and isinstance(f.payload, bytes) for f in got)
    cmd, payload = p.decode_frame(p.encode_frame(9, b"xyz"))
    assert (cmd, payload) == (9, b"xyz")


def test_decoder_bad_crc_names_both_values_and_resyncs():
    good = p.encode_frame(3, b"abc")
    bad = bytearray(good)
    bad[5] ^= 0x10
    dec = p.FrameDecoder()
    with pytest.raises(p.ProtocolError, match=r"bad crc: expected 0x[0-9a-f]{4}, got "
                       f"{p.crc16(good[1:-2]):#06x}") as info:
        dec.feed(bytes(bad))
    assert info.value.status == p.STATUS_BAD_CRC and dec.pending == 0
    assert dec.feed(good) == [(3, b"abc")]
    # a bad CRC in the CRC bytes themselves
    bad = bytearray(good)
    bad[-1] ^= 1
    with pytest.raises(p.ProtocolError, match="bad crc") as info:
        p.decode_frame(bytes(bad))
    assert f"expected {p.crc16(good[1:-2]):#06x}" in str(info.value)


def test_decoder_faults_in_stream_order():
    rng = random.Random(2)
    f1, f2, f3 = (p.encode_frame(c, d) for c, d in random_frames(rng, 3, 40))
    bad = bytearray(p.encode_frame(4, b"\x01\x02"))
    bad[4] ^= 0x80
    dec = p.FrameDecoder()
    # one feed with good, bad, garbage, good: the good one first, then the faults
    assert dec.feed(f1 + bytes(bad) + b"\x00\x11" + f2) == [p.decode_frame(f1)]
    with pytest.raises(p.ProtocolError, match="bad crc"):
        dec.feed()
    with pytest.raises(p.ProtocolError, match=r"bad sync: expected 0xA5, got 0x00 \(2 byte"):
        dec.feed(f3)
    assert dec.feed() == [p.decode_frame(f2), p.decode_frame(f3)]
    assert dec.pending == 0


def test_decoder_bad_length_resyncs_at_next_sync():
    dec = p.FrameDecoder(max_payload=8)
    big = p.encode_frame(2, bytes(9))
    with pytest.raises(p.ProtocolError, match="bad length: cmd 0x02 says 9 payload bytes, "
                       "at most 8") as info:
        dec.feed(big + p.encode_frame(5, b"ok"))
    assert info.value.status == p.STATUS_BAD_LENGTH
    # the rest of the big frame (zeros, no 0xA5 in it) is reported once as garbage
    with pytest.raises(p.ProtocolError, match="bad sync"):
        dec.feed()
    assert dec.feed() == [(5, b"ok")]
    assert p.FrameDecoder(8).feed(p.encode_frame(2, bytes(8))) == [(2, bytes(8))]


def test_decoder_flush_reports_partial_frame():
    dec = p.FrameDecoder()
    frame = p.encode_frame(1, b"hello")
    assert dec.feed(frame[:7]) == [] and dec.pending == 7
    with pytest.raises(p.ProtocolError, match="truncated frame: 7 byte") as info:
        dec.flush()
    assert info.value.status == p.STATUS_TRUNCATED and dec.pending == 0
    dec.flush()  # nothing buffered: no error
    assert dec.feed(frame) == [(1, b"hello")]
    dec.feed(frame[:3])
    dec.reset()
    assert dec.pending == 0


@pytest.mark.parametrize("data,match", [
    (b"", "no frame"),
    (p.encode_frame(1, b"ab")[:-1], "truncated"),
    (p.encode_frame(1, b"ab") + b"\x00", "1 byte.s. after the frame"),
    (p.encode_frame(1) * 2, "6 byte.s. after the frame"),
    (b"\x5a" + p.encode_frame(1)[1:], "bad sync"),
])
def test_decode_frame_exactly_one(data, match):
    with pytest.raises(p.ProtocolError, match=match):
        p.decode_frame(data)


def test_every_single_bit_flip_is_caught():
    frame = p.encode_frame(p.CMD_SET_MEASUREMENT, bytes([0x10, 0x20, 0x30, 0x40]))
    for pos in range(len(frame)):
        for bit in range(8):
            bad = bytearray(frame)
            bad[pos] ^= 1 << bit
            with pytest.raises(p.ProtocolError):
                p.decode_frame(bytes(bad), max_payload=16)


def test_responses():
    frame = p.encode_response(p.CMD_RUN, p.STATUS_OK, b"\x07\x08")
    assert p.decode_frame(frame) == (p.CMD_RUN | 0x80, b"\x00\x07\x08")
    assert p.parse_response(p.decode_frame(frame), p.CMD_RUN) == (p.STATUS_OK, b"\x07\x08")
    err = p.decode_frame(p.encode_response(p.ERROR_CMD, p.STATUS_BAD_CRC))
    assert err == (0xFF, b"\x01")
    assert p.parse_response(err, p.CMD_STATUS) == (p.STATUS_BAD_CRC, b"")
    with pytest.raises(p.ProtocolError, match="answers neither request 0x01"):
        p.parse_response(p.decode_frame(frame), p.CMD_STATUS)
    with pytest.raises(p.ProtocolError, match="no status byte"):
        p.parse_response((0x81, b""), p.CMD_STATUS)
    with pytest.raises(p.ProtocolError, match="unknown status 200"):
        p.parse_response((0x81, b"\xc8"), p.CMD_STATUS)
