"""``quadpf view``: a live picture of ``quadpf stream``'s JSON lines for the person
demonstrating: P(O) over the last seconds and each touched object's latest estimate
(taken from the steps where it was the most probable), redrawn a few times a second.

    quadpf replay build/demo.csv | quadpf stream --prior build/prior.json | quadpf view
"""
import json
import sys
import time
from collections import deque

__all__ = ["View", "view"]

REDRAW_S = 0.25  # at most four pictures a second


class View:
    """The picture's state, fed one JSON line at a time (``add``); ``draw(fig)``."""

    def __init__(self, seconds=10.0):
        self.seconds = seconds
        self.names = None
        self.t = deque()
        self.prob = deque()
        self.latest = {}  # name -> (t, estimate) of its last step as the most probable
        self.steps = 0

    def add(self, line):
        """One stream line (its text); returns False for a line that is not a step."""
        try:
            d = json.loads(line)
            t, prob = float(d["t"]), d["prob"]
        except (ValueError, KeyError, TypeError, AttributeError):
            return False
        if not isinstance(prob, dict):
            return False
        if self.names is None:
            self.names = list(prob)
        self.t.append(t)
        self.prob.append([prob.get(n, 0.0) for n in self.names])
        while self.t and self.t[0] < t - self.seconds:
            self.t.popleft()
            self.prob.popleft()
        if d.get("map") not in (None, self.names[0]) and d.get("estimate"):
            self.latest[d["map"]] = (t, d["estimate"])
        self.steps += 1
        return True

    def draw(self, fig):
        fig.clear()
        ax, tx = fig.subplots(2, 1, gridspec_kw={"height_ratios": [3, 2]})
        if self.names:
            t = list(self.t)
            for i, n in enumerate(self.names):
                ax.plot(t, [p[i] for p in self.prob], label=n, lw=1.5)
            ax.set_xlim(t[-1] - self.seconds, t[-1] + 0.2)
            ax.legend(loc="upper left", fontsize=8, ncol=min(4, len(self.names)))
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("P(O)")
        ax.set_title(f"quadpf stream: {self.steps} steps")
        tx.axis("off")
        rows = []
        for name, (t, est) in sorted(self.latest.items()):
            params = ", ".join(f"{p} {v:.3f} rad" if p.startswith("th") else f"{p} {v * 1e3:.1f} mm"
                               for p, v in est.get("params", {}).items())
            rows.append(f"{name} (at {t:.1f} s): {params}")
        if self.latest:
            c = max(self.latest.values(), key=lambda e: e[0])[1]["probe_length"]["mean"]
            rows.append(f"probe length {c * 1e3:.2f} mm")
        tx.text(0.0, 1.0, "\n".join(rows) or "no object touched yet", va="top", family="monospace", fontsize=8,
                transform=tx.transAxes)
        fig.tight_layout()


def view(source="-", seconds=10.0, png=None):
    """Read stream lines from ``source`` (``-`` stdin, or a file) and draw them: in a
    window, or with ``png`` into that file only (no window), redrawn every
    ``REDRAW_S`` and at the end."""
    import matplotlib
    if png:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    v = View(seconds)
    fig = plt.figure(figsize=(8, 5))
    if not png:
        plt.ion()
        plt.show(block=False)
    f = sys.stdin if source == "-" else open(source, encoding="utf-8")
    last = 0.0
    try:
        for line in f:
            if v.add(line) and time.monotonic() - last > REDRAW_S:
                v.draw(fig)
                last = time.monotonic()
                if png:
                    fig.savefig(png, dpi=90)
                else:
                    plt.pause(0.001)
    except KeyboardInterrupt:
        pass
    finally:
        if f is not sys.stdin:
            f.close()
    v.draw(fig)
    if png:
        fig.savefig(png, dpi=90)
    else:
        plt.ioff()
        plt.show()
    return v
