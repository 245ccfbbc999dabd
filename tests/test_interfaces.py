"""docs/interfaces.md, the public contract, against the code: the result file's fields
(a result written by the command line), the prior's noise keys, the wire protocol's
commands, status codes and record sizes."""
import dataclasses
import json
import re
from pathlib import Path

from golden.fixed.lane import build_lane
from golden.model.prior import Noise
from hdl import wire as W
from quadpf.cli import main

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "interfaces.md").read_text()


def table(heading):
    """The first column's backticked names of the first table after ``heading``, and
    the table's rows (cells as stripped strings)."""
    m = re.search(rf"^#+\s+{re.escape(heading)}\s*$", DOC, re.M)
    assert m, f"docs/interfaces.md has no heading {heading!r}"
    rows = []
    for line in DOC[m.end():].lstrip("\n").splitlines():
        if not line.startswith("|"):
            if rows:
                break
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if set(cells[0]) <= set("-: "):
            continue
        rows.append(cells)
    names = [re.fullmatch(r"`([^`]+)`", r[0]).group(1) for r in rows[1:] if re.fullmatch(r"`[^`]+`", r[0])]
    return names, rows[1:]


def _short_result(tmp_path, refine):
    from golden.scenes.demo import make_demo
    from quadpf.io import write_demo, write_prior
    demo = make_demo(0)[0:400]  # the first table contact
    write_demo(tmp_path / "d.csv", demo)
    write_prior(tmp_path / "p.json", make_demo(0).prior)
    out = tmp_path / f"r{refine}.json"
    args = [str(tmp_path / "d.csv"), "--prior", str(tmp_path / "p.json"), "--out", str(out),
            "--particles", "600", "--quiet"]
    assert main(["run", *args] + ([] if refine else ["--no-refine"])) == 0
    return json.loads(out.read_text())


def test_the_result_file_has_the_documented_fields(tmp_path):
    res, plain = _short_result(tmp_path, True), _short_result(tmp_path, False)
    top, _ = table("Result: top-level keys")
    assert list(res) == top  # every key, in the documented order
    assert list(plain) == [k for k in top if k != "refinement"]
    obj, _ = table("Result: objects[i]")
    assert set(res["objects"][0]) <= set(obj) and set(plain["objects"][0]) <= set(obj)
    assert {"name", "kind", "params", "std", "online"} <= set(res["objects"][0])
    probe, _ = table("Result: probe_length")
    assert list(res["probe_length"]) == probe and list(plain["probe_length"]) == [k for k in probe if k != "online"]
    stats, _ = table("Result: stats")
    assert sorted(res["stats"]) == sorted(stats)
    refinement, _ = table("Result: refinement")
    assert sorted(res["refinement"]) == sorted(refinement)


def test_every_noise_key_of_the_prior_is_documented():
    assert {f.name for f in dataclasses.fields(Noise)} <= set(re.findall(r"`(\w+)`", DOC))


def test_the_commands_and_status_codes_are_the_wire_formats():
    names, rows = table("Commands")
    assert names == [c.name for c in W.Command]
    assert [int(r[1], 16) for r in rows] == [c.value for c in W.Command]
    names, rows = table("Status codes")
    assert names == [s.name for s in W.Status]
    assert [int(r[1], 0) for r in rows] == [s.value for s in W.Status]


def test_the_record_sizes_are_the_wire_formats():
    names, rows = table("Record sizes")
    closed, general = build_lane(general=False), build_lane()
    sizes = {"particle": lambda g: W.record_bytes(W.particle_layout(g)),
             "measurement": lambda g: W.record_bytes(W.meas_layout(g)),
             "result": lambda g: W.record_bytes(W.result_layout(g)),
             "table_entry": lambda g: W.record_bytes(W.table_entry_layout(g)),
             "status": lambda g: W.STATUS_BYTES, "summary_header": lambda g: W.SUMMARY_HEADER_BYTES,
             "summary_kind": lambda g: W.SUMMARY_KIND_BYTES, "load_header": lambda g: W.LOAD_HEADER_BYTES}
    assert sorted(names) == sorted(sizes)
    for name, row in zip(names, rows):
        assert (int(row[1]), int(row[2])) == (sizes[name](closed), sizes[name](general)), name


def test_every_option_of_every_command_is_documented():
    import argparse

    from quadpf.cli import parser
    sub = next(a for a in parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        assert re.search(rf"^quadpf {name}\b", DOC, re.M), f"quadpf {name} has no usage line"
        for opt in (o for a in p._actions for o in a.option_strings if o.startswith("--") and o != "--help"):
            assert f"`{opt}" in DOC, f"quadpf {name} {opt} is not in docs/interfaces.md"
