"""Scoring a result against a synthetic demonstration's ground truth: recognition (the
most probable object against the label), calibration (how much probability the truth
gets), and the environment model against the true objects."""
import numpy as np

from ..model.contact import signed_distance
from ..model.kinds import KINDS, params_row
from ..model.prior import NO_CONTACT

EDGE_S = 0.2  # s: steps this close to a label change are not scored
ANGLES = ("thx", "thy", "thz")
CONFIDENT = 0.1  # P(truth) below this is confidently wrong
P_FLOOR = 1e-6  # the log loss of a step counts P(truth) at least this (a step at 0 costs 13.8 nats)


def scored_steps(t, labels):
    """The steps more than EDGE_S from a label change (bool (T,))."""
    t, labels = np.asarray(t), np.asarray(labels)
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 0.5
    tc = np.interp(change, np.arange(t.size), t) if change.size else np.array([])
    return np.ones(t.size, bool) if not tc.size else np.min(np.abs(t[:, None] - tc[None]), axis=1) > EDGE_S


def calibration(demo, result):
    """How honest the probabilities are, over the scored steps: the mean log loss
    -log P(O_k = truth) (P floored at P_FLOOR), the share of steps where P(truth) <
    CONFIDENT ("confidently wrong"), and those stretches (label, from, to in s, their
    steps, the object given the mass, the largest P it got)."""
    labels = np.array(demo.labels)
    far = scored_steps(demo.t, labels)
    names = list(result.names)
    truth = np.array([names.index(lab) for lab in labels])
    p_true = np.asarray(result.prob)[np.arange(labels.size), truth]
    wrong = (p_true < CONFIDENT) & far
    stretches = []
    for flag, a, b in segments(wrong):
        if flag:
            rows = np.asarray(result.prob)[a:b]
            j = int(np.argmax(rows.sum(axis=0)))
            stretches.append({"label": str(labels[a]), "from_s": float(demo.t[a]), "to_s": float(demo.t[b - 1]),
                              "steps": int(b - a), "given_to": names[j], "max_p": float(rows[:, j].max())})
    return {"log_loss": float(np.mean(-np.log(np.maximum(p_true[far], P_FLOOR)))),
            "confidently_wrong": float(np.mean(wrong[far])), "wrong_stretches": stretches}


def segments(labels):
    """(label, start, stop) runs of a label sequence."""
    labels = list(labels)
    out, start = [], 0
    for k in range(1, len(labels) + 1):
        if k == len(labels) or labels[k] != labels[start]:
            out.append((labels[start], start, k))
            start = k
    return out


def score(demo, result):
    """Metrics of one run: dict with the figures and ``ok`` per criterion."""
    labels = np.array(demo.labels)
    far = scored_steps(demo.t, labels)
    map_ = np.array(result.map)
    acc = float(np.mean(map_[far] == labels[far]))
    est = {o.name: o for o in result.objects}
    touched = sorted(set(labels) - {NO_CONTACT})
    out = {"map_accuracy": acc, "missing_objects": [n for n in touched if n not in est], "objects": {},
           **calibration(demo, result)}
    worst_sigma = 0.0
    kinds = {o["name"]: KINDS[o["kind"]] for o in demo.truth.objects}
    for o in demo.truth.objects:
        name, kind = o["name"], kinds[o["name"]]
        if name not in est:
            continue
        e = est[name]
        tips = demo.truth.tip[labels == name]
        rms = float(np.sqrt(np.mean(signed_distance(kind, params_row(e.params), tips) ** 2)))
        err = {p: e.params[p] - v for p, v in o["params"].items()}
        z = {p: abs(err[p]) / max(e.std[p], 1e-12) for p in err}
        worst_sigma = max([worst_sigma] + list(z.values()))
        out["objects"][name] = {"contact_rms": rms, "error": err, "sigmas": z}
    c_err = result.probe_length.mean - demo.truth.probe_length
    c_z = abs(c_err) / max(result.probe_length.std, 1e-12)
    out["probe_length_error"], out["probe_length_sigmas"] = c_err, c_z
    worst_sigma = max(worst_sigma, c_z)
    # The second table visit: the last segment labelled with the first contact's name.
    runs = [s for s in segments(labels) if s[0] != NO_CONTACT]
    again = [s for s in runs[1:] if s[0] == runs[0][0]] if runs else []
    if again:
        first = runs[0][0]
        _, a, b = again[-1]
        inner = far[a:b]
        out["revisit_same_object"] = float(np.mean(map_[a:b][inner] == first))
    out["worst_sigma"] = worst_sigma
    ok = {"map_accuracy>=0.97": acc >= 0.97, "all_objects": not out["missing_objects"],
          "probe_length<=2mm": abs(c_err) <= 2e-3, "honest_std<=3": worst_sigma <= 3.0}
    if "revisit_same_object" in out:
        ok["revisit"] = out["revisit_same_object"] >= 0.9
    for name, m in out["objects"].items():
        kind = kinds[name]
        ok[f"{name}:contact_rms<=1mm"] = m["contact_rms"] <= 1e-3
        for p, v in m["error"].items():
            angle = p.startswith("th")
            if kind.is_plane and angle:  # plane tilt within 0.01 rad
                ok[f"{name}:{p}<=0.01rad"] = abs(v) <= 0.01
            elif not kind.is_plane and not angle:  # centre and radius within 3 mm
                ok[f"{name}:{p}<=3mm"] = abs(v) <= 3e-3
    out["ok"] = ok
    out["pass"] = all(ok.values())
    return out


def param_differences(a, b):
    """Largest |a - b| between two results' estimates over the objects both hold:
    (mm, mrad); infinite when ``b`` lacks an object of ``a``."""
    mm = mrad = 0.0
    for oa in a.objects:
        ob = b.object(oa.name)
        if ob is None:
            return float("inf"), float("inf")
        for k, v in oa.params.items():
            d = abs(v - ob.params[k]) * 1e3
            if k in ANGLES:
                mrad = max(mrad, d)
            else:
                mm = max(mm, d)
    return mm, mrad
