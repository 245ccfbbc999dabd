"""The moves against impoverishment (golden/model/moves.py), on toy targets whose answer
is known in closed form."""
import numpy as np

from golden.model.moves import RandomWalk, Tempering

BOX = (np.array([-50.0]), np.array([50.0]))


def _gauss(x, mean, sd):
    return -0.5 * ((x - mean) / sd) ** 2 - np.log(sd * np.sqrt(2 * np.pi))


def _temper(x, b, z, sd, rng, tempering=Tempering()):
    """Temper a weighted sample (x, b) of N(0, 1) into a measurement z ~ N(x, sd^2)."""
    walk = RandomWalk(steps=4, max_steps=6)
    stats = {"moves": 0, "accepted": 0}

    def at(phi, xs, idx):
        def target(ys, ll=None):
            ll = phi * _gauss(z, ys[:, 0], sd) if ll is None else ll
            return _gauss(ys[:, 0], 0.0, 1.0) + ll, ll

        cov = np.cov(xs[:, 0]).reshape(1, 1) + 1e-6
        xs, _, _ = walk.move(xs, target(xs), target, cov, BOX, rng, stats)
        return xs, _gauss(z, xs[:, 0], sd)

    inc = _gauss(z, x[:, 0], sd)
    ideal = _gauss(z, z, sd)
    assert tempering.needed(b, inc, ideal - 8.0)
    return tempering.move(x, b, inc, at, rng, stats, ideal), stats


def test_tempering_estimates_the_predictive_likelihood_of_a_measurement_in_the_tail():
    """A measurement 3.5 prior sigmas out, 20 times narrower than the prior: one
    reweighting of 2,000 draws rests on the few that landed near it; tempering moves
    the cloud there and recovers log p(z) and the posterior's mean and spread."""
    rng = np.random.default_rng(3)
    z, sd = 3.5, 0.05
    truth = _gauss(z, 0.0, np.sqrt(1 + sd**2))
    post_mean, post_sd = z / (1 + sd**2), np.sqrt(sd**2 / (1 + sd**2))
    errors, one_shot = [], []
    for _ in range(5):
        x = rng.standard_normal((2000, 1))
        b = np.full(2000, -np.log(2000))
        (xt, bt, log_z, idx), stats = _temper(x, b, z, sd, rng)
        errors.append(log_z - truth)
        one_shot.append(np.logaddexp.reduce(b + _gauss(z, x[:, 0], sd)) - truth)
        w = np.exp(bt)
        mean = float(w @ xt[:, 0])
        spread = float(np.sqrt(w @ (xt[:, 0] - mean) ** 2))
        assert abs(mean - post_mean) < 0.01
        assert 0.7 * post_sd < spread < 1.3 * post_sd
        assert idx.shape == (2000,) and stats["temper_stages"] > 2
    assert abs(np.mean(errors)) < 0.1 and np.max(np.abs(errors)) < 0.4, errors
    assert np.sqrt(np.mean(np.square(errors))) < 0.5 * np.sqrt(np.mean(np.square(one_shot))), (errors, one_shot)


def test_tempering_recovers_a_cloud_that_misfits_as_a_whole():
    """A cloud of N(0, 1) that sits 4 sigmas off (a narrow sample at x = -3, weighted as
    if it were the prior: its ESS survives the measurement, its mass does not): the
    stages bounded by the misfit move it to the measurement, where one reweighting
    would leave it where it was."""
    rng = np.random.default_rng(5)
    z, sd = 0.5, 0.1
    x = -3.0 + 0.05 * rng.standard_normal((1000, 1))
    b = np.full(1000, -np.log(1000))
    (xt, bt, log_z, _), _ = _temper(x, b, z, sd, rng)
    w = np.exp(bt)
    assert abs(float(w @ xt[:, 0]) - z / (1 + sd**2)) < 0.05
    one_shot = np.logaddexp.reduce(b + _gauss(z, x[:, 0], sd))
    assert log_z > one_shot + 100  # the stages found the measurement; one reweighting did not


def test_tempering_is_not_needed_where_the_cloud_fits():
    rng = np.random.default_rng(1)
    x = 0.5 + 0.01 * rng.standard_normal(500)
    b = np.full(500, -np.log(500))
    inc = _gauss(0.5, x, 0.1)
    assert not Tempering().needed(b, inc, _gauss(0.5, 0.5, 0.1) - 8.0)
    assert not Tempering().needed(np.full(500, -np.inf), inc, 0.0)  # a class without mass
