"""The bit-accurate model of the datapath against the float golden model, and its
flags, saturation and input checks."""
import numpy as np
import pytest
from cases import NOISE_MODELS, edge_batch, float_distance, saturating_measurement, surface_batch, worst_errors
from common import CONST, NOISE
from root_error import root_errors

from golden.fixed import formats as FX
from golden.fixed.dataflow import Fmt, Graph, evaluate
from golden.fixed.formats import FORMATS as F
from golden.fixed.host import DatapathInputError, anchor_point, prepare_measurement, prepare_particles
from golden.fixed.lane import FAST_PARTICLE_INPUTS, GENERAL_INPUTS, PARTICLE_INPUTS, build_lane
from golden.fixed.model import FixedModel
from golden.fixed.ops import Op
from golden.model.backend import Geometry
from golden.model.kinds import KINDS
from golden.model.likelihood import log_lik
from golden.model.prior import Noise
from hdl.lane import particle_layout

ALL = list(KINDS.values())


@pytest.fixture(scope="module")
def model():
    return FixedModel(NOISE)


def _run(model, batch, meas=None):
    *geo, m = batch
    meas = m if meas is None else meas
    ll, r, flags = model.evaluate_regs(prepare_particles(*geo), prepare_measurement(meas, CONST))
    return F["ll"].real(ll), F["pos"].real(r), flags


CLOSED_KINDS, GENERAL_KINDS = ALL[:3], ALL[3:]


def _worst_errors(noise, kinds, rounds=6):
    assert FixedModel(noise).graph is FixedModel(NOISE).graph  # the noise model is data
    return worst_errors(noise, kinds, rounds)


@pytest.mark.parametrize("noise", list(NOISE_MODELS.values()), ids=list(NOISE_MODELS))
def test_closed_forms_match_float_for_every_noise_model(noise):
    """Distance within 10 um where |r| <= 20 mm; log L within 0.05 where log L > -50,
    on the board's kinds, for every noise model (the constants and the cone table are
    data of one graph)."""
    worst_r, worst_ll, seen = _worst_errors(noise, CLOSED_KINDS)
    assert min(seen.values()) >= 400, seen
    assert max(worst_r.values()) <= 10e-6, worst_r
    assert max(worst_ll.values()) <= 0.05, worst_ll


@pytest.mark.parametrize("noise", list(NOISE_MODELS.values()), ids=list(NOISE_MODELS))
def test_general_quadrics_match_float(noise):
    worst_r, worst_ll, seen = _worst_errors(noise, GENERAL_KINDS)
    assert min(seen.values()) > 200, seen
    assert max(worst_r.values()) <= 10e-6, worst_r
    assert max(worst_ll.values()) <= 0.05, worst_ll


def test_the_bisection_finds_the_exact_root_of_its_own_integers():
    """The Bernstein-form bisection and its chord step against exact integer bisection of
    P for the lane's own a_i, w_j, uhi (tests/root_error.py): the 12 steps leave a bracket
    of uhi 2**-12 (2.4e-4 uhi), and the chord through its ends puts u within 2.9e-6 of the
    exact root (a hard case next to an ellipsoid's pole) and 1e-8 at the median, where
    the bracket's midpoint is 1.2e-4 off at most and 2.5e-5 at the median."""
    err = root_errors(2)
    assert len(err) > 2500 and err.max() < 5e-6 and np.median(err) < 3e-8, (err.max(), np.median(err))


@pytest.mark.parametrize("noise, match", [
    (Noise(distance=5e-5), "distance = 5e-05 is outside"),
    (Noise(force=100.0), "force = 100.0 is outside"),
    (Noise(friction=0.9, force=1.0), "friction / force = 0.9 per N is above 0.6"),
    (Noise(unloaded_force=2.0, torque=0.01), "unloaded_force / torque = 200 per m"),
    (Noise(max_force=60.0, pull_force=1.0), "beyond the cone table's 64 N"),
])
def test_a_noise_model_outside_the_formats_is_a_clear_error(noise, match):
    with pytest.raises(DatapathInputError, match=match):
        FixedModel(noise)


def test_closed_form_edge_cases_match_float(model):
    """The sphere's centre and the cylinder's axis (exactly, on the fixed-point grid).
    The sphere's normal is e_z there in both models; on the cylinder's axis the float
    model takes e_z too, which the fast lane (one column of R_e a particle) does not
    hold: it flags the normal degenerate (phi = 0), as float does a cone's apex.  The
    distance is the same; next to them the normal is arbitrary."""
    rng = np.random.default_rng(3)
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, 300, [KINDS["sphere"], KINDS["cylinder"]])
    from golden.model.likelihood import Measurement
    p_m = F["pos"].real(F["pos"].quantise(meas.p_m))
    meas = Measurement(meas.R_m, p_m, meas.force, meas.torque)
    c = np.zeros_like(c)  # the tip at p_m: X exact
    R_e = np.broadcast_to(np.eye(3), R_e.shape).copy()
    p_e = np.broadcast_to(p_m, p_e.shape).copy()
    p_e[code == 2, 1] += 0.05  # along the cylinder's axis
    rad = rng.uniform(0.008, 0.014, code.size)  # |r| = rad: z below Z_CLAMP
    l = np.where(l > 0, 1.0 / rad[:, None] ** 2, 0.0)
    batch = (code, R_e, p_e, l, delta, c, meas)
    ll, r, flags = _run(model, batch)
    llf, _ = log_lik(*batch, CONST)
    assert np.abs(r - float_distance(*batch)).max() < 1e-6
    sph = code == 1
    ok = (llf > FX.LL_FLOOR) & sph
    assert ok.sum() > 50 and np.abs(ll - llf)[ok].max() < 0.05
    assert not np.any(flags[sph] & FX.FLAG_DEGENERATE)
    assert np.all(flags[~sph] & FX.FLAG_DEGENERATE)


def test_far_particles_saturate_to_the_floor_flagged(model):
    rng = np.random.default_rng(4)
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, 500, ALL)
    p_e = p_e + np.array([0.0, 0.0, 0.3])  # 30 cm away
    ll, r, flags = _run(model, (code, R_e, p_e, l, delta, c, meas))
    llf, _ = log_lik(code, R_e, p_e, l, delta, c, meas, CONST)
    below = llf < FX.LL_FLOOR  # (an infinite quadric may still pass near the point)
    assert below.mean() > 0.95
    assert np.all(ll[below] == FX.LL_FLOOR) and np.all(flags[below] & FX.FLAG_FAR)


def test_saturation_is_flagged_and_never_wraps(model):
    rng = np.random.default_rng(5)
    batch = edge_batch(rng, ALL)
    meas = saturating_measurement(batch[-1])
    ll, r, flags = _run(model, batch, meas)
    assert np.all(flags & FX.FLAG_OVERFLOW)  # |f_t| = 220 N does not fit +-128 N
    assert np.all(ll == FX.LL_FLOOR) and np.all(np.isfinite(r))
    # the position format's edge: d = X - p_e beyond +-8 m saturates, flagged
    ll, r, flags = _run(model, batch)
    code = batch[0]
    sat = (np.arange(code.size) % 8 == 5)
    assert np.all(flags[sat] & (FX.FLAG_OVERFLOW | FX.FLAG_FAR))
    assert np.all(ll[sat] == FX.LL_FLOOR)  # an overflow floors the result too
    assert np.all(ll[(flags & FX.FLAG_OVERFLOW) != 0] == FX.LL_FLOOR)


def test_unsupported_shapes_are_floored_and_flagged(model):
    rng = np.random.default_rng(6)
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, 200, ALL[3:])
    l = l * np.array([400.0, 1.0, 1.0])  # one semi-axis 20x shorter: aspect beyond 8
    ll, r, flags = _run(model, (code, R_e, p_e, l, delta, c, meas))
    assert np.all(flags & FX.FLAG_UNSUPPORTED) and np.all(ll == FX.LL_FLOOR)


def test_cone_apex_is_degenerate(model):
    rng = np.random.default_rng(8)
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, 50, [KINDS["cone"]])
    p_e = meas.p_m + c[:, None] * meas.R_m[:, 2]  # the tip at the apex, to the formats' rounding
    ll, r, flags = _run(model, (code, R_e, p_e, l, delta, c, meas))
    assert np.all(flags & FX.FLAG_DEGENERATE) and np.all(np.abs(r) <= 1e-6)


def test_no_contact_particles_get_the_measurement_value(model):
    rng = np.random.default_rng(9)
    code, *rest, meas = surface_batch(rng, 40, ALL)
    code = np.where(np.arange(40) % 2, -1, code)
    ll, r, flags = _run(model, (code, *rest, meas))
    regs = prepare_measurement(meas, CONST)
    assert np.all(ll[1::2] == F["ll"].real(regs["ll_none"])) and np.all(flags[1::2] == 0)


def test_guarded_evaluation_equals_full_evaluation(model):
    """The model evaluates a guarded node only where its guard holds; the HDL computes
    everything everywhere. Both give the same outputs and overflow bits."""
    rng = np.random.default_rng(10)
    for meas_of in (lambda m: m, saturating_measurement):
        *geo, meas = edge_batch(rng, ALL)
        code = geo[0]
        geo[0] = np.where(np.arange(code.size) % 9 == 0, -1, code)
        regs, mregs = prepare_particles(*geo), prepare_measurement(meas_of(meas), CONST)
        a, ova = evaluate(model.graph, regs, mregs)
        b, ovb = evaluate(model.graph, regs, mregs, masked=False)
        assert all(np.array_equal(a[k], b[k]) for k in a) and np.array_equal(ova, ovb)


def test_fast_lane_equals_the_full_lane_on_its_kinds():
    rng = np.random.default_rng(11)
    *geo, meas = edge_batch(rng, ALL[:3])
    fast, full = FixedModel(NOISE, general=False), FixedModel(NOISE)
    mregs = prepare_measurement(meas, CONST)
    a = fast.evaluate_regs(prepare_particles(*geo, general=False), mregs)
    b = full.evaluate_regs(prepare_particles(*geo), mregs)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_the_particle_inputs_are_the_documented_ones():
    """The full lane holds R_e, the fast one its axis column (the record's fields)."""
    for general, want in ((True, PARTICLE_INPUTS + GENERAL_INPUTS), (False, FAST_PARTICLE_INPUTS)):
        g = build_lane(general=general)
        assert [n.name for n in g.nodes if n.op is Op.INPUT and n.attrs["scope"] == "particle"] == want


def test_the_formats_table_sets_the_hardware_widths():
    g = build_lane(general=True)
    layout = particle_layout(g)
    for name, fmt_name in [("R00", "rot"), ("pe0", "pos"), ("c", "local"), ("rad", "local"), ("invS", "inv_scale"),
                           ("l0", "shape"), ("uhi_out", "u")]:
        assert layout[name].width == F[fmt_name].width
    assert g.outputs["ll"].fmt == F["ll"] and g.outputs["r"].fmt == F["pos"]


@pytest.mark.parametrize("bad, match", [
    (lambda a: {**a, "R_e": a["R_e"][:, :2]}, "R_e must have shape"),
    (lambda a: {**a, "kind": a["kind"].astype(float)}, "kind must be an integer array"),
    (lambda a: {**a, "kind": np.full_like(a["kind"], 9)}, "not a kind code"),
    (lambda a: {**a, "c": np.full_like(a["c"], np.nan)}, "c has non-finite"),
    (lambda a: {**a, "p_e": a["p_e"] + 20.0}, "does not fit"),
])
def test_bad_particle_input_is_a_clear_error(bad, match):
    rng = np.random.default_rng(12)
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, 10, ALL)
    args = bad(dict(kind=code, R_e=R_e, p_e=p_e, l=l, delta=delta, c=c))
    with pytest.raises(DatapathInputError, match=match):
        prepare_particles(**args)


def test_a_general_quadric_on_the_fast_lane_is_a_clear_error():
    rng = np.random.default_rng(13)
    *geo, meas = surface_batch(rng, 10, [KINDS["ellipsoid"]])
    with pytest.raises(DatapathInputError, match="general quadric"):
        FixedModel(NOISE, general=False).log_lik(Geometry(*geo), meas, CONST)


def test_bad_measurement_is_a_clear_error():
    rng = np.random.default_rng(14)
    *_, meas = surface_batch(rng, 2, ALL)
    from golden.model.likelihood import Measurement
    far = Measurement(meas.R_m, meas.p_m + 100.0, meas.force, meas.torque)
    with pytest.raises(DatapathInputError, match="p_m"):
        prepare_measurement(far, CONST)


def test_graph_rejects_bad_construction():
    g = Graph()
    a = g.input("a", Fmt(16, 8))
    with pytest.raises(ValueError, match="declared twice"):
        g.input("a", Fmt(16, 8))
    with pytest.raises(ValueError, match="formats differ"):
        g.mux(g.lt(a, a), a, g.cast(a, Fmt(20, 8)))
    with pytest.raises(ValueError, match="does not fit"):
        g.const(1000.0, Fmt(8, 4))
    with pytest.raises(ValueError, match="bisection steps"):
        build_lane(steps=2)
    with pytest.raises(TypeError, match="no noise model"):
        build_lane(NOISE)
    with pytest.raises(KeyError, match="missing particle input"):
        evaluate(g, {}, {})


def test_planes_and_cylinders_are_reanchored_at_the_measurement(model):
    """p_e 3 m away along a plane's or a cylinder's invariant axes: the same surface for
    float; the datapath's local range holds it only re-anchored (``anchor_point``), and
    then it matches float as closely as the surface's own cases; without, it is FAR."""
    rng = np.random.default_rng(5)
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, 600, [KINDS["plane"], KINDS["cylinder"]])
    plane = (code == KINDS["plane"].code)[:, None]
    far = p_e + 3.0 * np.where(plane, R_e[:, :, 0] - R_e[:, :, 1], R_e[:, :, 1])
    llf, _ = log_lik(code, R_e, p_e, l, delta, c, meas, CONST)
    llf_far, _ = log_lik(code, R_e, far, l, delta, c, meas, CONST)
    assert np.allclose(llf, llf_far, atol=1e-6)
    mregs = prepare_measurement(meas, CONST)
    ll, _, flags = model.evaluate_regs(
        prepare_particles(code, R_e, far, l, delta, c, anchor=anchor_point(meas.p_m)), mregs)
    ok = llf > -50
    assert ok.sum() > 200 and not np.any(flags[ok] & FX.FLAG_FAR)
    assert not np.any(flags & FX.FLAG_OVERFLOW)
    assert np.max(np.abs(F["ll"].real(ll) - llf)[ok]) <= 0.05
    ll, _, flags = model.evaluate_regs(prepare_particles(code, R_e, far, l, delta, c), mregs)
    assert np.all(flags & FX.FLAG_FAR) and not np.any(flags & FX.FLAG_OVERFLOW)
    assert np.all(F["ll"].real(ll) == FX.LL_FLOOR)


def test_a_sphere_beyond_the_local_range_is_far_not_an_overflow(model):
    """The tip on a sphere of radius 0.45 m, then 0.55 m: |X - p_e| beyond LOCAL_MAX on
    an axis is clamped by a compare, floored and flagged FAR (the local range's limit,
    not an overflow); within it, the contact is served."""
    rng = np.random.default_rng(6)
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, 50, [KINDS["sphere"]])
    tip = meas.p_m + c[:, None] * meas.R_m[:, 2]
    for radius in (0.45, 0.55):
        p_e, l = tip - [radius, 0.0, 0.0], np.full_like(l, radius**-2)
        ll, _, flags = model.evaluate_regs(prepare_particles(code, R_e, p_e, l, delta, c,
                                                             anchor=anchor_point(meas.p_m)),
                                           prepare_measurement(meas, CONST))
        far = radius > FX.LOCAL_MAX
        assert not np.any(flags & FX.FLAG_OVERFLOW)
        assert np.all(((flags & FX.FLAG_FAR) != 0) == far)
        assert np.all((F["ll"].real(ll) == FX.LL_FLOOR) == far)


def test_noise_constants_are_mantissa_and_exponent_over_their_ranges():
    """Each 1/sigma = m 2**(k + e0), m in [1, 2) to 2**-17 relative, k within its 4 bits
    at both ends of the sigma's range (NOISE_SCALES' e0 is floor(log2(1/high)))."""
    from golden.fixed.host import _mantissa_exponent
    for s, (sigma, e0) in FX.NOISE_SCALES.items():
        lo, hi = FX.NOISE_RANGES[sigma]
        assert e0 == int(np.floor(np.log2(1.0 / hi)))
        for v in np.geomspace(1.0 / hi, 1.0 / lo, 200):
            m, k = _mantissa_exponent(v, e0)
            assert 1.0 <= m < 2.0 and 0 <= k <= 15, (s, v, m, k)
            assert abs(m * 2.0**(k + e0) / v - 1) <= 2.0**-17


def test_the_batch_sum_equals_its_measurements_across_anchor_cells(model):
    """log_lik_sum re-anchors p_e once per anchor cell: the weighted sum of log_lik over
    measurements in four cells."""
    from golden.model.likelihood import Batch, Measurement
    rng = np.random.default_rng(1)
    code, R_e, p_e, l, delta, c, m = surface_batch(rng, 500, ALL)
    ms = [Measurement(m.R_m, m.p_m + [0.07 * h, 0.0, -0.05 * h], m.force, m.torque) for h in range(6)]
    assert len({tuple(anchor_point(x.p_m)) for x in ms}) >= 3
    w = np.linspace(0.5, 1.5, len(ms))
    got = model.log_lik_sum(Geometry(code, R_e, p_e, l, delta, c), Batch.stack(ms, w, CONST), CONST)
    want = sum(wh * model.log_lik(Geometry(code, R_e, p_e, l, delta, c), mh, CONST)[0] for mh, wh in zip(ms, w))
    assert np.allclose(got, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("k", [1, 5, 12])
def test_a_bisection_step_is_exact_de_casteljau_rounded_once(k):
    """One Bernstein step (``bisect_step``) against exact integers: the halves at 1/2
    (de Casteljau, no rounding), the one whose ends P changes sign between, rounded half
    up once to ``step_fmt(k)``, then doubled while all seven fit half the range (at
    most twice); coefficients of every size, ties and zeros at the midpoint."""
    from math import comb

    from golden.fixed.bisection import bisect_step, step_fmt
    from golden.fixed.dataflow import BOOL
    fi, fo = step_fmt(k - 1), step_fmt(k)
    g = Graph()
    b = [g.input(f"b{m}", fi) for m in range(7)]
    outside = g.input("outside", BOOL)
    half, go = bisect_step(g, b, outside, k)
    for j, h in enumerate(half):
        g.output(f"h{j}", h)
    g.output("go", go)
    rng = np.random.default_rng(k)
    n = 3000
    scale = 2.0 ** rng.integers(0, fi.width - 1, (n, 1))  # small ones get doubled
    raw = np.clip(np.round(rng.uniform(-1, 1, (n, 7)) * scale), fi.lo, fi.hi).astype(np.int64)
    raw[:200] = rng.choice([fi.lo, fi.hi, 0, 1, -1], (200, 7))  # extremes, zero midpoints
    out_bit = rng.integers(0, 2, n)
    got, ovf = evaluate(g, {**{f"b{m}": raw[:, m] for m in range(7)}, "outside": out_bit}, {})
    s = fo.frac - fi.frac  # <= 0: the halves are rounded to fewer fractional bits
    lim = 1 << (fo.width - 2)  # half the range of fo (BERN_INT integer bits)
    clipped = np.zeros(n, dtype=bool)  # a half at the top of the range rounds past it
    for i in range(n):
        c = [int(x) for x in raw[i]]
        # level j of de Casteljau at 1/2, times 2**j: exact integers
        left = [sum(comb(j, t) * c[t] for t in range(j + 1)) for j in range(7)]
        right = [sum(comb(6 - j, t) * c[j + t] for t in range(7 - j)) for j in range(7)]
        mid = left[6]
        go_i = mid > 0 if out_bit[i] else mid < 0
        exact = [(right[j], 6 - j) if go_i else (left[j], j) for j in range(7)]  # (num, log2 den)
        h = []
        for num, e in exact:  # round half up: floor(num / 2**(e - s) + 1/2)
            d = e - s
            v = (2 * num + (1 << d)) >> (d + 1) if d > 0 else num << -d
            clipped[i] |= not fo.lo <= v <= fo.hi
            h.append(min(max(v, fo.lo), fo.hi))
        for _ in range(2):
            if all(-lim <= v < lim for v in h):
                h = [2 * v for v in h]
        assert [int(got[f"h{j}"][i]) for j in range(7)] == h, i
        assert bool(got["go"][i]) == go_i, i
    assert np.array_equal(ovf, clipped) and clipped.any(), (ovf.sum(), clipped.sum(), (ovf & ~clipped).sum())
