"""The dataflow graph compiled to one Numba loop over the particles (the fast path of
``dataflow.evaluate`` for large batches).

Each node becomes one line of int64 scalar code with the semantics of the module
table in ``dataflow`` (the functions ``cast_int``, ``mul_int``, ``div_int``, ``sqrt_int``),
evaluated on every row as the HDL does, its saturation bit gated by its guard (so
it equals the masked NumPy evaluation for the inputs ``host.prepare_particles``
makes, whose kinds the graph serves; a general kind on the closed-form graph is
rejected there, as it would differ in a value that leaks past its guard).  A
graph with an intermediate wider than 62 bits is not compiled (``compile_graph``
returns None; NumPy's object path handles it).  The generated source is written to
the cache folder so that Numba caches the machine code between processes.
"""
import hashlib
import importlib.util
import os
import sys
from pathlib import Path

import numpy as np

from .dataflow import INT64_BITS, _shift_bits, root_bits, scaled_fmt
from .ops import Op

_KERNELS = {}


def cache_root():
    """The project's cache: ``$QUADPF_CACHE``, else ``$XDG_CACHE_HOME/quadpf`` or
    ``~/.cache/quadpf`` (the generated kernels here, Verilator's builds in ``sim``)."""
    return Path(os.environ.get("QUADPF_CACHE") or Path(os.environ.get("XDG_CACHE_HOME")
                                                       or Path.home() / ".cache") / "quadpf")


class _TooWide(Exception):
    pass


def _fits(bits):
    if bits > INT64_BITS:
        raise _TooWide


def _cast(lines, k, x, a, fmt):
    """Lines computing v{k} (and c{k}, clipped) = cast_int(x, a, fmt)."""
    s = fmt.frac - a.frac
    if s > 0:
        _fits(a.width + s)
        lines.append(f"t = {x} << {s}")
    elif s < 0:
        lines.append(f"t = ({x} >> {-s}) + (({x} >> {-s - 1}) & 1)")
    else:
        lines.append(f"t = {x}")
    lines.append(f"c{k} = (t < {fmt.lo}) or (t > {fmt.hi})")
    lines.append(f"v{k} = {fmt.lo} if t < {fmt.lo} else ({fmt.hi} if t > {fmt.hi} else t)")


def _aligned(x, a, frac):
    s = frac - a.frac
    return f"({x} << {s})" if s else x


def _source(graph):
    """Python source of ``kernel(P, M, OUT, OVF, *tables)`` for the graph."""
    p_inputs = [n for n, x in graph.inputs.items() if x.attrs["scope"] == "particle"]
    m_inputs = [n for n, x in graph.inputs.items() if x.attrs["scope"] == "meas"]
    tables, body = [], []
    table_nodes = []  # the node index of each table argument
    for n in graph.nodes:
        k, op, f = n.index, n.op, [x.fmt for x in n.args]
        a = [f"v{x.index}" for x in n.args]
        if op is Op.INPUT:
            src = (f"P[{p_inputs.index(n.name)}, i]" if n.attrs["scope"] == "particle"
                   else f"M[{m_inputs.index(n.name)}, i]")
            body.append(f"v{k} = {src}")
        elif op is Op.CONST:
            body.append(f"v{k} = {int(n.attrs['value'])}")
        elif op in (Op.ADD, Op.SUB):
            frac = max(f[0].frac, f[1].frac)
            bits = max(f[0].width + frac - f[0].frac, f[1].width + frac - f[1].frac) + 1
            _fits(bits)
            sign = "+" if op is Op.ADD else "-"
            body.append(f"x = {_aligned(a[0], f[0], frac)} {sign} {_aligned(a[1], f[1], frac)}")
            _cast(body, k, "x", type(n.fmt)(bits, frac), n.fmt)
        elif op is Op.MUL:
            bits = f[0].width + f[1].width
            _fits(bits)
            body.append(f"x = {a[0]} * {a[1]}")
            _cast(body, k, "x", type(n.fmt)(bits, f[0].frac + f[1].frac), n.fmt)
        elif op is Op.CAST:
            _cast(body, k, a[0], f[0], n.fmt)
        elif op is Op.SHR:
            body.append(f"v{k} = {a[0]} >> {n.attrs['k']}")
        elif op in (Op.SCALE, Op.WIRE):
            _cast(body, k, a[0], scaled_fmt(f[0], n.attrs["k"]), n.fmt)
        elif op is Op.SHL:
            _fits(n.fmt.width)
            body.append(f"v{k} = {a[0]} << {a[1]}")
        elif op is Op.DIV:
            s = n.fmt.frac - f[0].frac + f[1].frac
            _fits(f[0].width + s)
            body += [f"num = {a[0]} << {s}", f"den = {a[1]}",
                     "mag = abs(num) // (abs(den) if den != 0 else 1)",
                     "q = -mag if (num < 0) != (den < 0) else mag"]
            _cast(body, k, "q", n.fmt, n.fmt)
            body += ["if den == 0:", f"    v{k} = {n.fmt.hi} if {a[0]} >= 0 else {n.fmt.lo}",
                     f"    c{k} = True"]
        elif op is Op.SQRT:
            s = _shift_bits(f[0], n.fmt)
            _fits(f[0].width + s)
            root_bits(f[0], n.fmt)
            body += [f"x = ({a[0]} if {a[0]} > 0 else 0) << {s}",
                     "r = np.int64(np.floor(np.sqrt(np.float64(x))))",
                     "for _ in range(4):",
                     "    if r * r > x:", "        r -= 1",
                     "    if (r + 1) * (r + 1) <= x:", "        r += 1"]
            _cast(body, k, "r", n.fmt, n.fmt)
        elif op is Op.MUX:
            body.append(f"v{k} = {a[1]} if {a[0]} != 0 else {a[2]}")
        elif op is Op.LT:
            frac = max(f[0].frac, f[1].frac)
            _fits(max(f[0].width + frac - f[0].frac, f[1].width + frac - f[1].frac))
            body.append(f"v{k} = 1 if {_aligned(a[0], f[0], frac)} < {_aligned(a[1], f[1], frac)} else 0")
        elif op is Op.EQK:
            body.append(f"v{k} = 1 if {a[0]} == {int(n.attrs['k'])} else 0")
        elif op is Op.AND:
            body.append(f"v{k} = {a[0]} & {a[1]}")
        elif op is Op.OR:
            body.append(f"v{k} = {a[0]} | {a[1]}")
        elif op is Op.NOT:
            body.append(f"v{k} = 1 - {a[0]}")
        elif op is Op.LUT:
            t = f"T{len(tables)}"
            tables.append(np.array(n.attrs["table"], dtype=np.int64))
            table_nodes.append(n.index)
            s, lo = n.attrs["shift"], n.attrs["lo"]
            rnd = f" + {1 << (s - 1)}" if s > 0 else ""
            body += [f"j = ({a[0]} - {lo}{rnd}) >> {s}",
                     f"j = 0 if j < 0 else ({len(tables[-1]) - 1} if j > {len(tables[-1]) - 1} else j)",
                     f"v{k} = {t}[j]"]
        else:
            raise _TooWide  # an operation this compiler does not know: NumPy's path
        gate = "" if n.guard is None else f" and v{n.guard.index} != 0"
        if n.saturates:
            body.append(f"if c{k}{gate}:")
            body.append("    ovf = True")
        if n.attrs.get("fits"):  # the builder's claim (dataflow's ``scale``), checked here too
            body.append(f"if c{k}{gate}:")
            body.append(f"    raise AssertionError('{n!r}: built as fitting where its guard holds, but it clips')")
    outs = list(graph.outputs.items())
    for j, (name, node) in enumerate(outs):
        floor = graph.overflow_floor.get(name)
        val = f"v{node.index}" if floor is None else f"({int(floor)} if ovf else v{node.index})"
        body.append(f"OUT[{j}, i] = {val}")
    body.append("OVF[i] = ovf")
    args = ", ".join(["P", "M", "OUT", "OVF"] + [f"T{j}" for j in range(len(tables))])
    src = ["import numpy as np", "from numba import njit", "",
           "@njit(cache=True, nogil=True)", f"def kernel({args}):",
           "    for i in range(P.shape[1]):", "        ovf = False"]
    src += ["        " + line for line in body]
    return "\n".join(src) + "\n", p_inputs, m_inputs, [name for name, _ in outs], tables, table_nodes


def compile_graph(graph):
    """``run(particle, meas, tables=None) -> (outputs, overflow)`` for the graph (``tables``:
    {lut node index: int64 array}, ``Graph.check_tables``'), or None when an
    intermediate does not fit int64.  Compiled once per graph and process (the machine
    code is cached on disk by Numba)."""
    key = id(graph)
    if key in _KERNELS:
        return _KERNELS[key][1]
    try:
        src, p_in, m_in, outs, tables, table_nodes = _source(graph)
    except _TooWide:
        _KERNELS[key] = (graph, None)
        return None
    digest = hashlib.sha256(src.encode()).hexdigest()[:20]
    folder = cache_root() / "numba"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"graph_{digest}.py"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(src)
        tmp.replace(path)
    spec = importlib.util.spec_from_file_location(f"quadpf_graph_{digest}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # Numba's cache finds the module by its name
    spec.loader.exec_module(module)
    kernel = module.kernel

    def run(particle, meas, override=None):
        n = np.asarray(particle[p_in[0]]).shape[0]
        P = np.empty((len(p_in), n), np.int64)
        for j, name in enumerate(p_in):
            P[j] = particle[name]
        M = np.empty((max(len(m_in), 1), n), np.int64)
        for j, name in enumerate(m_in):
            M[j] = meas[name]
        OUT = np.empty((len(outs), n), np.int64)
        OVF = np.empty(n, np.bool_)
        args = tables if not override else [override.get(i, t) for i, t in zip(table_nodes, tables)]
        kernel(P, M, OUT, OVF, *args)
        return {name: OUT[j] for j, name in enumerate(outs)}, OVF

    _KERNELS[key] = (graph, run)  # the graph kept alive: its id stays its own
    return run
