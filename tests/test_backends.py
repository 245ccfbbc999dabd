"""The fixed-point backend against the float one on the whole demonstration."""
import numpy as np
import pytest

from golden.fixed.model import FixedModel
from golden.model.filter import FilterConfig, run
from golden.scenes.score import param_differences


@pytest.mark.slow
def test_fixed_backend_agrees_with_float_on_the_demonstration(demo0):
    """Same seed and particle count: the same most probable object on >= 99.5% of the
    steps, parameter estimates within 0.5 mm and 5 mrad (about 1.5 minutes)."""
    demo = demo0
    config = FilterConfig(particles=3000)
    args = (demo.prior, demo, config, 0)
    res_float = run(*args)
    res_fixed = run(*args, backend=FixedModel(demo.prior.noise))
    agree = np.mean(np.array(res_fixed.map) == np.array(res_float.map))
    mm, mrad = param_differences(res_fixed, res_float)
    assert res_fixed.backend == "fixed"
    assert agree >= 0.995, agree
    assert mm <= 0.5 and mrad <= 5.0, (mm, mrad)
    assert [o.name for o in res_fixed.objects] == [o.name for o in res_float.objects]
