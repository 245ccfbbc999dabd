"""hdl/wire.py: the wire format defined once.

The codes and layouts against the documented byte offsets (written out here by hand,
independently of the layouts), the one record codec against Amaranth's own ``const``
packing, and the frame CRC of the catalogue against ``binascii``.
"""
import binascii
import random

import numpy as np
import pytest
from amaranth.lib.crc import catalog
from cases import surface_batch
from common import MODEL

from golden.fixed.host import prepare_particles
from golden.model.kinds import KINDS
from hdl import wire as W
from hdl.wire import pack_record, pack_records, pack_words, unpack_record, unpack_records, unpack_words
from quadpf import protocol as p


def test_codes():
    assert [(c.name, c.value) for c in W.Command] == [
        ("STATUS", 1), ("LOAD_PARTICLES", 2), ("SET_MEASUREMENT", 3), ("RUN", 4),
        ("READ_RESULTS", 5), ("READ_SUMMARY", 6), ("SET_TABLE", 7)]
    assert {s.value: s.name for s in W.Status} == {
        0: "OK", 1: "BAD_CRC", 2: "BAD_LENGTH", 3: "TRUNCATED", 4: "UNKNOWN_CMD",
        5: "BAD_ARGUMENT", 6: "BUSY"}
    assert W.Command.as_shape().width == W.Status.as_shape().width == 8
    assert (W.SYNC, W.RESPONSE_FLAG, W.ERROR_CMD, W.OVERHEAD) == (0xA5, 0x80, 0xFF, 6)
    assert [W.response_cmd(c) for c in (0x01, 0x10, 0x7E, 0x7F, 0xFF)] == [0x81, 0x90, 0xFE,
                                                                         0xFF, 0xFF]
    # the host codec's constants are these
    assert (p.SYNC, p.RESPONSE_FLAG, p.ERROR_CMD, p.OVERHEAD, p.MAX_PAYLOAD) == \
        (W.SYNC, W.RESPONSE_FLAG, W.ERROR_CMD, W.OVERHEAD, W.MAX_PAYLOAD)
    assert all(getattr(p, f"CMD_{c.name}") == c.value for c in W.Command)
    assert all(getattr(p, f"STATUS_{s.name}") == s.value for s in W.Status)


def test_layouts_have_the_documented_offsets():
    assert W.describe(W.StatusLayout) == [
        (0, "u8", "version"), (1, "u8", "lanes"), (2, "u8", "features"),
        (3, "u8", "particle_bytes"), (4, "u8", "meas_bytes"), (5, "u8", "result_bytes"),
        (6, "u16", "max_payload"), (8, "u32", "capacity"), (12, "u32", "stored"),
        (16, "u16", "latency"), (18, "u8", "busy"), (19, "u8", "reserved"),
        (20, "u32", "graph_id"), (24, "u64", "evaluations"), (32, "u16", "rx_errors"),
        (34, "u16", "rx_dropped"), (36, "u16", "rejected"), (38, "u16", "line_errors")]
    assert W.describe(W.SummaryHeaderLayout) == [(0, "u32", "run_count"),
                                                 (4, "u64", "evaluations")]
    assert W.describe(W.SummaryKindLayout) == [
        (0, "i32", "max_ll"), (4, "u32", "count"), (8, "u32", "flag_count[0]"),
        (12, "u32", "flag_count[1]"), (16, "u32", "flag_count[2]"), (20, "u32", "flag_count[3]")]
    assert W.describe(W.ReadArgsLayout) == [(0, "u32", "start"), (4, "u32", "count")]
    assert (W.STATUS_BYTES, W.SUMMARY_HEADER_BYTES, W.SUMMARY_KIND_BYTES, W.SUMMARY_BYTES,
            W.LOAD_HEADER_BYTES) == (40, 12, 24, 12 + 16 * 24, 4)
    assert [W.record_bytes(W.RunArgsLayout), W.record_bytes(W.CountLayout)] == [4, 4]
    assert W.FrameHeader.size == 24
    g = MODEL.graph
    assert [W.record_bytes(f(g)) for f in (W.particle_layout, W.meas_layout, W.result_layout)] \
        == [24, 78, 8]
    assert W.record_bytes(W.table_entry_layout(g)) == 3  # a SET_TABLE entry: ll's 24 bits


def test_frame_crc_is_the_catalogue_one():
    crc = catalog.CRC16_CCITT_FALSE(data_width=8)
    assert crc.compute(b"123456789") == 0x29B1 == binascii.crc_hqx(b"123456789", 0xFFFF)
    rng = random.Random(0)
    for n in [0, 1, 5, 64, 301]:
        data = rng.randbytes(n)
        assert crc.compute(data) == binascii.crc_hqx(data, 0xFFFF) == p.crc16(data)


# -- the codec (moved here from tests/test_driver.py) ------------------------------------
@pytest.mark.parametrize("layout_of", [W.particle_layout, W.meas_layout, W.result_layout])
def test_packing_is_the_amaranth_layout(layout_of):
    layout = layout_of(MODEL.graph)
    rng = np.random.default_rng(0)
    n = 50
    cols = {}
    for name, f in layout:
        lo, hi = (-(1 << (f.width - 1)), (1 << (f.width - 1)) - 1) if f.shape.signed \
            else (0, (1 << f.width) - 1)
        v = rng.integers(lo, hi, n, endpoint=True)
        v[:2] = lo, hi  # the extremes
        cols[name] = v
    data = pack_records(layout, cols, n)
    nbytes = -(-layout.size // 8)
    assert len(data) == n * nbytes
    for i in range(n):
        const = layout.const({k: int(v[i]) for k, v in cols.items()}).as_value().value
        assert data[i * nbytes:(i + 1) * nbytes] == const.to_bytes(nbytes, "little")
    back = unpack_records(layout, data, n)
    assert all(np.array_equal(back[k], cols[k]) for k in cols)
    # the same records as integers (the simulation's payloads)
    words = pack_words(layout, cols)
    assert words == [int.from_bytes(data[i * nbytes:(i + 1) * nbytes], "little")
                     for i in range(n)]
    assert all(np.array_equal(unpack_words(layout, words)[k], cols[k]) for k in cols)


def test_packing_rejects_bad_columns():
    layout = W.particle_layout(MODEL.graph)
    code, *geo, _ = surface_batch(np.random.default_rng(0), 4, list(KINDS.values())[:3])
    regs = prepare_particles(code, *geo, general=False)
    with pytest.raises(ValueError, match="'rad' is missing"):
        pack_records(layout, {k: v for k, v in regs.items() if k != "rad"})
    with pytest.raises(ValueError, match="'kind' has values outside"):
        pack_records(layout, dict(regs, kind=regs["kind"] + 16))
    with pytest.raises(ValueError, match="integers"):
        pack_records(layout, dict(regs, c=regs["c"] * 1.0))
    with pytest.raises(ValueError, match="one length"):
        pack_records(layout, dict(regs, c=regs["c"][:3]))
    with pytest.raises(ValueError, match="not 3 records"):
        unpack_records(layout, b"\x00" * 100, 3)
    with pytest.raises(ValueError, match="4 values per record"):
        pack_record(W.SummaryKindLayout, {"max_ll": 0, "count": 0, "flag_count": [1, 2, 3]})


def test_one_record_and_array_fields():
    rec = {"max_ll": -(1 << 23), "count": 7, "flag_count": [1, 0, 3, 2**32 - 1]}
    data = pack_record(W.SummaryKindLayout, rec)
    assert data == ((-(1 << 23)) % 2**32).to_bytes(4, "little") + (7).to_bytes(4, "little") \
        + b"".join(v.to_bytes(4, "little") for v in rec["flag_count"])
    assert unpack_record(W.SummaryKindLayout, data) == rec
    cols = unpack_records(W.SummaryKindLayout, data * 3, 3)
    assert cols["flag_count"].shape == (3, 4) and cols["max_ll"].tolist() == [-(1 << 23)] * 3
    assert pack_records(W.SummaryKindLayout, cols, 3) == data * 3
    status = {name: 0 for name in W.StatusLayout.members}
    status.update(version=1, capacity=4096, graph_id=0xDEADBEEF, evaluations=2**40 + 5)
    raw = pack_record(W.StatusLayout, status)
    assert len(raw) == 40 and raw[8:12] == (4096).to_bytes(4, "little")
    assert raw[20:24] == (0xDEADBEEF).to_bytes(4, "little") and raw[24:32] == (2**40 + 5).to_bytes(8, "little")
    assert unpack_record(W.StatusLayout, raw) == status
