"""The paper's Fig. 7: the probability of each object over time.

Drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, so no pyplot state
and no global backend choice leak into the caller.
"""
import io as _io
from pathlib import Path

import numpy as np

from golden.model.prior import NO_CONTACT

from .io import atomic_write

__all__ = ["plot_probabilities", "name_colours"]

_GREY = "#8c8c8c"
_UNKNOWN = "#000000"
_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
            "#bcbd22", "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
            "#c49c94", "#f7b6d2", "#dbdb8d", "#9edae5")  # tab10 without grey, then tab20's light


def name_colours(names):
    """A colour per name: ``no_contact`` grey, the objects in order from a fixed palette."""
    out, k = {}, 0
    for n in names:
        if n == NO_CONTACT:
            out[n] = _GREY
        else:
            out[n] = _PALETTE[k % len(_PALETTE)]
            k += 1
    return out


def _check(result, labels):
    try:
        names = [str(n) for n in result["names"]]
        t = np.asarray(result["t"], dtype=float)
        prob = np.asarray(result["prob"], dtype=float)
    except KeyError as e:
        raise ValueError(f"the result lacks {e.args[0]!r}") from None
    if not names or len(set(names)) != len(names):
        raise ValueError(f"result['names'] must be non-empty and unique, got {names}")
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"result['t'] must be a non-empty list, got shape {t.shape}")
    if prob.shape != (t.size, len(names)):
        raise ValueError(f"result['prob'] has shape {prob.shape}; expected ({t.size}, "
                         f"{len(names)}): one row per time, one column per name in "
                         f"result['names']")
    if labels is not None:
        labels = [str(s) for s in labels]
        if len(labels) != t.size:
            raise ValueError(f"labels has {len(labels)} entries, expected {t.size} (one per time)")
    return names, t, prob, labels


def _runs(seq):
    """(start index, end index exclusive, value) of each run of equal values."""
    out, start = [], 0
    for k in range(1, len(seq) + 1):
        if k == len(seq) or seq[k] != seq[start]:
            out.append((start, k, seq[start]))
            start = k
    return out


def plot_probabilities(result, path, labels=None, title=None):
    """Plot ``result["prob"]`` (T x M) against ``result["t"]``, one line per name of
    ``result["names"]``, and write a PNG (10 x 5 in, 120 dpi) to ``path``.

    With ``labels`` (the T true names), a lower panel shows the truth and the MAP estimate
    as coloured tracks, and the title gives the fraction of steps whose MAP is the truth.
    ValueError if the shapes do not agree. Returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    names, t, prob, labels = _check(result, labels)
    colour = name_colours(names)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    edges = np.append(t, t[-1] + dt)  # step k spans [edges[k], edges[k+1])

    fig = Figure(figsize=(10, 5), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    if labels is None:
        ax = fig.add_subplot(1, 1, 1)
        track = None
    else:
        ax, track = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [4, 1]})

    for j, n in enumerate(names):
        ax.plot(t, prob[:, j], color=colour[n], lw=1.6 if n != NO_CONTACT else 1.3,
                ls="-" if n != NO_CONTACT else "--", label=n)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(edges[0], edges[-1])
    ax.set_ylabel("probability P(object | z$_{1..k}$)")
    ax.grid(True, alpha=0.3)
    handles, texts = ax.get_legend_handles_labels()

    heading = title or "Object probabilities"
    if track is not None:
        if "map" in result and len(result["map"]) == t.size:
            map_names = [str(s) for s in result["map"]]
        else:
            map_names = [names[j] for j in np.argmax(prob, axis=1)]
        hit = float(np.mean([m == s for m, s in zip(map_names, labels)]))
        heading = f"{heading} \u2014 MAP = truth at {100 * hit:.1f}% of steps"
        unknown = False
        for row, seq in ((1, labels), (0, map_names)):
            for a, b, n in _runs(seq):
                unknown |= n not in colour
                track.broken_barh([(edges[a], edges[b] - edges[a])], (row + 0.1, 0.8),
                                  color=colour.get(n, _UNKNOWN), lw=0)
        track.set_ylim(0, 2)
        track.set_yticks([0.5, 1.5], ["MAP", "truth"])
        track.tick_params(axis="y", length=0)
        track.set_xlabel("time t [s]")
        if unknown:
            handles.append(Patch(color=_UNKNOWN))
            texts.append("label not in prior")
    else:
        ax.set_xlabel("time t [s]")
    ax.set_title(heading)
    fig.legend(handles, texts, loc="outside right upper", fontsize="small",
               ncols=1 if len(texts) <= 14 else 2, frameon=False)

    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    return atomic_write(Path(path), buf.getvalue())
