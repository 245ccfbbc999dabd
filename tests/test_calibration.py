"""How honest the probabilities are: score.calibration's log loss and confidently wrong
stretches, and the batch evidence (golden/scenes/evidence.py) that says whether the data
favour the wrong hypothesis over such a stretch."""
import numpy as np

from golden.model.estimate import ObjectEstimate, ProbeEstimate, RunResult
from golden.scenes.demo import make_demo
from golden.scenes.evidence import stretch_evidence
from golden.scenes.score import P_FLOOR, calibration, scored_steps, segments

DEMO = make_demo(0)
NAMES = DEMO.prior.names
LABELS = np.array(DEMO.labels)


def _result(prob):
    objects = tuple(ObjectEstimate(o["name"], o["kind"], dict(o["params"]), {p: 1e-3 for p in o["params"]})
                    for o in DEMO.truth.objects)
    return RunResult(NAMES, DEMO.t, prob, objects, ProbeEstimate(DEMO.truth.probe_length, 1e-3), "float", 1, 0)


def _truth_prob():
    prob = np.zeros((LABELS.size, len(NAMES)))
    prob[np.arange(LABELS.size), [NAMES.index(x) for x in LABELS]] = 1.0
    return prob


def test_a_filter_sure_of_the_truth_has_no_loss_and_one_sure_of_another_is_counted():
    assert calibration(DEMO, _result(_truth_prob())) == {"log_loss": 0.0, "confidently_wrong": 0.0,
                                                         "wrong_stretches": []}
    prob = _truth_prob()
    _, a, b = next(s for s in segments(DEMO.labels) if s[0] == "drum")
    k = np.arange(a + 50, a + 80)  # 30 steps well inside the drum's stroke, given to the ball
    prob[k] = 0.0
    prob[k, NAMES.index("ball")] = 1.0
    cal = calibration(DEMO, _result(prob))
    far = scored_steps(DEMO.t, LABELS)
    assert cal["confidently_wrong"] == 30 / far.sum()
    assert np.isclose(cal["log_loss"], 30 * -np.log(P_FLOOR) / far.sum())
    (w,) = cal["wrong_stretches"]
    assert (w["label"], w["given_to"], w["steps"]) == ("drum", "ball", 30)


def test_the_evidence_favours_the_truth_over_a_wrong_object_and_no_contact_in_free_space():
    _, a, _ = next(s for s in segments(DEMO.labels) if s[0] == "drum")
    t = DEMO.t
    on_drum = {"label": "drum", "given_to": "ball", "from_s": float(t[a + 50]), "to_s": float(t[a + 79])}
    ev = stretch_evidence(DEMO, _result(_truth_prob()), on_drum)
    assert ev["data_favour"] == "drum" and ev["label"] > ev["given_to"] + 20
    assert ev["label_at_truth"] >= ev["label"]  # the evidence averages over the prior; the truth fits best
    free = {"label": "no_contact", "given_to": "table", "from_s": float(t[5]), "to_s": float(t[25])}
    assert stretch_evidence(DEMO, _result(_truth_prob()), free)["data_favour"] == "no_contact"
