"""``quadpf stream`` and ``quadpf replay`` (``docs/interfaces.md``, "Live stream"): the
filter on samples as they come, from stdin, a TCP connection or UDP datagrams, one JSON
line out per step; and a sensor stand-in that plays a demonstration file at its own
time stamps.

A bad line is reported on stderr (line, column, what), counted and skipped. At the end
of the input, or on SIGINT/SIGTERM (taken between steps: a step is never cut short),
the refined result of every step filtered is written atomically. Each step's
``latency_ms`` is its wall time from the line's arrival to its output line written (the
step's housekeeping, the resample-move's share, runs after the line: its whole work is
``work``); ``lag_ms`` how far the output is behind the sample's own clock (its time stamp
from the first sample's arrival on): a step is late when its lag exceeds ``LATE_MS``,
which happens when the input comes faster than the filter goes.
"""
import json
import math
import os
import signal
import socket
import sys
import time
from contextlib import contextmanager

import numpy as np

from .io import read_demo, write_result
from .io.sample import SampleError, SampleReader
from .live import Filter

__all__ = ["LATE_MS", "check_input", "open_input", "stream", "replay", "latency_summary"]

LATE_MS = 50.0  # a step whose output is further behind its sample's clock than this is late
WARN_S = 1.0  # at most one "late" warning a second on stderr
CONNECT_S = 10.0  # replay: how long to retry connecting to a stream not yet listening


class _Stop(Exception):
    """SIGINT or SIGTERM while waiting for input."""


def _address(spec, scheme):
    host, _, port = spec[len(scheme) + 3:].rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"{spec!r}: expected {scheme}://HOST:PORT")
    return host, int(port)


def _lines(spec, sock):
    """The input's text lines (``open_input``): from stdin, the connection ``sock``
    accepts (TCP), its datagrams (UDP; each one or more lines, an empty one ends the
    input) or the file ``spec``."""
    if spec == "-":
        yield from sys.stdin
    elif spec.startswith("tcp://"):
        with sock:
            conn, _ = sock.accept()
            with conn, conn.makefile("r", encoding="utf-8", newline="\n") as f:
                yield from f
    elif spec.startswith("udp://"):
        with sock:
            while True:
                data = sock.recv(65536)
                if not data:
                    return
                yield from data.decode("utf-8", "replace").splitlines()
    else:
        with open(spec, encoding="utf-8") as f:
            yield from f


def check_input(spec):
    """A ValueError naming ``spec`` unless it is -, tcp://HOST:PORT, udp://HOST:PORT or
    an existing file."""
    for scheme in ("tcp", "udp"):
        if spec.startswith(scheme + "://"):
            _address(spec, scheme)
            return
    if spec != "-" and not os.path.isfile(spec):
        raise ValueError(f"--in {spec!r}: no such file (expected -, tcp://HOST:PORT, udp://HOST:PORT or a file)")


def open_input(spec, ready=None):
    """The input's lines, lazily: ``-`` stdin, ``tcp://HOST:PORT`` (listens there and
    takes one connection), ``udp://HOST:PORT`` (binds there) or a file's path. The spec
    is checked and a socket bound now (a ValueError or OSError naming it), before the
    filter is built, so a sender may connect at once; ``ready(address)`` is called once
    bound."""
    check_input(spec)
    sock = None
    if spec.startswith("tcp://"):
        sock = socket.create_server(_address(spec, "tcp"))
    elif spec.startswith("udp://"):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(_address(spec, "udp"))
        except BaseException:
            sock.close()
            raise
    if sock is not None and ready:
        ready(sock.getsockname())
    return _lines(spec, sock)


def _quiet_stdout():
    """After a closed pipe: stdout to /dev/null, so the exit's flush does not fail."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except OSError:
        pass


@contextmanager
def _signals():
    """SIGINT and SIGTERM set ``state['stop']``; while ``state['waiting']`` (blocked on
    input) they raise ``_Stop`` at once, otherwise the current step finishes first. A
    second one is the default action: it ends the process without the result."""
    state = {"stop": False, "waiting": False}

    def handler(signum, frame):
        state["stop"] = True
        signal.signal(signum, signal.SIG_DFL)  # a second one stops at once, without the result
        if state["waiting"]:
            raise _Stop()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield state
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def latency_summary(latency_ms, work_ms, lag_ms, late, bad):
    """The stream's figures (the result's ``stats.stream``)."""
    def q(x, p):
        return float(np.percentile(x, p)) if len(x) else None
    return {"steps": len(latency_ms), "latency_median_ms": q(latency_ms, 50), "latency_p99_ms": q(latency_ms, 99),
            "latency_max_ms": q(latency_ms, 100), "work_median_ms": q(work_ms, 50), "work_p99_ms": q(work_ms, 99),
            "work_max_ms": q(work_ms, 100), "lag_max_ms": q(lag_ms, 100), "late": int(late), "late_ms": LATE_MS,
            "bad_lines": int(bad)}


def _round(x, digits=9):
    return None if x is None else float(f"{x:.{digits}g}")


def stream(prior, source, out, result_path=None, particles=20000, backend="float", seed=0, move_budget=None,
           refine=True, err=sys.stderr, ready=None, **backend_options):
    """Filter the samples of ``source`` (``open_input``'s spec) as they come, a JSON line
    per step to ``out`` (a text file, flushed per line); at the end the result
    (``quadpf.live.Filter.result`` with ``stats.stream``) written atomically to
    ``result_path``. Returns the stream's figures."""
    latency, work, lag, late, bad = [], [], [], 0, 0
    reader = SampleReader()
    lines = open_input(source, ready)
    with Filter(prior, particles=particles, backend=backend, seed=seed, move_budget=move_budget,
                **backend_options) as f, _signals() as sig:
        origin = None  # (wall clock, sample time) of the first sample
        warned = -math.inf  # when the last "late" warning was printed
        try:
            while not sig["stop"]:
                sig["waiting"] = True
                try:
                    text = next(lines, None)
                finally:
                    sig["waiting"] = False
                if text is None:
                    break
                arrived = time.perf_counter()
                try:
                    sample = reader.read(text)
                except SampleError as e:
                    bad += 1
                    print(f"quadpf: stream: line {e.line}, column {e.column}: {e.what} (skipped)", file=err)
                    continue
                if sample is None:
                    continue
                step = f.step(sample, settle=False)  # the answer first, its housekeeping after the line
                est = step.estimate
                if est is not None:
                    est = {k: ({p: _round(x) for p, x in v.items()}) for k, v in est.items()}
                done = time.perf_counter()
                if origin is None:
                    origin = (arrived, sample.t)
                behind = 1e3 * ((done - origin[0]) - (sample.t - origin[1]))
                ms = 1e3 * (done - arrived)
                line = {"t": sample.t, "k": len(f) - 1, "prob": {n: _round(p) for n, p in step.prob.items()},
                        "map": step.map, "estimate": est, "latency_ms": round(ms, 3), "lag_ms": round(behind, 3)}
                out.write(json.dumps(line, allow_nan=False) + "\n")
                out.flush()
                latency.append(1e3 * (time.perf_counter() - arrived))
                lag.append(behind)
                if behind > LATE_MS:
                    late += 1
                    if done - warned > WARN_S:
                        warned = done
                        print(f"quadpf: stream: step {len(f) - 1} at t = {sample.t:g} s is {behind:.0f} ms behind "
                              f"the input ({late} late so far): it comes faster than the filter goes", file=err)
                f.settle()
                work.append(1e3 * (time.perf_counter() - arrived))
        except _Stop:
            pass
        except BrokenPipeError:  # the reader of our output went away: keep what was filtered
            if out is sys.stdout:
                _quiet_stdout()
        except BaseException:  # anything else: the steps filtered are written, then the error
            if len(f) and result_path is not None:
                _write(f, refine, latency_summary(latency, work, lag, late, bad), result_path)
            raise
        figures = latency_summary(latency, work, lag, late, bad)
        if len(f) and result_path is not None:
            _write(f, refine, figures, result_path)
    _report(figures, result_path if len(f) else None, err)
    return figures


def _write(f, refine, figures, result_path):
    doc = f.result(refine)
    doc["stats"]["stream"] = figures
    write_result(result_path, doc)


def _report(fig, result_path, err):
    if not fig["steps"]:
        print(f"quadpf: stream: no sample filtered ({fig['bad_lines']} bad lines); no result written", file=err)
        return
    print(f"quadpf: stream: {fig['steps']} steps; latency median {fig['latency_median_ms']:.2f} ms, "
          f"99th percentile {fig['latency_p99_ms']:.2f} ms, max {fig['latency_max_ms']:.2f} ms; "
          f"late (over {fig['late_ms']:g} ms behind) {fig['late']}; bad lines {fig['bad_lines']}"
          + (f"; wrote {result_path}" if result_path else ""), file=err)


def replay(demo_path, rate=1.0, to="-", err=sys.stderr):
    """Play a demonstration file's rows as CSV lines (the header first) at their time
    stamps, ``rate`` times faster (``math.inf``: at once), to stdout, ``tcp://HOST:PORT``
    (connecting, retried for ``CONNECT_S``) or ``udp://HOST:PORT`` (a datagram a line,
    an empty one at the end). Returns the rows sent."""
    if not rate > 0:
        raise ValueError(f"--rate must be positive, got {rate}")
    demo = read_demo(demo_path)
    rows = np.column_stack([demo.t, demo.p, demo.q, demo.wrench]).tolist()
    header = "t,px,py,pz,qw,qx,qy,qz,fx,fy,fz,mx,my,mz"
    with _sink(to) as send:
        send(header + "\n")
        start = time.perf_counter()
        for row in rows:
            due = start + (row[0] - rows[0][0]) / rate
            wait = due - time.perf_counter()
            if wait > 0 and math.isfinite(wait):
                time.sleep(wait)
            send(",".join(repr(x) for x in row) + "\n")
    return len(rows)


@contextmanager
def _sink(to):
    if to == "-":
        def send(s):
            sys.stdout.write(s)
            sys.stdout.flush()
        try:
            yield send
        except BrokenPipeError:
            _quiet_stdout()
        return
    if to.startswith("tcp://"):
        addr = _address(to, "tcp")
        deadline = time.monotonic() + CONNECT_S
        while True:
            try:
                conn = socket.create_connection(addr)
                break
            except ConnectionRefusedError:
                if time.monotonic() > deadline:
                    raise ConnectionRefusedError(f"nothing listens at {to} (tried for {CONNECT_S:g} s)") from None
                time.sleep(0.05)
        with conn:
            yield lambda s: conn.sendall(s.encode())
        return
    if to.startswith("udp://"):
        addr = _address(to, "udp")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            yield lambda line: s.sendto(line.encode(), addr)
            s.sendto(b"", addr)
        return
    raise ValueError(f"--to {to!r}: expected -, tcp://HOST:PORT or udp://HOST:PORT")
