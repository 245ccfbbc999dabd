"""Host link protocol: the frame format, its CRC and the command and status codes.

This module is the host-side codec (pure Python) of the wire format that ``hdl/wire.py``
defines (the constants and codes come from there); the board's side is
``hdl/framing.py`` (``FrameReceiver``, ``FrameTransmitter``) over ``hdl/uart.py`` (8N1).

Frame
-----
Every message, in both directions, is one frame::

    0xA5 | cmd u8 | len u16 LE | payload (len bytes) | crc u16 LE

* ``0xA5`` is the sync byte; it is not covered by the CRC.
* ``len`` is the number of payload bytes, 0..65535 by the format; the board accepts at
  most its configured maximum payload.
* ``crc`` is CRC-16/CCITT-FALSE (polynomial 0x1021, init 0xFFFF, MSB first, not
  reflected, xorout 0) over ``cmd``, the two ``len`` bytes and the payload, sent low
  byte first (``binascii.crc_hqx(data, 0xFFFF)``).  Check value:
  ``crc16(b"123456789") == 0x29B1``.

Requests and responses
----------------------
The host sends one request and waits for its response before sending the next one.
Request commands are 0x00..0x7E.  A response is a frame whose ``cmd`` is the request's
``cmd | 0x80`` and whose payload starts with a status byte, followed by the command's
data.  A frame the board could not parse is answered with ``cmd = 0xFF`` and the
one-byte payload ``[status]``.

The codes are ``hdl.wire.Status`` and ``hdl.wire.Command`` (here as ints:
``STATUS_OK``, ``CMD_STATUS``, ..., with ``STATUS_NAMES`` and ``CMD_NAMES``).

The payload layout of each command is defined in ``hdl/wire.py``.

How the board receives
----------------------
* Outside a frame, bytes other than 0xA5 are ignored.
* A gap longer than the board's timeout inside a frame ends it: ``TRUNCATED``.
* ``len`` above the maximum payload: ``BAD_LENGTH`` at once, then the board ignores
  every byte until the line has been idle for the timeout (it cannot know where the
  frame ends), so wait at least that long before the next request.
* A CRC mismatch: ``BAD_CRC``; the board looks for the next 0xA5 right after the frame.
* From a good frame until it has executed it, the board ignores (and counts) incoming
  bytes: that is why the host waits for each response.
"""
import binascii
from typing import NamedTuple

from hdl.wire import ERROR_CMD, MAX_PAYLOAD, OVERHEAD, RESPONSE_FLAG, SYNC, Command, Status

__all__ = [
    "SYNC", "RESPONSE_FLAG", "ERROR_CMD", "MAX_PAYLOAD", "OVERHEAD",
    "CMD_STATUS", "CMD_LOAD_PARTICLES", "CMD_SET_MEASUREMENT", "CMD_RUN",
    "CMD_READ_RESULTS", "CMD_READ_SUMMARY", "CMD_SET_TABLE", "CMD_NAMES",
    "STATUS_OK", "STATUS_BAD_CRC", "STATUS_BAD_LENGTH", "STATUS_TRUNCATED",
    "STATUS_UNKNOWN_CMD", "STATUS_BAD_ARGUMENT", "STATUS_BUSY", "STATUS_NAMES",
    "ProtocolError", "Frame", "crc16", "encode_frame", "decode_frame", "FrameDecoder",
    "encode_response", "parse_response",
]

# The codes under their host names (the values are hdl.wire's enums).
CMD_STATUS = Command.STATUS.value
CMD_LOAD_PARTICLES = Command.LOAD_PARTICLES.value
CMD_SET_MEASUREMENT = Command.SET_MEASUREMENT.value
CMD_RUN = Command.RUN.value
CMD_READ_RESULTS = Command.READ_RESULTS.value
CMD_READ_SUMMARY = Command.READ_SUMMARY.value
CMD_SET_TABLE = Command.SET_TABLE.value
CMD_NAMES = {c.value: c.name for c in Command}

STATUS_OK = Status.OK.value
STATUS_BAD_CRC = Status.BAD_CRC.value
STATUS_BAD_LENGTH = Status.BAD_LENGTH.value
STATUS_TRUNCATED = Status.TRUNCATED.value
STATUS_UNKNOWN_CMD = Status.UNKNOWN_CMD.value
STATUS_BAD_ARGUMENT = Status.BAD_ARGUMENT.value
STATUS_BUSY = Status.BUSY.value
STATUS_NAMES = {s.value: s.name for s in Status}


class ProtocolError(ValueError):
    """A malformed frame or response.

    ``status`` is the status code the fault corresponds to (``STATUS_BAD_CRC``,
    ``STATUS_BAD_LENGTH``, ``STATUS_TRUNCATED``), or None (bad sync byte, malformed
    response).
    """

    def __init__(self, message, status=None):
        super().__init__(message)
        self.status = status


class Frame(NamedTuple):
    """One decoded frame; unpacks as ``cmd, payload``."""
    cmd: int
    payload: bytes


def _as_bytes(data, name):
    if isinstance(data, str) or not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"{name} must be bytes-like, not {type(data).__name__}")
    return bytes(data)


def _check_byte(name, value, hi=0xFF):
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an integer, not {value!r}")
    if not 0 <= value <= hi:
        raise ValueError(f"{name} must be in 0..{hi:#04x}, not {value:#x}")


def _check_max_payload(max_payload):
    if isinstance(max_payload, bool) or not isinstance(max_payload, int):
        raise TypeError(f"max_payload must be an integer, not {max_payload!r}")
    if not 0 <= max_payload <= MAX_PAYLOAD:
        raise ValueError(f"max_payload must be in 0..{MAX_PAYLOAD}, not {max_payload}")


def crc16(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE of ``data``; pass a previous result as ``crc`` to continue."""
    data = _as_bytes(data, "data")
    _check_byte("crc", crc, 0xFFFF)
    return binascii.crc_hqx(data, crc)


def encode_frame(cmd, payload=b""):
    """The frame ``0xA5 | cmd | len LE | payload | crc LE`` as bytes."""
    _check_byte("cmd", cmd)
    payload = _as_bytes(payload, "payload")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload is {len(payload)} bytes, at most {MAX_PAYLOAD} fit a frame")
    body = bytes([cmd]) + len(payload).to_bytes(2, "little") + payload
    return bytes([SYNC]) + body + crc16(body).to_bytes(2, "little")


class FrameDecoder:
    """Streaming decoder: ``feed`` it bytes as they arrive, get complete frames back.

    Errors are raised as :class:`ProtocolError` in stream order: a ``feed`` call returns
    the frames that precede the first fault in its input and leaves the fault buffered,
    so the next call (``feed(b"")`` will do) raises it.  After a fault decoding goes on
    as the board does: a bad CRC drops the frame as delimited by its ``len``; a bad sync
    byte or a ``len`` above ``max_payload`` drops bytes up to the next 0xA5.  Call
    :meth:`flush` when the line has gone idle (a read timeout) to report a partial frame.
    """

    def __init__(self, max_payload=MAX_PAYLOAD):
        _check_max_payload(max_payload)
        self.max_payload = max_payload
        self._buf = bytearray()

    @property
    def pending(self):
        """Bytes buffered: a partial frame, or a fault not raised yet."""
        return len(self._buf)

    def feed(self, data=b""):
        """Add ``data``; return the list of :class:`Frame` completed, in order."""
        self._buf += _as_bytes(data, "data")
        frames = []
        while True:
            result, used = self._scan()
            if result is None:
                return frames
            if isinstance(result, ProtocolError):
                if frames:
                    return frames  # the fault stays buffered for the next call
                del self._buf[:used]
                raise result
            del self._buf[:used]
            frames.append(result)

    def flush(self):
        """The line is idle: raise ``TRUNCATED`` for a buffered partial frame, dropping it."""
        frames = self.feed()
        if frames:
            raise ProtocolError(f"{len(frames)} frame(s) not collected before flush()")
        if self._buf:
            n = len(self._buf)
            self._buf.clear()
            raise ProtocolError(f"truncated frame: {n} byte(s) received, then the line "
                                "went idle", STATUS_TRUNCATED)

    def reset(self):
        """Drop everything buffered."""
        self._buf.clear()

    def _scan(self):
        """``(result, n)``: the first frame or fault in the buffer and the bytes it spans;
        ``(None, 0)`` if more bytes are needed."""
        buf = self._buf
        if not buf:
            return None, 0
        if buf[0] != SYNC:
            n = buf.find(SYNC)
            n = len(buf) if n < 0 else n
            return ProtocolError(f"bad sync: expected 0xA5, got {buf[0]:#04x} "
                                 f"({n} byte(s) skipped)"), n
        if len(buf) < 4:
            return None, 0
        cmd, length = buf[1], int.from_bytes(buf[2:4], "little")
        if length > self.max_payload:
            return ProtocolError(f"bad length: cmd {cmd:#04x} says {length} payload bytes, "
                                 f"at most {self.max_payload} allowed",
                                 STATUS_BAD_LENGTH), 1
        total = length + OVERHEAD
        if len(buf) < total:
            return None, 0
        expected = crc16(bytes(buf[1:total - 2]))
        got = int.from_bytes(buf[total - 2:total], "little")
        if got != expected:
            return ProtocolError(f"bad crc: expected {expected:#06x}, got {got:#06x} "
                                 f"(cmd {cmd:#04x}, len {length})", STATUS_BAD_CRC), total
        return Frame(cmd, bytes(buf[4:total - 2])), total


def decode_frame(data, max_payload=MAX_PAYLOAD):
    """The one :class:`Frame` that ``data`` must be exactly; ProtocolError otherwise."""
    decoder = FrameDecoder(max_payload)
    frames = decoder.feed(data)
    if not frames:
        decoder.flush()  # raises TRUNCATED (empty input included)
        raise ProtocolError("no frame in 0 bytes", STATUS_TRUNCATED)
    if len(frames) > 1 or decoder.pending:
        raise ProtocolError(f"{len(data) - OVERHEAD - len(frames[0].payload)} byte(s) "
                            "after the frame")
    return frames[0]


def encode_response(request_cmd, status, data=b""):
    """The response frame to ``request_cmd``: ``cmd | 0x80``, payload ``[status] + data``.

    ``request_cmd = ERROR_CMD`` gives the error response to an unparseable frame.
    """
    _check_byte("request_cmd", request_cmd)
    if request_cmd > 0x7E and request_cmd != ERROR_CMD:
        raise ValueError(f"request_cmd must be in 0x00..0x7e or ERROR_CMD (0xff), "
                         f"not {request_cmd:#04x}")
    _check_byte("status", status)
    data = _as_bytes(data, "data")
    return encode_frame(request_cmd | RESPONSE_FLAG, bytes([status]) + data)


def parse_response(frame, request_cmd):
    """``(status, data)`` of the response ``frame`` to ``request_cmd``.

    Accepts the response proper (``cmd = request_cmd | 0x80``) and the error response
    (``cmd = 0xFF``); raises ProtocolError for any other cmd, an empty payload or an
    unknown status code.
    """
    cmd, payload = frame
    _check_byte("request_cmd", request_cmd, 0x7E)
    if cmd not in (request_cmd | RESPONSE_FLAG, ERROR_CMD):
        raise ProtocolError(f"response cmd {cmd:#04x} answers neither request "
                            f"{request_cmd:#04x} (expected {request_cmd | RESPONSE_FLAG:#04x}) "
                            f"nor is an error response ({ERROR_CMD:#04x})")
    if not payload:
        raise ProtocolError(f"response {cmd:#04x} has no status byte")
    if payload[0] not in STATUS_NAMES:
        raise ProtocolError(f"response {cmd:#04x} has unknown status {payload[0]}")
    return payload[0], bytes(payload[1:])
