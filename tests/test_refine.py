"""Batch refinement of the environment model: recovery, uniqueness, outliers, the Laplace
covariance (SPD, prior-bounded where the data say nothing), thinning and box edges.

The demonstration's labels stand in for the filter's attribution: prob is 1 on the
label's column. Starts are the truth perturbed by a few mm / mrad, c off by 3 mm."""
from dataclasses import replace

import numpy as np
import pytest

from golden.model.estimate import ObjectEstimate, ProbeEstimate
from golden.model.frames import R_to_quat, rotvec_to_R
from golden.model.kinds import COL, PARAMS
from golden.model.likelihood import Constants, Measurement
from golden.model.prior import ObjectPrior
from golden.model.refine import (
    RefineConfig,
    attribute,
    refine,
    refine_environment,
    start_from_environment,
    velocities,
)
from golden.scenes.demo import C_TRUE, PRIOR, TRUTH, make_demo

DEMO = make_demo(0)
CONST = Constants.from_noise(DEMO.prior.noise)
MEAS = [Measurement.from_sample(p, q, w) for p, q, w in zip(DEMO.p, DEMO.q, DEMO.wrench)]
NAMES = DEMO.prior.names
LABELS = np.array(DEMO.labels)
START_STD = np.array([2e-3] * 3 + [1e-2] * 3 + [2e-3] * 3)  # the filter's order of magnitude


def _row(params):
    row = np.zeros(len(PARAMS))
    for p, v in params.items():
        row[COL["a" if p == "r" else p]] = v
    return row


TRUE_ROWS = {j: _row(o["params"]) for j, o in enumerate(DEMO.truth.objects, start=1)}


def _prob(labels=LABELS):
    prob = np.zeros((labels.size, len(NAMES)))
    prob[np.arange(labels.size), [NAMES.index(x) for x in labels]] = 1.0
    return prob


def _start(seed, dc=3e-3):
    """The truth perturbed by ~3 mm (positions, radii) and ~5 mrad (angles); c off by dc."""
    rng = np.random.default_rng(seed)
    sd = np.array([3e-3] * 3 + [5e-3] * 3 + [3e-3] * 3)
    objects = {j: (row + sd * rng.standard_normal(row.size), START_STD) for j, row in TRUE_ROWS.items()}
    return objects, (C_TRUE + dc, 2e-3)


def _z(res, j):
    """(refined - truth) / std over object j's active columns."""
    o = res["objects"][j]
    return (o["x"] - TRUE_ROWS[j][[COL[n] for n in o["columns"]]]) / o["x_std"]


@pytest.fixture(scope="module")
def base():
    return refine(DEMO.prior, CONST, MEAS, _prob(), *_start(1))


def test_attribute_takes_the_steps_at_or_above_min_prob():
    prob = np.array([[0.1, 0.9, 0.0, 0.0], [0.05, 0.0, 0.95, 0.0], [0.5, 0.5, 0.0, 0.0]])
    got = attribute(prob, NAMES, 0.9)
    assert list(got) == [1, 2, 3]
    assert got[1].tolist() == [0] and got[2].tolist() == [1] and got[3].size == 0


def test_refinement_recovers_every_parameter_and_the_probe_length(base):
    assert base["converged"] and base["fits"] <= 2  # the second with the measured contact sigmas
    for j, o in base["objects"].items():
        assert o["refined"] and o["n_dropped"] == 0 and not o["at_edge"]
        assert o["n_samples"] == np.count_nonzero(LABELS == NAMES[j])
        assert np.all(np.abs(_z(base, j)) < 3.0), (o["name"], _z(base, j))
    assert abs(base["probe_length"]["mean"] - C_TRUE) < 0.5e-3
    assert abs(base["probe_length"]["mean"] - C_TRUE) < 3 * base["probe_length"]["std"]
    # The environment() format: prior-file names, held parameters included.
    assert set(base["objects"][2]["params"]) == {"px", "pz", "thx", "thz", "r"}
    assert np.isfinite(base["log_posterior"])


def test_the_tip_moments_sigma_is_measured_from_the_residues(base):
    # The demonstration's sensor: 0.02 Nm and 0.3 N per axis; across the probe the tip
    # moment's noise is sqrt(0.02^2 + c^2 0.3^2), whatever the prior's s_M (0.33 here).
    want = np.hypot(0.02, C_TRUE * 0.3)
    for o in base["objects"].values():
        assert abs(o["contact_sigmas"]["torque"] / want - 1.0) < 0.1, (o["name"], o["contact_sigmas"])
        assert o["contact_sigmas"]["force"] >= DEMO.prior.noise.force  # never below the prior's
    held = refine(DEMO.prior, CONST, MEAS, _prob(), *_start(1), config=RefineConfig(measure_noise=False))
    assert all(o["contact_sigmas"]["torque"] == DEMO.prior.noise.torque for o in held["objects"].values())


def test_two_starts_reach_the_same_optimum(base):
    other = refine(DEMO.prior, CONST, MEAS, _prob(), *_start(7, dc=-3e-3))
    assert other["converged"]
    for j, o in base["objects"].items():
        assert np.all(np.abs(other["objects"][j]["x"] - o["x"]) < 0.1 * o["x_std"])
    c, c2 = base["probe_length"], other["probe_length"]
    assert abs(c["mean"] - c2["mean"]) < 0.1 * c["std"]


def test_covariances_are_symmetric_positive_definite(base):
    S = base["cov"]
    assert S.shape == (len(base["labels"]),) * 2
    assert np.allclose(S, S.T) and np.linalg.eigvalsh(S).min() > 0
    for o in base["objects"].values():
        C = o["cov"]  # over (x, mu, c)
        assert C.shape == (o["x"].size + 2,) * 2
        assert np.allclose(C, C.T) and np.linalg.eigvalsh(C).min() > 0
        assert np.allclose(np.sqrt(np.diag(C))[:-2], o["x_std"])
        assert np.isclose(np.sqrt(C[-2, -2]), o["friction"]["std"])
        assert np.isclose(C[-1, -1], S[-1, -1])  # c's entry is the joint one


def test_mislabelled_samples_are_dropped():
    """Ten ball steps labelled table (~9 cm off its plane): the first fit is dragged, the
    worst go first, the refit recovers the table as without them."""
    ball = np.flatnonzero(LABELS == "ball")
    wrong = ball[200:400:20]
    labels = LABELS.copy()
    labels[wrong] = "table"
    res = refine(DEMO.prior, CONST, MEAS, _prob(labels), *_start(1))
    table = res["objects"][1]
    assert res["converged"] and res["fits"] >= 2
    assert table["dropped_steps"].tolist() == wrong.tolist()
    assert table["n_samples"] == np.count_nonzero(LABELS == "table")
    for j in (1, 2, 3):
        assert np.all(np.abs(_z(res, j)) < 3.0)
    assert abs(res["probe_length"]["mean"] - C_TRUE) < 0.5e-3


def _press_and_rock(seed=0, steps=300):
    """The probe pressed on one point of the ball and rocked about it, frictionless:
    p - t n, r + t (the centre along the normal, the radius) moves no measurement."""
    rng = np.random.default_rng(seed)
    g = TRUTH["ball"][1]
    centre, r = np.array([g["px"], g["py"], g["pz"]]), g["r"]
    n = np.array([np.sin(0.3), 0.0, np.cos(0.3)])
    X = centre + r * n
    meas = []
    for _ in range(steps):
        b = 2 * np.pi * rng.random()
        axis = np.cross(n, [np.cos(b), np.sin(b), 0.0])
        z = -rotvec_to_R(0.5 * rng.random() * axis / np.linalg.norm(axis)) @ n  # probe tilted up to 0.5 rad
        x = np.cross(z, [0.3, 1.0, 0.2])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z], -1)
        F = (10.0 + 3.0 * rng.standard_normal()) * n
        M = np.cross(C_TRUE * z, F)
        p = X - C_TRUE * z + rng.normal(0.0, 90e-6, 3)
        q = R_to_quat(R @ rotvec_to_R(rng.normal(0.0, 0.5e-3, 3)))
        wrench = np.r_[R.T @ F + rng.normal(0.0, 0.3, 3), R.T @ M + rng.normal(0.0, 0.02, 3)]
        meas.append(Measurement.from_sample(p, q, wrench))
    return meas, centre, r, n


def test_an_undetermined_direction_keeps_the_prior_std():
    """Along the direction the data leave free, the Laplace variance is the uniform
    prior's: 1 / var(r) = 12 (1 / w_r^2 + sum_i n_i^2 / w_pi^2) on the line p = X - r n.
    (Where on that line the optimum lies is the noise's whim: the fit crawls along it and
    need not converge within max_iter, so that is not asserted.)"""
    prior = replace(PRIOR, noise=replace(PRIOR.noise, friction=0.0))
    const = Constants.from_noise(prior.noise)
    meas, centre, r, n = _press_and_rock()
    prob = np.zeros((len(meas), len(NAMES)))
    prob[:, 3] = 1.0
    start = _row({"px": centre[0] + 1e-3, "py": centre[1] - 1e-3, "pz": centre[2] + 2e-3, "r": r + 1e-3})
    lap = refine(prior, const, meas, prob, {3: (start, START_STD)}, (C_TRUE + 3e-3, 2e-3),
                 RefineConfig(sample_steps=0))
    res = refine(prior, const, meas, prob, {3: (start, START_STD)}, (C_TRUE + 3e-3, 2e-3))
    ball = res["objects"][3]
    lo, hi = prior.objects[2].box()
    w = (hi - lo)[[0, 1, 2, 6]]
    expect = 1.0 / np.sqrt(12.0 * (1.0 / w[3] ** 2 + np.sum(n**2 / w[:3] ** 2)))
    assert lap["objects"][3]["x_std"][3] == pytest.approx(expect, rel=0.1)
    # The samples see the line's segment inside the box: at least as wide, at most the box.
    assert lap["objects"][3]["x_std"][3] <= ball["x_std"][3] < w[3] / np.sqrt(3)
    assert ball["x_std"][3] > 0.8 * w[3] / np.sqrt(12)
    # The contact point p + r n is what the data determine: about a millimetre, a tenth
    # or less of the radius's spread along the line (how much less depends on where on
    # it the fit stops: the samples see a funnel, the larger r, the less a sideways shift
    # tilts the normal at the contact).
    J = np.column_stack([np.eye(3), n])
    contact = np.sqrt(np.diag(J @ lap["objects"][3]["cov"][:4, :4] @ J.T))
    assert np.all(contact < 0.1 * lap["objects"][3]["x_std"][3]) and np.all(contact < 2e-3), contact
    assert np.all(np.abs(ball["x"][:3] + ball["x"][3] * n - (centre + r * n)) < 1e-3)
    assert abs(res["probe_length"]["mean"] - C_TRUE) < 3 * res["probe_length"]["std"]


def test_an_object_with_too_few_samples_keeps_its_online_estimate():
    labels = LABELS.copy()
    ball = np.flatnonzero(labels == "ball")
    labels[ball[3:]] = "no_contact"  # 3 samples < d + 2 = 6 (with mu)
    start, c = _start(1)
    res = refine(DEMO.prior, CONST, MEAS, _prob(labels), start, c)
    o = res["objects"][3]
    assert not o["refined"] and o["n_samples"] == 3
    assert np.array_equal(o["x"], start[3][0][[0, 1, 2, 6]])
    assert res["objects"][1]["refined"] and res["objects"][2]["refined"]
    assert ("ball" not in {NAMES[j] for j, _ in res["labels"]}) and res["probe_length"]["refined"]


def test_thinning_keeps_the_posterior_scale(base):
    """Beyond max_samples every kept sample stands for its stride: the same std."""
    res = refine(DEMO.prior, CONST, MEAS, _prob(), *_start(1), RefineConfig(max_samples=250))
    for j, o in res["objects"].items():
        assert o["n_samples"] <= 250
        assert np.allclose(o["x_std"], base["objects"][j]["x_std"], rtol=0.3)
        assert np.all(np.abs(_z(res, j)) < 3.0)


def test_a_parameter_fitted_to_the_box_edge_is_flagged():
    """The table's pz box ends 0.5 mm below the truth: pz sits on the edge, flagged."""
    objects = list(DEMO.prior.objects)
    objects[0] = ObjectPrior("table", "plane", {**objects[0].ranges, "pz": (-0.10, 0.0095)})
    prior = replace(DEMO.prior, objects=tuple(objects))
    labels = np.where(LABELS == "table", LABELS, "no_contact")
    start, c = _start(1)
    res = refine(prior, CONST, MEAS, _prob(labels), {1: start[1]}, c)
    table = res["objects"][1]
    assert list(res["objects"]) == [1]
    assert table["at_edge"] == ("pz",) and table["x"][0] == pytest.approx(0.0095)
    assert not res["probe_length"]["at_edge"]


def test_start_from_environment_reads_the_filter_format():
    objects = [ObjectEstimate("drum", "cylinder", {"px": 0.2, "pz": 0.07, "thx": 0.0, "thz": 0.1, "r": 0.05},
                              {"px": 1e-3, "pz": 2e-3, "thx": 0.0, "thz": 0.01, "r": 3e-3})]
    start, c = start_from_environment(DEMO.prior, objects, ProbeEstimate(0.1, 0.002))
    theta, std = start[2]
    assert theta[COL["a"]] == 0.05 and std[COL["pz"]] == 2e-3 and c == (0.1, 0.002)


def test_sliding_friction_removes_the_cone_edge_bias():
    """The family's scene 04 with the paper's sigmas: its surfaces have friction 0.148,
    the noise model 0.3. Under the filter's cone with mu held at 0.3 the soft cone's
    normaliser tilts a one-sheet hyperboloid's fit ~10 std off its truth, even from the
    truth; with sliding friction (the default, given the times) every parameter is within
    3 std and each object's fitted mu within 3 std of the scene's."""
    from golden.scenes.family import family, family_demos
    demo, scene = family_demos("paper")[4], family("paper")[4][1]
    const = Constants.from_noise(demo.prior.noise)
    meas = [Measurement.from_sample(p, q, w) for p, q, w in zip(demo.p, demo.q, demo.wrench)]
    labels = np.array(demo.labels)
    prob = np.zeros((labels.size, len(demo.prior.names)))
    prob[np.arange(labels.size), [demo.prior.names.index(x) for x in labels]] = 1.0
    truth = {o["name"]: o["params"] for o in demo.truth.objects}
    start = {demo.prior.names.index(n): (_row(p), np.full(len(PARAMS), 3e-3)) for n, p in truth.items()}
    c = (demo.truth.probe_length, 2e-3)

    def worst(res):
        return max(abs(e["params"][p] - truth[e["name"]][p]) / e["std"][p]
                   for e in res["objects"].values() for p in truth[e["name"]])

    held = refine(demo.prior, const, meas, prob, start, c,
                  RefineConfig(fit_friction=False, friction_model="cone", sample_steps=0), t=demo.t)
    sliding = refine(demo.prior, const, meas, prob, start, c, RefineConfig(sample_steps=0), t=demo.t)
    assert held["friction_model"] == "cone" and sliding["friction_model"] == "sliding"
    assert worst(held) > 6.0
    assert worst(sliding) < 3.0
    assert abs(sliding["probe_length"]["mean"] - demo.truth.probe_length) < 3 * sliding["probe_length"]["std"]
    for e in sliding["objects"].values():
        f = e["friction"]
        assert f["fitted"] and abs(f["mean"] - scene["friction"]) < 3 * f["std"], (e["name"], f)
        assert not held["objects"][demo.prior.names.index(e["name"])]["friction"]["fitted"]


def test_velocities_are_central_differences_of_the_pose():
    t = np.arange(20) * 0.01
    meas = [Measurement.from_sample([0.1 * k, 0.0, 0.02 * k * k], [1.0, 0.0, 0.0, 0.0], np.zeros(6)) for k in range(20)]
    vp, vz = velocities(meas, t, half=2)
    assert np.allclose(vp[5], [10.0, 0.0, 2 * 0.02 * 5 / 0.01])  # d/dt of 0.1 k and 0.02 k^2
    assert np.allclose(vp[0], [10.0, 0.0, 0.02 * 4 / 0.02])  # one-sided at the start: k = 0..2
    assert np.allclose(vz, 0.0)
    with pytest.raises(ValueError, match="shape"):
        velocities(meas, t[:5])


def test_sliding_friction_without_friction_is_the_cone_without_friction():
    """mu = 0: both models make f_t ~ N(0, s_F^2 I_2); the other terms are shared."""
    from golden.model.kinds import KINDS, geometry
    from golden.model.likelihood import Batch, log_lik_sum, sliding_log_lik_sum
    rng = np.random.default_rng(3)
    steps = np.flatnonzero(LABELS == "ball")[::40]
    batch = Batch.stack([MEAS[k] for k in steps], np.ones(steps.size), CONST)
    rows = np.repeat(TRUE_ROWS[3][None], 5, axis=0) + 1e-3 * rng.standard_normal((5, len(PARAMS)))
    args = geometry(np.full(5, KINDS["sphere"].code, dtype=np.int64), rows) + (np.full(5, C_TRUE),)
    vp, vz = velocities(MEAS, DEMO.t)
    cone = log_lik_sum(*args, batch, CONST, mu=np.zeros(5))
    slide = sliding_log_lik_sum(*args, batch, vp[steps], vz[steps], CONST, np.zeros(5))
    assert np.allclose(cone, slide, rtol=1e-12, atol=1e-9)


def test_the_posterior_samples_widen_a_curved_ridge_only():
    """The random-walk Metropolis spread: on the demonstration (well determined) every
    std stays within 30% of the Laplace one and the acceptance is near its 0.25 target;
    each reported std is at least the Laplace's."""
    lap = refine(DEMO.prior, CONST, MEAS, _prob(), *_start(1), RefineConfig(sample_steps=0))
    mc = refine(DEMO.prior, CONST, MEAS, _prob(), *_start(1))
    assert lap["spread"]["method"] == "laplace" and mc["spread"]["method"] == "laplace+metropolis"
    assert 0.1 < mc["spread"]["acceptance"] < 0.5
    for j, o in mc["objects"].items():
        s_lap = lap["objects"][j]["x_std"]
        assert np.all(o["x_std"] >= s_lap * (1 - 1e-9))
        assert np.all(o["x_std"] < 1.3 * s_lap), (o["name"], o["x_std"] / s_lap)
        assert np.all(np.abs(_z(mc, j)) < 3.0)


def test_an_online_estimate_that_is_off_is_refined_not_emptied():
    """The filter's estimate of the ball 2 cm off (its samples all unexplained by it):
    they stay the ball's, and the refinement finds it (it used to drop every sample and
    keep the estimate that was off)."""
    objects, probe = [], ProbeEstimate(C_TRUE + 1e-3, 2e-3)
    for j, o in enumerate(DEMO.truth.objects, start=1):
        params = dict(o["params"])
        if o["name"] == "ball":
            params["pz"] += 0.02
        objects.append(ObjectEstimate(o["name"], o["kind"], params, {p: 3e-3 for p in params}))
    out, probe_out, summary, _ = refine_environment(DEMO.prior, CONST, MEAS, _prob(), objects, probe, DEMO.t)
    ball = next(o for o in out if o.name == "ball")
    truth = next(o for o in DEMO.truth.objects if o["name"] == "ball")["params"]
    assert summary["samples"]["ball"] == np.count_nonzero(LABELS == "ball")
    assert all(abs(ball.params[p] - v) < 3 * ball.std[p] for p, v in truth.items()), ball
    assert abs(ball.params["pz"] - truth["pz"]) < 1e-3


def test_an_estimate_held_by_the_box_edge_is_reported_unreliable():
    """The table's pz box ends 0.5 mm below the truth: the refinement, restarted off the
    edge, still ends on it; the result says so (reliable False, a note naming pz) and
    keeps the best fit within the box."""
    objects = list(DEMO.prior.objects)
    objects[0] = ObjectPrior("table", "plane", {**objects[0].ranges, "pz": (-0.10, 0.0095)})
    prior = replace(DEMO.prior, objects=tuple(objects))
    labels = np.where(LABELS == "table", LABELS, "no_contact")
    truth = DEMO.truth.objects[0]["params"]
    online = [ObjectEstimate("table", "plane", {**truth, "pz": 0.009}, {p: 1e-3 for p in truth})]
    out, _, summary, _ = refine_environment(prior, CONST, MEAS, _prob(labels), online,
                                            ProbeEstimate(C_TRUE, 2e-3), DEMO.t)
    table = out[0]
    assert summary["at_edge"] == {"table": ["pz"]}
    assert not table.reliable and "pz" in table.notes[0] and "edge" in table.notes[0]
    assert table.params["pz"] == pytest.approx(0.0095)
    assert table.to_json()["reliable"] is False and table.to_json()["notes"] == list(table.notes)
