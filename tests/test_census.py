"""golden/fixed/census.py: the fixed backend's flags counted by bit, and the nodes that
clipped named, over a run."""
import numpy as np
from cases import surface_batch
from common import CLOSED, CONST, MODEL

from golden.fixed.census import FlagCensus
from golden.fixed.formats import FLAG_FAR, FLAG_OVERFLOW
from golden.model.backend import Geometry, check_backend
from golden.model.likelihood import Measurement


def test_the_census_counts_each_bit_and_names_the_clipped_nodes():
    code, *geo, meas = surface_batch(np.random.default_rng(0), 2000, CLOSED)
    census = check_backend(FlagCensus(MODEL))
    geometry = Geometry(code, *geo)
    ll, flags = census.log_lik(geometry, meas, CONST)
    assert np.array_equal(ll, MODEL.log_lik(geometry, meas, CONST)[0])  # the model's numbers, unchanged
    assert census.bits["far"] == np.count_nonzero(flags & FLAG_FAR) > 0 and census.bits["overflow"] == 0
    hard = Measurement(meas.R_m, meas.p_m, 40 * meas.force, 40 * meas.torque)  # beyond the wrench's range
    _, flags = census.log_lik(geometry, hard, CONST)
    over = np.count_nonzero(flags & FLAG_OVERFLOW)
    assert census.bits["overflow"] == over > 0
    assert sum(census.clipped.values()) >= over and census.to_json()["clipped_nodes"]
