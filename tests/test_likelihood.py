"""The measurement model: residue algebra, unilateral contact, no contact, faults."""
import numpy as np
import pytest

from golden.model.frames import R_to_quat, euler_to_R
from golden.model.kinds import KINDS, shape_terms
from golden.model.likelihood import Constants, Measurement, log_lik, log_lik_none
from golden.model.prior import Noise

C = Constants.from_noise(Noise())
C0 = Constants.from_noise(Noise(friction=0.0))  # the paper's frictionless residue
PROBE = 0.1


def _table_particle(pz=0.0):
    return (np.array([KINDS["plane"].code]), np.eye(3)[None], np.array([[0, 0, pz]]),
            np.zeros((1, 3)), np.zeros(1), np.array([PROBE]))


def _meas(force_world, tilt=0.3, tip=(0.01, 0.02, 0.0)):
    R = euler_to_R(np.pi + tilt, 0.2, 0.5)  # the probe points down, tilted
    p = np.asarray(tip) - PROBE * R[:, 2]
    F = np.asarray(force_world, float)
    M = np.cross(PROBE * R[:, 2], F)
    return Measurement.from_sample(p, R_to_quat(R), np.concatenate([R.T @ F, R.T @ M]))


def test_residue_equals_weighted_least_squares():
    """phi and e^T K e are eq. 6's weighted pseudo-inverse with W = [n; 0] about the
    contact point (eq. 20), and the result does not depend on how n is scaled."""
    rng = np.random.default_rng(0)
    F = rng.normal(size=3) * 4 + [0, 0, 8]
    m = _meas(F)
    m = Measurement(m.R_m, m.p_m, m.force, m.torque + rng.normal(size=3) * 0.2)
    ll, _ = log_lik(*_table_particle(), m, C0)
    a = m.R_m[:, 2] * PROBE
    w_tip = np.concatenate([m.force, m.torque - np.cross(a, m.force)])
    K = np.diag([C.k_f] * 3 + [C.k_m] * 3)
    for scale in (1.0, 7.5):
        W = np.array([0, 0, scale, 0, 0, 0])
        phi = (W @ K @ w_tip) / (W @ K @ W)
        e = W * phi - w_tip
        assert phi * scale == pytest.approx(m.force[2])
        expect = C0.log_norm_contact - 0.5 * e @ K @ e + C0.log_p_phi - np.log(2 * np.pi * 3.0**2)
        correction = C0.k_c * PROBE**2  # the force noise's share of the tip moment
        assert ll[0] == pytest.approx(expect + correction, rel=1e-12)


def test_friction_cone_is_free_inside_and_gaussian_outside():
    """Inside |f_t| <= mu phi the tangential force costs nothing; beyond it, s_F."""
    lls = []
    for ft in (0.0, 1.0, 2.9, 4.0, 6.0):  # phi = 10 N, mu = 0.3: cone radius 3 N
        ll, _ = log_lik(*_table_particle(), _meas([ft, 0, 10.0]), C)
        lls.append(ll[0])
    assert lls[0] == pytest.approx(lls[1], abs=1e-9) and lls[0] == pytest.approx(lls[2], abs=1e-9)
    assert lls[0] - lls[3] == pytest.approx(0.5 * (1.0 / 3.0) ** 2, rel=1e-6)
    assert lls[0] - lls[4] == pytest.approx(0.5 * (3.0 / 3.0) ** 2, rel=1e-6)


def test_tip_friction_does_not_bias_the_probe_length():
    """A tangential (friction) force at the tip leaves no moment residue for the true
    probe length, so the wrench alone prefers the true c (on noise-free data: without the
    noise correction, which is exact in expectation over noisy data)."""
    R = euler_to_R(np.pi + 0.4, 0.1, 0.0)
    F = np.array([2.5, 0.0, 10.0])
    M = np.cross(PROBE * R[:, 2], F)
    meas = Measurement.from_sample(np.array([0.0, 0.0, 0.0]) - PROBE * R[:, 2], R_to_quat(R),
                                   np.concatenate([R.T @ F, R.T @ M]))
    cs = np.linspace(PROBE - 0.02, PROBE + 0.02, 41)
    n = cs.size
    kind, _, _, l, d, _ = _table_particle()
    # The table through the tip for every c, so that only the wrench term differs.
    pe = np.column_stack([np.zeros(n), np.zeros(n), (meas.p_m + cs[:, None] * R[:, 2])[:, 2]])
    ll, _ = log_lik(np.repeat(kind, n), np.repeat(np.eye(3)[None], n, 0), pe, np.zeros((n, 3)),
                    np.zeros(n), cs, meas, Constants(**{**C.__dict__, "k_c": 0.0}))
    assert cs[np.argmax(ll)] == pytest.approx(PROBE)


def test_contact_wins_with_force_and_loses_without_or_pulling():
    """A perfect contact geometry beats no contact only when it pushes with some newtons."""
    push = _meas([0, 0, 10.0])
    ll, _ = log_lik(*_table_particle(), push, C)
    assert ll[0] > log_lik_none(push, C) + 100
    for F in ([0, 0, 0.0], [0, 0, -5.0], [0, 0, 1.0]):
        m = _meas(F)
        ll, _ = log_lik(*_table_particle(), m, C)
        assert ll[0] < log_lik_none(m, C), F


def test_distance_enters_as_gaussian():
    m = _meas([0, 0, 10.0])
    ll0, _ = log_lik(*_table_particle(0.0), m, C)
    ll1, _ = log_lik(*_table_particle(0.005), m, C)  # the table 5 mm higher: r = -5 mm
    assert ll0[0] - ll1[0] == pytest.approx(0.5 * (0.005 / 0.0025) ** 2, rel=1e-9)


def test_no_contact_kind_gets_the_shared_value():
    m = _meas([0, 0, 0.3])
    kind, R, p, l, d, c = _table_particle()
    ll, flags = log_lik(np.array([-1]), R, p, l, d, c, m, C)
    assert ll[0] == log_lik_none(m, C) and flags[0] == 0


def test_cone_apex_is_flagged_not_nan():
    """A contact point at a cone's apex has no normal: flagged, finite, no NaN."""
    kind = KINDS["cone"]
    row = np.array([[0, 0, 0, 0, 0, 0, 0.05, 0.05, 0.05]])
    l, d = shape_terms(np.array([kind.code]), row)
    m = Measurement(np.eye(3), np.array([0, 0, -PROBE]), np.array([0, 0, 10.0]), np.zeros(3))
    ll, flags = log_lik(np.array([kind.code]), np.eye(3)[None], np.zeros((1, 3)), l, d,
                        np.array([PROBE]), m, C)
    assert flags[0] == 1 and np.isfinite(ll[0])


def test_no_contact_wins_below_the_documented_force():
    """The crossover from no contact to contact, for a perfect contact geometry, lies
    between 1.5 and 1.9 N with the default sigmas (likelihood.py's docstring)."""
    def margin(F):
        m = Measurement(np.eye(3), np.array([0, 0, -PROBE]), np.array([0, 0, F]), np.zeros(3))
        ll, _ = log_lik(*_table_particle(), m, C)
        return ll[0] - log_lik_none(m, C)
    assert margin(1.5) < 0 < margin(1.9)


def _small_tilt_contacts(n, c_true, rng):
    """n plane contacts with tilts within 15 degrees, 5-15 N, friction 0.15, the sensor's
    noise (0.3 N, 0.02 Nm per axis) on the wrench in the tool frame."""
    out = []
    for _ in range(n):
        tilt, az = np.radians(15) * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        R = euler_to_R(np.pi + tilt * np.cos(az), tilt * np.sin(az), rng.uniform(-np.pi, np.pi))
        tip = np.r_[rng.uniform(-0.1, 0.1, 2), 0.0]
        phi, beta = rng.uniform(5, 15), rng.uniform(0, 2 * np.pi)
        F = phi * np.array([0.15 * np.cos(beta), 0.15 * np.sin(beta), 1.0])
        M = np.cross(c_true * R[:, 2], F)
        w = np.concatenate([R.T @ F, R.T @ M]) + rng.normal(size=6) * np.r_[[0.3] * 3, [0.02] * 3]
        out.append(Measurement.from_sample(tip - c_true * R[:, 2], R_to_quat(R), w))
    return out


def _argmax_c(meas, const, cs=(0.08, 0.10, 0.12)):
    """The probe length that maximises the summed log-likelihood of a known table (the
    distance made uninformative): the sum is quadratic in c, so three values fix it."""
    tot = []
    for c in cs:
        kind, R_e, p_e, l, delta, _ = _table_particle()
        tot.append(sum(log_lik(kind, R_e, p_e, l, delta, np.array([c]), m, const)[0][0] for m in meas))
    a, b, _ = np.polyfit(cs, tot, 2)
    return -b / (2 * a), 1 / np.sqrt(-2 * a)  # the optimum and its Laplace std


def test_tip_moment_probe_length_is_unbiased_at_small_tilts():
    """Errors in variables: the tip moment m - c (z x f) holds the noisy force as exact,
    which pulls c short at small tilts (the force noise's share c (z x n_f) dilutes the
    regression); the corrected score (likelihood.py) removes it. The uncorrected residue
    is checked to be off, so the test can fail."""
    rng = np.random.default_rng(7)
    c_true = 0.1
    meas = _small_tilt_contacts(3000, c_true, rng)
    noise = Noise(force=1.0, torque=0.05, distance=0.1, friction=0.15)
    const = Constants.from_noise(noise)
    c_hat, std = _argmax_c(meas, const)
    c_naive, _ = _argmax_c(meas, Constants(**{**const.__dict__, "k_c": 0.0}))
    assert abs(c_hat - c_true) < 3 * std, (c_hat, std)
    assert c_true - c_naive > 4 * std, (c_naive, std)
