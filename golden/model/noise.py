"""The wrench sensor's own noise, measured in free space (beyond the paper).

The prior's ``unloaded_force`` and ``unloaded_torque`` are a guess of the sensor's
sigmas; two terms rest on them: the no-contact likelihood (eq. 21) and the tip moment's
corrected score, which removes the force noise's share of |m - c z x f|^2 (a share
taken for 0.3 N where the sensor has 0.6 N leaves the probe length 6-7% short, and one
taken too large leaves it long). Where the filter is sure the probe touches nothing,
the measured wrench is the sensor's noise alone, so each such step is a sample of it:
the sigmas are the prior's guess, worth ``PRIOR_SAMPLES`` steps, updated by the free
steps' mean square (a conjugate, inverse-gamma update of a zero-mean variance)."""
import math
from dataclasses import replace

from .prior import Noise

__all__ = ["FREE_PROB", "PRIOR_SAMPLES", "UNMEASURED", "FreeSpaceNoise"]

FREE_PROB = 0.99  # a step is a free-space sample where P(no contact) is at least this
PRIOR_SAMPLES = 50  # the prior's sigmas count as this many free steps
REFRESH = 50  # the estimate is taken up every this many free steps
# Until then no contact allows a sensor twice or four times noisier than the prior's guess
# (log weight, scale): at the guessed noise this costs 0.15 nats a step, at twice it saves 3.7.
UNMEASURED = ((math.log(0.8), 1.0), (math.log(0.15), 2.0), (math.log(0.05), 4.0))
MAX_FACTOR = 4.0  # the estimate stays within this factor of the prior's (a wrench offset is not noise)


class FreeSpaceNoise:
    """Free-space steps of the wrench, and the unloaded sigmas they give."""

    def __init__(self, noise: Noise):
        self.prior, self.steps = noise, 0
        self.ff = self.mm = 0.0  # sums of |f|^2 and |m|^2 over the free steps (world frame)

    def add(self, meas):
        """Count a free-space step; True when the estimate is due to be taken up."""
        self.steps += 1
        self.ff += float(meas.force @ meas.force)
        self.mm += float(meas.torque @ meas.torque)
        return self.steps % REFRESH == 0

    def sigmas(self):
        """(force, torque) sigmas per axis."""
        n0, n = PRIOR_SAMPLES, self.steps
        p_f, p_m = self.prior.unloaded_force, self.prior.unloaded_torque
        s_f = math.sqrt((3 * n0 * p_f**2 + self.ff) / (3 * (n0 + n)))
        s_m = math.sqrt((3 * n0 * p_m**2 + self.mm) / (3 * (n0 + n)))
        return (min(max(s_f, p_f / MAX_FACTOR), p_f * MAX_FACTOR), min(max(s_m, p_m / MAX_FACTOR), p_m * MAX_FACTOR))

    def noise(self):
        """The prior's noise model with the measured unloaded sigmas."""
        s_f, s_m = self.sigmas()
        return replace(self.prior, unloaded_force=s_f, unloaded_torque=s_m)

    def to_json(self):
        """The result file's ``sensor_noise``."""
        s_f, s_m = self.sigmas()
        return {"force": s_f, "torque": s_m, "free_steps": self.steps}
