"""``make latency``: ``quadpf stream``'s per-step latency at 100 Hz, as a user runs it,
``quadpf replay DEMO.csv | quadpf stream --prior PRIOR.json --particles N``, for the float
and fixed backends; the largest N of a ladder whose 99th percentile is within 10 ms and
whose slowest step within 50 ms, none late, in both of two runs on the built-in
demonstration, and then in every run of the rest: the built-in demonstration and three
synthetic scenes (examples/scene.json's general quadrics and two of the family), each
judged by ``make accept``'s criteria (golden/scenes/score.py), and the built-in
demonstration through TCP (one rung lower where one of them is over).

Prints the figures and writes them to a JSON file. Real time: each run takes its
demonstration's length (25.6 s for the built-in one); run it on a quiet machine.
"""
import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

from golden.provenance import provenance
from golden.scenes.demo import make_demo
from golden.scenes.family import family
from golden.scenes.score import score
from golden.scenes.synth import synthesize

from .budget import MAX_MS, P99_MS, meets
from .io import read_scene, write_demo, write_prior

LADDERS = {"float": (1024, 2048, 4096, 8192, 12288, 16384, 20000, 24576, 32768),
           "fixed": (128, 256, 512, 1024, 2048, 4096)}  # the bit-accurate model is NumPy integers: slow
REPEAT = 2  # runs of each particle count: the machine's noise moves a 99th percentile by a ms
FAMILY_SCENES = (24, 29)  # the second generator: a cylinder beside a sphere on its axis line; friction laws
ROOT = Path(__file__).resolve().parent.parent


def _quadpf(*args):
    return [sys.executable, "-m", "quadpf.cli", *map(str, args)]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stream_once(csv, prior, particles, backend="float", rate=1.0, seed=0, tcp=False):
    """One live run through the command line; returns the result document (its
    ``stats.stream`` the latency figures)."""
    with tempfile.TemporaryDirectory() as d:
        res = Path(d) / "result.json"
        stream = ["stream", "--prior", prior, "--particles", particles, "--backend", backend, "--seed", seed,
                  "--out", os.devnull, "--result", res]
        replay = ["replay", csv, "--rate", rate]
        if tcp:
            url = f"tcp://127.0.0.1:{_free_port()}"
            st = subprocess.Popen(_quadpf(*stream, "--in", url), stderr=subprocess.PIPE, text=True)
            rp = subprocess.Popen(_quadpf(*replay, "--to", url))
        else:
            rp = subprocess.Popen(_quadpf(*replay), stdout=subprocess.PIPE)
            st = subprocess.Popen(_quadpf(*stream), stdin=rp.stdout, stderr=subprocess.PIPE, text=True)
            rp.stdout.close()
        _, err = st.communicate()
        rp.wait()
        if st.returncode or rp.returncode:
            raise RuntimeError(f"quadpf stream exited {st.returncode}, replay {rp.returncode}: {err.strip()}")
        return json.loads(res.read_text())


def as_result(doc):
    """The fields of a result document that ``score`` reads."""
    ns = SimpleNamespace
    return ns(names=doc["names"], prob=doc["prob"], map=doc["map"],
              objects=[ns(name=o["name"], params=o["params"], std=o["std"]) for o in doc["objects"]],
              probe_length=ns(mean=doc["probe_length"]["mean"], std=doc["probe_length"]["std"]))


def scenes(workdir):
    """(name, csv, prior, Demonstration) of the built-in demonstration and three scenes."""
    out = [("demo", make_demo(0))]
    out.append(("examples/scene.json", synthesize(read_scene(ROOT / "examples" / "scene.json"), 0)))
    fam = family("sensor")
    out += [(f"family {i} ({fam[i][0]})", synthesize(fam[i][1], i)) for i in FAMILY_SCENES]
    rows = []
    for k, (name, demo) in enumerate(out):
        csv, prior = Path(workdir) / f"s{k}.csv", Path(workdir) / f"s{k}.json"
        write_demo(csv, demo)
        write_prior(prior, demo.prior)
        rows.append((name, csv, prior, demo))
    return rows


def _say(msg):
    print(f"latency: {msg}", file=sys.stderr, flush=True)


def _fig(fig):
    return (f"median {fig['latency_median_ms']:.2f} ms, p99 {fig['latency_p99_ms']:.2f} ms, "
            f"max {fig['latency_max_ms']:.2f} ms, late {fig['late']}")


def _judged(name, demo, doc):
    m = score(demo, as_result(doc))
    failed = [k for k, v in m["ok"].items() if not v]
    _say(f"  {name}: MAP {m['map_accuracy']:.4f}, probe {1e3 * m['probe_length_error']:+.2f} mm, worst "
         f"{m['worst_sigma']:.2f} sigma, confidently wrong {m['confidently_wrong']:.4f}: "
         + ("PASS" if m["pass"] else "FAIL " + ", ".join(failed)) + f"; {_fig(doc['stats']['stream'])}")
    return {"scene": name, "stream": doc["stats"]["stream"], "map_accuracy": m["map_accuracy"],
            "probe_length_error": m["probe_length_error"], "worst_sigma": m["worst_sigma"],
            "confidently_wrong": m["confidently_wrong"], "ok": m["ok"], "pass": m["pass"]}


def climb(csv, prior, backend, ladder, rate):
    """The ladder on the built-in demonstration, each count ``REPEAT`` times, up to the
    first count over the budget in every run: (the runs, the largest count within it
    in all)."""
    runs, best = [], None
    for n in ladder:
        figs = [stream_once(csv, prior, n, backend, rate)["stats"]["stream"] for _ in range(REPEAT)]
        for fig in figs:
            runs.append({"particles": n, **fig, "meets": meets(fig)})
            _say(f"{backend} {n}: {_fig(fig)}: {'within' if meets(fig) else 'over'} the budget")
        if all(map(meets, figs)):
            best = n
        if not any(map(meets, figs)):
            break
    return runs, best


def measure(backends, ladders, rate=1.0):
    """Per backend: its ladder's climb, then at the largest count the scenes streamed,
    judged and timed, and the demonstration through TCP; where one of those runs is
    over the budget, the same one rung lower, until all are within."""
    with tempfile.TemporaryDirectory() as d:
        cases = scenes(d)
        _, csv, prior, _ = cases[0]
        out = {}
        for backend in backends:
            ladder = ladders[backend]
            runs, best = climb(csv, prior, backend, ladder, rate)
            row = {"ladder": runs, "largest_on_the_demo": best, "largest": None, "tried": []}
            while best is not None:
                _say(f"{backend} at {best} particles: the scenes, judged by make accept's criteria, and TCP")
                judged = [_judged(name, dm, stream_once(c, p, best, backend, rate)) for name, c, p, dm in cases]
                tcp = stream_once(csv, prior, best, backend, rate, tcp=True)["stats"]["stream"]
                _say(f"  tcp: {_fig(tcp)}")
                within = all(meets(j["stream"]) for j in judged) and meets(tcp)
                row["tried"].append({"particles": best, "judged": judged, "tcp": tcp, "meets": within})
                if within:
                    row.update(largest=best, judged=judged, tcp=tcp)
                    break
                lower = [n for n in ladder if n < best]
                best = lower[-1] if lower else None
            out[backend] = row
        return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backends", nargs="+", default=["float", "fixed"], choices=("float", "fixed"))
    ap.add_argument("--ladder", type=int, nargs="+", help="particle counts for every backend (default: LADDERS)")
    ap.add_argument("--rate", type=float, default=1.0, help="replay rate (1: the recorded 100 Hz)")
    ap.add_argument("--out", default="build/latency.json")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    ladders = {b: sorted(args.ladder) if args.ladder else LADDERS[b] for b in args.backends}
    res = measure(args.backends, ladders, args.rate)
    doc = {"provenance": provenance(), "rate": args.rate, "p99_ms": P99_MS, "max_ms": MAX_MS, "backends": res,
           "seconds": time.perf_counter() - t0}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=1)
    for b, r in res.items():
        judged = r.get("judged", [])
        print(f"{b}: largest N within p99 {P99_MS:g} ms / max {MAX_MS:g} ms: {r['largest']}; "
              f"accept's criteria {sum(j['pass'] for j in judged)}/{len(judged)} scenes")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
