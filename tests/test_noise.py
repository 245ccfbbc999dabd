"""The wrench sensor's free-space noise (golden/model/noise.py) and the no-contact
likelihood's mixture until it is measured."""
import math
from dataclasses import replace

import numpy as np

from golden.model.likelihood import Constants, Measurement, log_lik_none
from golden.model.noise import MAX_FACTOR, PRIOR_SAMPLES, REFRESH, UNMEASURED, FreeSpaceNoise
from golden.model.prior import Noise

NOISE = Noise(unloaded_force=0.3, unloaded_torque=0.02)


def _free(rng, s_f, s_m, n):
    return [Measurement(np.eye(3), np.zeros(3), s_f * rng.standard_normal(3), s_m * rng.standard_normal(3))
            for _ in range(n)]


def test_the_free_steps_measure_a_sensor_twice_as_noisy_as_the_prior_says():
    rng = np.random.default_rng(0)
    tracker = FreeSpaceNoise(NOISE)
    due = [tracker.add(m) for m in _free(rng, 0.6, 0.04, 500)]
    assert sum(due) == 500 // REFRESH
    s_f, s_m = tracker.sigmas()
    # the prior's guess counts as PRIOR_SAMPLES steps: sqrt((50 * 0.09 + 500 * 0.36) / 550) = 0.579
    expect = math.sqrt((PRIOR_SAMPLES * 0.3**2 + 500 * 0.6**2) / (PRIOR_SAMPLES + 500))
    assert abs(s_f - expect) < 0.03 and abs(s_m - expect / 15) < 0.002
    assert tracker.noise().unloaded_force == s_f and tracker.to_json()["free_steps"] == 500


def test_the_measured_sigma_stays_within_its_bound_of_the_prior():
    tracker = FreeSpaceNoise(NOISE)
    for m in _free(np.random.default_rng(1), 5.0, 0.5, 300):  # an offset, not noise
        tracker.add(m)
    assert tracker.sigmas() == (0.3 * MAX_FACTOR, 0.02 * MAX_FACTOR)


def test_no_contact_allows_a_noisier_sensor_until_it_is_measured():
    """At the prior's own noise the mixture costs under 0.25 nats a step; at twice it,
    it gains more than 3 (noise.UNMEASURED)."""
    rng = np.random.default_rng(2)
    single, mixed = Constants.from_noise(NOISE), Constants.from_noise(NOISE, UNMEASURED)
    at_prior = np.mean([log_lik_none(m, single) - log_lik_none(m, mixed) for m in _free(rng, 0.3, 0.02, 400)])
    twice = np.mean([log_lik_none(m, mixed) - log_lik_none(m, single) for m in _free(rng, 0.6, 0.04, 400)])
    assert 0.0 < at_prior < 0.25 and twice > 3.0
    assert replace(mixed, none_mix=((0.0, 1.0),)) == single
