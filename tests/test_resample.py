import numpy as np
import pytest

from golden.model.resample import RESAMPLERS


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_counts_follow_the_weights(name):
    rng = np.random.default_rng(0)
    w = rng.random(50) ** 4
    w /= w.sum()
    counts = np.zeros(50)
    for _ in range(400):
        counts += np.bincount(RESAMPLERS[name](w, rng), minlength=50)
    assert np.allclose(counts / counts.sum(), w, atol=0.01)


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_round_off_below_one_is_guarded(name):
    """Cumulative weights that end below 1 (round-off) never index past the end."""
    rng = np.random.default_rng(1)
    w = np.full(1000, (1 - 1e-9) / 1000)  # sums to 1 - 1e-9
    w[-1] = 0.0
    for _ in range(50):
        idx = RESAMPLERS[name](w, rng)
        assert idx.size == 1000 and idx.max() < 1000
