"""The host link's wire format, defined once: the gateware owns it.

Everything that travels between the host and the board is defined here: the frame, the
command and status codes (``amaranth.lib.enum`` enums), and every payload record as an
``amaranth.lib.data`` layout.  The gateware builds its words through these layouts
(``Signal(StatusLayout)``, field by field); the host (``quadpf/protocol.py``,
``quadpf/driver.py``) and the simulation (``sim/``) pack and unpack records through
the same layouts with the one pure-Python codec of this module, :func:`pack_records`
and :func:`unpack_records`.

Frame
-----
Every message, in both directions, is one frame::

    0xA5 | cmd u8 | len u16 LE | payload (len bytes) | crc u16 LE

``0xA5`` (:data:`SYNC`) is not covered by the CRC; ``crc`` is CRC-16/CCITT-FALSE
(``amaranth.lib.crc.catalog.CRC16_CCITT_FALSE``: polynomial 0x1021, init 0xFFFF, MSB
first, not reflected, xorout 0; ``binascii.crc_hqx(data, 0xFFFF)``) over ``cmd``, the two
``len`` bytes and the payload, sent low byte first.  :data:`FrameHeader` is the header
(cmd, len) as the gateware's streams carry it.  A response's cmd is the request's
``cmd | RESPONSE_FLAG`` (:data:`ERROR_CMD` for a request cmd above 0x7E), its payload a
:class:`Status` byte then the command's data.  A frame the receiver rejects (bad CRC,
``len`` above the board's maximum payload, truncated) is answered with cmd
:data:`ERROR_CMD` and the one-byte payload [status] and never executed.

Records
-------
A record of a layout travels *packed*: the layout's bits (field by field at their
offsets, each field two's complement, the first field at bit 0) as one little-endian
integer of ``ceil(size / 8)`` bytes (:func:`record_bytes`), the pad bits at the top zero
(ignored on input).  Particles, the measurement and results are the lane graph's
layouts (:func:`particle_layout`, :func:`meas_layout`, :func:`result_layout` of
``hdl.lane``): 24, 78 and 8 bytes on the closed-form lane, 74, 78 and 8 on the
bisection lane (``P``, ``M``, ``R`` below; ``docs/interfaces.md``'s "Record sizes", which
a test holds to these layouts).

Commands
--------
Checks run in the order given; the first that fails is the status of the response, and
a rejected frame changes nothing (BUSY: a run is in progress).

==================  ===========================  =============================  =================================
command             request payload              response data (OK)             checks (status)
==================  ===========================  =============================  =================================
STATUS (0x01)       (none)                       :data:`StatusLayout`           len = 0 (BAD_LENGTH); answered
                                                                                while busy too
LOAD_PARTICLES      :data:`LoadHeaderLayout`,    :data:`CountLayout` (stored:   len = 4 + k P (BAD_LENGTH); not
(0x02)              then k >= 1 particle         the highest index loaded + 1)  busy (BUSY); start + k <=
                    records                                                     capacity (BAD_ARGUMENT)
SET_MEASUREMENT     a measurement record         (none)                         len = M (BAD_LENGTH); not busy
(0x03)                                                                          (BUSY)
RUN (0x04)          :data:`RunArgsLayout`        (none); the run starts, the    len = 4 (BAD_LENGTH); not busy
                                                 response comes at once: poll   (BUSY); 1 <= count <= stored
                                                 STATUS until busy = 0          (BAD_ARGUMENT)
READ_RESULTS        :data:`ReadArgsLayout`       count result records of the    len = 8 (BAD_LENGTH); not busy
(0x05)                                           last run, from start on        (BUSY); 1 <= count <= (max_payload
                                                                                - 1) // R and start + count <= the
                                                                                last run's count (BAD_ARGUMENT)
READ_SUMMARY        (none)                       :data:`SummaryHeaderLayout`,   len = 0 (BAD_LENGTH); not busy
(0x06)                                           then N_KINDS records of        (BUSY)
                                                 :data:`SummaryKindLayout`
SET_TABLE (0x07)    :data:`LoadHeaderLayout`,    (none)                         len = 4 + k T (BAD_LENGTH); not
                    then k >= 1 entries of the                                  busy (BUSY); start + k <= the
                    loadable table                                              table's size (BAD_ARGUMENT)
                    (:func:`table_entry_layout`,
                    T bytes)
==================  ===========================  =============================  =================================

SET_TABLE writes entries start.. of the lane's loadable table (the cone normaliser's,
``golden.fixed.host.cone_table``: 512 entries of 3 bytes) into every lane; the
noise constants travel in each measurement record. So the noise model is run-time
data: the host loads the table for its noise model after connecting. Any other cmd:
UNKNOWN_CMD.  The summary is the last run's: per kind code 0..15 (15: no
contact) the largest ll of its particles (in ll's units, 2**-10; -2**23 when there are
none), their count, and the counts of those with flag bit 0 (degenerate), 1
(overflow), 2 (far), 3 (unsupported) set.  Padding particles (the last beat's unused
lanes) count nowhere.  ``python -m hdl.wire`` prints every layout's offsets.
"""
import zlib

import numpy as np
from amaranth.hdl import Shape, signed
from amaranth.lib import data, enum

from .lane import meas_layout, particle_layout, result_layout, table_entry_layout

__all__ = [
    "SYNC", "RESPONSE_FLAG", "ERROR_CMD", "MAX_PAYLOAD", "OVERHEAD", "VERSION", "N_KINDS",
    "N_FLAGS", "FEATURE_GENERAL", "Command", "Status", "FrameHeader", "StatusLayout",
    "SummaryHeaderLayout", "SummaryKindLayout", "LoadHeaderLayout", "RunArgsLayout",
    "ReadArgsLayout", "CountLayout", "particle_layout", "meas_layout", "result_layout",
    "table_entry_layout",
    "record_bytes", "response_cmd", "graph_id", "step_link_bytes", "link_particles_per_step",
    "pack_records", "unpack_records",
    "pack_record", "unpack_record", "pack_words", "unpack_words", "describe",
    "STATUS_BYTES", "SUMMARY_HEADER_BYTES", "SUMMARY_KIND_BYTES", "SUMMARY_BYTES",
    "LOAD_HEADER_BYTES",
]

SYNC = 0xA5
RESPONSE_FLAG = 0x80
ERROR_CMD = 0xFF          # the response to a frame that could not be parsed
MAX_PAYLOAD = 0xFFFF      # the most a u16 len can say
OVERHEAD = 6              # sync, cmd, len (2), crc (2)
VERSION = 2               # the status record's protocol version (2: SET_TABLE)
N_KINDS = 16              # kind codes 0..15 (15: no contact)
N_FLAGS = 4               # flag bits counted per kind: degenerate, overflow, far, unsupported
FEATURE_GENERAL = 1 << 0  # features: the general-quadric (bisection) lane


class Command(enum.Enum, shape=8):
    """Request command codes (0x00..0x7E)."""
    STATUS = 0x01
    LOAD_PARTICLES = 0x02
    SET_MEASUREMENT = 0x03
    RUN = 0x04
    READ_RESULTS = 0x05
    READ_SUMMARY = 0x06
    SET_TABLE = 0x07


class Status(enum.Enum, shape=8):
    """The status byte that starts every response's payload."""
    OK = 0            # done; the command's data follows
    BAD_CRC = 1       # the CRC did not match
    BAD_LENGTH = 2    # len above the maximum payload, or wrong for the command
    TRUNCATED = 3     # the line went idle (inter-byte timeout) inside a frame
    UNKNOWN_CMD = 4   # no such command
    BAD_ARGUMENT = 5  # the payload's values are out of range
    BUSY = 6          # the board cannot take this command now


#: The frame header, as ``hdl.framing``'s streams carry it.
FrameHeader = data.StructLayout({"cmd": 8, "len": 16})

#: STATUS's response data (40 bytes).
StatusLayout = data.StructLayout({
    "version": 8,         # VERSION
    "lanes": 8,
    "features": 8,        # FEATURE_GENERAL
    "particle_bytes": 8,  # P
    "meas_bytes": 8,      # M
    "result_bytes": 8,    # R
    "max_payload": 16,    # the largest request payload accepted
    "capacity": 32,       # particles the store holds
    "stored": 32,         # particles loaded: the highest loaded index + 1
    "latency": 16,        # datapath cycles from a particle to its result
    "busy": 8,            # 1 while a run is in progress
    "reserved": 8,        # 0
    "graph_id": 32,       # graph_id(): CRC-32 of the lane graph (not the loadable table's contents)
    "evaluations": 64,    # particles evaluated by completed runs since reset
    "rx_errors": 16,      # receiver faults: bad CRC, bad length, truncated (saturating)
    "rx_dropped": 16,     # bytes dropped while a frame was pending (saturating)
    "rejected": 16,       # requests rejected by the engine: any non-OK status (saturating)
    "line_errors": 16,    # UART framing errors and overruns (saturating)
})

#: READ_SUMMARY's data starts with this (12 bytes) ...
SummaryHeaderLayout = data.StructLayout({
    "run_count": 32,      # particles of the last run
    "evaluations": 64,    # as in STATUS
})

#: ... followed by one of these per kind code 0..N_KINDS-1 (24 bytes each).
SummaryKindLayout = data.StructLayout({
    "max_ll": signed(32),                         # the largest ll; -2**23 if count is 0
    "count": 32,                                  # particles of the kind
    "flag_count": data.ArrayLayout(32, N_FLAGS),  # of those, with flag bit b set
})

#: LOAD_PARTICLES's payload starts with this; the particle records follow.
LoadHeaderLayout = data.StructLayout({"start": 32})
#: RUN's payload.
RunArgsLayout = data.StructLayout({"count": 32})
#: READ_RESULTS's payload.
ReadArgsLayout = data.StructLayout({"start": 32, "count": 32})
#: LOAD_PARTICLES's response data.
CountLayout = data.StructLayout({"stored": 32})


def record_bytes(layout):
    """Bytes of one packed record of ``layout`` (its bits rounded up to bytes)."""
    return -(-data.Layout.cast(layout).size // 8)


STATUS_BYTES = record_bytes(StatusLayout)
SUMMARY_HEADER_BYTES = record_bytes(SummaryHeaderLayout)
SUMMARY_KIND_BYTES = record_bytes(SummaryKindLayout)
SUMMARY_BYTES = SUMMARY_HEADER_BYTES + N_KINDS * SUMMARY_KIND_BYTES
LOAD_HEADER_BYTES = record_bytes(LoadHeaderLayout)


def response_cmd(request_cmd):
    """The cmd of the response to a request's ``request_cmd`` (an int)."""
    return request_cmd | RESPONSE_FLAG if request_cmd < 0x7F else ERROR_CMD


def step_link_bytes(graph, particles, max_payload, send_particles=True):
    """Bytes on the link, both ways, of one filter step of ``particles`` particles as the
    host's driver makes it (``quadpf.driver.Driver.evaluate_regs``): SET_MEASUREMENT,
    LOAD_PARTICLES of every record when ``send_particles`` (none when the board holds
    them already), RUN, one STATUS poll, READ_RESULTS, each frame with its response.
    The least a step needs: more polls while a run is busy add STATUS exchanges."""
    p, m, r = (record_bytes(f(graph)) for f in (particle_layout, meas_layout, result_layout))
    status_ok = OVERHEAD + 1  # a response: status byte, then its data
    per_load = (max_payload - LOAD_HEADER_BYTES) // p
    per_read = (max_payload - 1) // r
    loads = -(-particles // per_load) if send_particles else 0
    reads = -(-particles // per_read)
    total = (OVERHEAD + m + status_ok                                    # SET_MEASUREMENT
             + loads * (OVERHEAD + LOAD_HEADER_BYTES + status_ok + record_bytes(CountLayout))
             + (particles * p if send_particles else 0)
             + OVERHEAD + record_bytes(RunArgsLayout) + status_ok        # RUN
             + OVERHEAD + status_ok + STATUS_BYTES                       # one STATUS poll
             + reads * (OVERHEAD + record_bytes(ReadArgsLayout) + status_ok) + particles * r)
    return total


def link_particles_per_step(graph, baud, rate_hz, max_payload, capacity, send_particles=True):
    """The most particles (at most ``capacity``) a step at ``rate_hz`` can carry over a
    UART at ``baud`` (8N1: 10 bits a byte), ``step_link_bytes``' traffic; 0 when not even
    one fits."""
    budget = baud / 10.0 / rate_hz
    n = 0
    while n < capacity and step_link_bytes(graph, n + 1, max_payload, send_particles) <= budget:
        n += 1
    return n


def graph_id(graph):
    """CRC-32 of a canonical description of ``graph`` (every node's operation, format,
    operands, guard and attributes, a fixed LUT's contents included, a loadable one's
    size only; the outputs): the host
    checks it against the board's to know both evaluate the same datapath."""
    def attr(n, k):
        v = n.attrs[k]
        if k == "table" and n.attrs.get("loadable"):
            return f"loadable[{len(v)}]"  # run-time contents: only the size is the design's
        return repr(v.tolist() if hasattr(v, "tolist") else v)
    lines = []
    for n in graph.nodes:
        attrs = ",".join(f"{k}={attr(n, k)}" for k in sorted(n.attrs))
        guard = -1 if n.guard is None else n.guard.index
        lines.append(f"{n.index}:{n.op.value}:{n.fmt!r}:{[a.index for a in n.args]}:{guard}:"
                     f"{n.name}:{int(n.saturates)}:{attrs}")
    for name, n in graph.outputs.items():
        lines.append(f"out:{name}:{n.index}")
    return zlib.crc32("\n".join(lines).encode())


# -- the codec --------------------------------------------------------------------------
def _leaves(layout):
    """``(name, offset, width, signed, count)`` of each field of a struct layout;
    ``count`` is None for a scalar field, the length for an array of scalars."""
    layout = data.Layout.cast(layout)
    out = []
    for name, field in layout:
        shape = field.shape
        if isinstance(shape, data.ArrayLayout) and \
                not isinstance(shape.elem_shape, data.Layout):
            elem = Shape.cast(shape.elem_shape)
            out.append((name, field.offset, elem.width, elem.signed, shape.length))
        elif isinstance(shape, data.Layout):
            raise TypeError(f"record field {name!r}: nested layouts other than arrays of "
                            f"scalars are not supported ({shape!r})")
        else:
            s = Shape.cast(shape)
            out.append((name, field.offset, s.width, s.signed, None))
        if out[-1][2] > 64:
            raise TypeError(f"record field {name!r}: wider than 64 bits")
    return out


def _bit_positions(offset, width, count):
    return [offset + k * width for k in range(1 if count is None else count)]


def pack_records(layout, columns, n=None):
    """Records of ``layout`` packed (module docstring) as bytes, ``record_bytes`` each.

    ``columns`` maps every field to an integer array (n,) or a Python int (one record);
    an array field (``ArrayLayout`` of scalars) takes (n, length) or, for one record,
    (length,).  Values must fit the field (signed fields two's complement)."""
    nbytes = record_bytes(layout)
    leaves = _leaves(layout)
    cols = {}
    for name, _, width, sgn, count in leaves:
        if name not in columns:
            raise ValueError(f"record field {name!r} is missing")
        v = np.asarray(columns[name])
        v = np.atleast_1d(v) if count is None else np.atleast_2d(v)
        if not np.issubdtype(v.dtype, np.integer):
            raise ValueError(f"record field {name!r} must be integers, not {v.dtype}")
        if count is not None and (v.ndim != 2 or v.shape[1] != count):
            raise ValueError(f"record field {name!r} must have {count} values per record, "
                             f"not shape {v.shape}")
        lo, hi = (-(1 << (width - 1)), (1 << (width - 1)) - 1) if sgn else (0, (1 << width) - 1)
        if v.size and (v.min() < lo or v.max() > hi):
            raise ValueError(f"record field {name!r} has values outside [{lo}, {hi}] "
                             f"({'s' if sgn else 'u'}{width})")
        cols[name] = v.astype(np.int64)  # (a u64 >= 2**63 wraps: the same bits)
    sizes = {(v.shape[0],) if v.ndim == 2 else v.shape for v in cols.values()}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise ValueError(f"record fields must be 1-D arrays of one length, not {sorted(sizes)}")
    rows = next(iter(sizes))[0]
    if n is not None and rows != n:
        raise ValueError(f"expected {n} records, got {rows}")
    bits = np.zeros((rows, nbytes * 8), dtype=np.uint8)
    for name, offset, width, _, count in leaves:
        ramp = np.arange(width)
        v = cols[name].reshape(rows, -1)
        if width < 64:
            v = v & ((1 << width) - 1)
        for k, at in enumerate(_bit_positions(offset, width, count)):
            bits[:, at:at + width] = (v[:, k, None] >> ramp) & 1
    return np.packbits(bits, axis=1, bitorder="little").tobytes()


def unpack_records(layout, data_bytes, n):
    """The inverse of :func:`pack_records`: a dict of int64 arrays (uint64 for an
    unsigned 64-bit field), (n,) per scalar field, (n, length) per array field."""
    nbytes = record_bytes(layout)
    if len(data_bytes) != n * nbytes:
        raise ValueError(f"{len(data_bytes)} bytes are not {n} records of {nbytes} bytes")
    raw = np.frombuffer(bytes(data_bytes), dtype=np.uint8).reshape(n, nbytes)
    bits = np.unpackbits(raw, axis=1, bitorder="little").astype(np.int64)
    out = {}
    for name, offset, width, sgn, count in _leaves(layout):
        ramp = np.arange(width)
        vals = []
        for at in _bit_positions(offset, width, count):
            if width == 64:  # in uint64; a signed field's bits as int64
                v = (bits[:, at:at + width].astype(np.uint64) << ramp.astype(np.uint64)).sum(
                    axis=1, dtype=np.uint64)
                vals.append(v.view(np.int64) if sgn else v)
                continue
            v = (bits[:, at:at + width] << ramp).sum(axis=1)
            if sgn:
                v = np.where(v >= 1 << (width - 1), v - (1 << width), v)
            vals.append(v.astype(np.int64))
        out[name] = vals[0] if count is None else np.stack(vals, axis=1)
    return out


def pack_record(layout, values):
    """One record: ``values`` maps each field to an int (a sequence for an array field)."""
    return pack_records(layout, values, 1)


def unpack_record(layout, data_bytes):
    """One record's fields: ints (lists of ints for array fields)."""
    return {k: v[0].tolist() for k, v in unpack_records(layout, data_bytes, 1).items()}


def pack_words(layout, columns, n=None):
    """:func:`pack_records` as a list of Python ints (one per record, the layout's bits)."""
    nbytes = record_bytes(layout)
    raw = pack_records(layout, columns, n)
    return [int.from_bytes(raw[i:i + nbytes], "little") for i in range(0, len(raw), nbytes)]


def unpack_words(layout, words):
    """The inverse of :func:`pack_words` (bits above the layout's size are ignored)."""
    layout = data.Layout.cast(layout)
    nbytes, mask = record_bytes(layout), (1 << layout.size) - 1
    raw = b"".join((int(w) & mask).to_bytes(nbytes, "little") for w in words)
    return unpack_records(layout, raw, len(words))


def describe(layout):
    """``(byte offset, type, field)`` rows of a struct layout (the documentation's
    tables, computed from the layout itself)."""
    rows = []
    for name, offset, width, sgn, count in _leaves(layout):
        t = f"{'i' if sgn else 'u'}{width}"
        for k, at in enumerate(_bit_positions(offset, width, count)):
            label = name if count is None else f"{name}[{k}]"
            rows.append((at / 8 if at % 8 else at // 8, t, label))
    return rows


if __name__ == "__main__":  # pragma: no cover
    for title, lay in [("status record (STATUS)", StatusLayout),
                       ("summary header (READ_SUMMARY)", SummaryHeaderLayout),
                       ("summary per kind (READ_SUMMARY)", SummaryKindLayout),
                       ("load header", LoadHeaderLayout), ("run arguments", RunArgsLayout),
                       ("read arguments", ReadArgsLayout), ("load response", CountLayout)]:
        print(f"{title}: {record_bytes(lay)} bytes")
        for off, t, name in describe(lay):
            print(f"  {off:>6}  {t:<4}  {name}")
