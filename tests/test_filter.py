"""The hybrid filter: recognition, memory, class switching, faults and determinism."""
import copy
import json

import numpy as np
import pytest

from golden.model.estimate import RunResult
from golden.model.filter import FilterConfig, ParticleFilter, _logsumexp, run
from golden.model.likelihood import Measurement
from golden.scenes.demo import make_demo
from golden.scenes.score import score, segments
from quadpf.io import result_document

DEMO = make_demo(0)
LABELS = np.array(DEMO.labels)


def _steps(pf, ks):
    return [pf.step(Measurement.from_sample(DEMO.p[k], DEMO.q[k], DEMO.wrench[k]))[0] for k in ks]


def _segment(name, nth=0):
    runs = [s for s in segments(DEMO.labels) if s[0] == name]
    return runs[nth][1], runs[nth][2]


def test_first_table_contact_is_recognised_and_estimated():
    a, b = _segment("table")
    pf = ParticleFilter(DEMO.prior, FilterConfig(particles=4000), seed=1)
    prob = np.array(_steps(pf, range(b + 30)))
    inner = slice(a + 20, b - 20)
    assert np.mean(np.argmax(prob[inner], axis=1) == 1) > 0.95
    assert np.all(np.argmax(prob[b + 25:], axis=1) == 0)
    objects, probe = pf.environment()
    table = {o.name: o for o in objects}["table"]
    truth = DEMO.truth.objects[0]["params"]
    assert abs(table.params["pz"] - truth["pz"]) < 3e-3
    assert abs(table.params["thx"] - truth["thx"]) < 0.015
    assert abs(probe.mean - DEMO.truth.probe_length) < 4e-3
    for p in truth:  # honest spread
        assert abs(table.params[p] - truth[p]) < 4 * table.std[p]


def test_an_object_without_particles_comes_back():
    """Kill every ball particle during the table contact: the ball is still found."""
    pf = ParticleFilter(DEMO.prior, FilterConfig(particles=3000), seed=2)
    a, b = _segment("table")
    _steps(pf, range(a + 100))
    pf.obj[pf.obj == 3] = 1
    pf._geometry(np.arange(pf.obj.size))
    assert not np.any(pf.obj == 3)
    a, b = _segment("ball")
    prob = np.array(_steps(pf, range(a, a + 200)))
    assert np.all(np.argmax(prob[120:], axis=1) == 3)


def test_a_class_whose_cloud_misfits_as_a_whole_is_tempered_into_the_measurement():
    """The ball's cloud moved 6 mm off its surface, as births placed by a first contact's
    junk force direction are: one reweighting by the next measurement costs the class
    some 40 nats, the verdict of particles that have not seen the data; tempering moves
    them to the episode and the measurement and gives back most of it."""
    a, _ = _segment("ball")
    pf = ParticleFilter(DEMO.prior, FilterConfig(particles=3000), seed=2)
    _steps(pf, range(a + 60))
    meas = Measurement.from_sample(DEMO.p[a + 60], DEMO.q[a + 60], DEMO.wrench[a + 60])

    def class_mass(f, temper):
        ll, lx = np.array(f._log_lik(meas)[0]), f._extent(meas)
        lw = f.logw + ll + lx
        if temper:
            f._temper(3, meas, ll, lx, lw)
        return _logsumexp(lw[f.obj == 3])

    right = class_mass(copy.deepcopy(pf), False)
    sel = np.flatnonzero(pf.obj == 3)
    pf.theta[sel, 2] += 0.006  # pz: the ball probed from above
    pf._geometry(sel)
    pf.ep_ok[sel] = False
    one_shot = class_mass(copy.deepcopy(pf), False)
    tempered = class_mass(pf, True)
    assert one_shot < right - 30
    assert tempered - one_shot > 0.6 * (right - one_shot), (right, one_shot, tempered)
    assert pf.stats["tempered"] > 0


def test_numerical_faults_are_counted_and_the_run_goes_on():
    """A measurement no hypothesis can explain resets the set; no NaN reaches P(O)."""
    pf = ParticleFilter(DEMO.prior, FilterConfig(particles=1000), seed=4)
    _steps(pf, range(60))
    m = Measurement.from_sample(DEMO.p[60] + [5.0, 5.0, 5.0], DEMO.q[60], [0, 0, 1e6, 0, 0, 0])
    prob, log_pred = pf.step(m)
    assert pf.stats["resets"] >= 1 and np.isfinite(prob).all() and prob.sum() == pytest.approx(1)
    prob = np.array(_steps(pf, range(61, 120)))
    assert np.isfinite(prob).all()


def test_same_seed_same_result_and_another_seed_differs():
    args = (DEMO.prior, DEMO[0:200], FilterConfig(particles=1000))
    r1, r2, r3 = (result_document(run(*args, seed=s)) for s in (5, 5, 6))
    assert json.dumps(r1) == json.dumps(r2)
    assert json.dumps(r1) != json.dumps(r3)


@pytest.mark.slow
def test_short_demonstration_end_to_end():
    """Issue 2's acceptance on the whole demonstration with fewer particles (make accept
    runs the full one: 20,000 particles, seeds 0-4), and the second table visit refines
    the first one's estimate."""
    pf = ParticleFilter(DEMO.prior, FilterConfig(particles=6000), seed=0)
    first_visit_end = _segment("drum")[0]
    prob = np.array(_steps(pf, range(first_visit_end)))
    first = pf.memory[1]
    prob = np.vstack([prob, _steps(pf, range(first_visit_end, DEMO.t.size))])
    objects, probe = pf.environment()
    res = RunResult(tuple(pf.names), DEMO.t, prob, objects, probe, "float", 6000, 0)
    m = score(DEMO, res)
    assert m["map_accuracy"] >= 0.97
    assert not m["missing_objects"]
    assert m["revisit_same_object"] >= 0.9
    assert abs(m["probe_length_error"]) <= 2e-3
    for name, o in m["objects"].items():
        assert o["contact_rms"] <= 1e-3, name
    assert m["worst_sigma"] <= 3.0
    second = pf.memory[1]
    block = np.s_[:3, :3]  # pz, thx, thy: the second visit's posterior is the smaller volume
    assert np.linalg.det(second.cov[block]) < 0.5 * np.linalg.det(first.cov[block])


def test_cached_episode_likelihood_equals_a_fresh_evaluation():
    """The move's target is kept up to date step by step; it must equal the batch sum."""
    from golden.model.likelihood import Batch, log_lik_sum
    pf = ParticleFilter(DEMO.prior, FilterConfig(particles=1500), seed=7)
    a, b = _segment("table")
    checked = 0
    for k in range(a + 150):
        _steps(pf, [k])
        ep = pf.episode
        if ep is None or not pf.ep_ok.any():
            continue
        rows = np.flatnonzero(pf.ep_ok & (pf.obj == ep.cls))
        batch = Batch.stack(ep.meas, np.full(len(ep.meas), float(ep.stride)), pf.const)
        fresh = log_lik_sum(pf.kind[rows], pf.R_e[rows], pf.p_e[rows], pf.l[rows], pf.delta[rows],
                            pf.c[rows], batch, pf.const)
        assert np.allclose(pf.ep_ll[rows], fresh, rtol=1e-9, atol=1e-6)
        checked += 1
    assert checked > 50


def test_a_parameter_held_by_the_prior_stays_and_the_rest_still_moves():
    """A prior that leaves thy out holds it at 0; the move step still accepts."""
    from golden.model.prior import ObjectPrior, Prior
    table = DEMO.prior.objects[0]
    ranges = {p: v for p, v in table.ranges.items() if p != "thy"}
    prior = Prior(DEMO.prior.probe_length, (ObjectPrior("table", "plane", ranges),), DEMO.prior.noise)
    pf = ParticleFilter(prior, FilterConfig(particles=2000), seed=8)
    a, b = _segment("table")
    _steps(pf, range(a + 120))
    assert pf.stats["accepted"] > 0.1 * pf.stats["moves"] > 0
    assert np.all(pf.theta[pf.obj == 1, 4] == 0.0)
    objects, _ = pf.environment()
    assert objects[0].params["thy"] == 0.0 and objects[0].std["thy"] == 0.0


def test_too_few_particles_for_the_objects_is_a_named_error():
    from golden.model.filter import ConfigError
    from golden.model.prior import ObjectPrior, Prior
    balls = tuple(ObjectPrior(f"ball{i}", "sphere", DEMO.prior.objects[2].ranges) for i in range(6))
    with pytest.raises(ConfigError, match="too few"):
        ParticleFilter(Prior(DEMO.prior.probe_length, balls), FilterConfig(particles=10), seed=0)


def test_the_refinement_replaces_the_online_estimate_and_keeps_it_under_online():
    """run() refines the environment model over the samples the filter attributes (the
    table's first visit here); the filter's own estimate stays under ``online``; with
    refine=False the result is the online one alone."""
    args = (DEMO.prior, DEMO[0:_segment("table")[1] + 30], FilterConfig(particles=3000))
    ref, plain = (result_document(r) for r in (run(*args, seed=3), run(*args, seed=3, refine=False)))
    (table,), (online,) = ref["objects"], plain["objects"]
    assert table["online"] == {"params": online["params"], "std": online["std"]}
    assert ref["probe_length"]["online"] == plain["probe_length"]
    assert "online" not in online and "refinement" not in plain
    summary = ref["refinement"]
    assert summary["converged"] and summary["samples"]["table"] > 300
    truth = DEMO.truth.objects[0]["params"]
    for p, v in truth.items():
        assert abs(table["params"][p] - v) < 3 * table["std"][p], p
    assert abs(ref["probe_length"]["mean"] - DEMO.truth.probe_length) < 3 * ref["probe_length"]["std"]
    assert table["params"] != online["params"]


def _drum_filter(touched):
    """60 particles, all the drum at its truth; its memory (if ``touched``) has seen
    contacts within 5 cm of its frame's origin."""
    from golden.model.kinds import params_row
    from golden.model.memory import ObjectMemory
    pf = ParticleFilter(DEMO.prior, FilterConfig(particles=60), seed=0)
    row = params_row(DEMO.truth.objects[1]["params"])
    pf.obj[:], pf.theta[:], pf.c[:] = 2, row, DEMO.truth.probe_length
    pf._geometry(np.arange(pf.obj.size))
    if touched:
        x = np.append(row[pf.cols[2]], DEMO.truth.probe_length)
        pf.memory[2] = ObjectMemory.gaussian(x, np.diag(np.full(x.size, 1e-6)))
        pf.memory[2].seen = (np.full(3, -0.05), np.full(3, 0.05))
    return pf


def _on_the_drum(pf, along):
    """A measurement whose tip is on the drum's surface ``along`` m along its axis."""
    R_e, p_e = pf.R_e[0], pf.p_e[0]
    X = p_e + R_e @ np.array([0.0, along, 0.05])  # the cylinder's axis is its frame's y
    return Measurement(np.eye(3), X - DEMO.truth.probe_length * np.array([0.0, 0.0, 1.0]),
                       np.array([0.0, 0.0, 5.0]), np.zeros(3))


def test_a_touched_object_reaching_beyond_what_was_seen_pays_once():
    """17 cm along the axis, 10 cm beyond the seen box and its 2 cm margin: 0.10 / 0.03
    nats a particle, paid once; within the box, nothing."""
    pf = _drum_filter(touched=True)
    assert np.all(pf._extent(_on_the_drum(pf, 0.03)) == 0.0)
    far = _on_the_drum(pf, 0.17)
    assert np.allclose(pf._extent(far), -0.10 / 0.03)
    assert np.all(pf._extent(far) == 0.0)  # the particle already reaches there


def test_an_untouched_cylinder_is_unbounded_along_its_axis():
    pf = _drum_filter(touched=False)
    assert np.all(pf._extent(_on_the_drum(pf, 0.5)) == 0.0)
