"""Shared test set-up. The helper modules beside this file are imported by name
(pytest puts this folder on ``sys.path``, also in each ``pytest-xdist`` worker):

- ``streams``: driving ``lib.stream`` interfaces in Amaranth's simulator (bounded runs,
  random stalls);
- ``cases``: particle/measurement batches near the surfaces of every kind, edge cases;
- ``oracle``: the independent closest-point oracle (all stationary points, mpmath).

Fixtures: ``demo0``, the built-in demonstration of seed 0 (built once per worker).
"""
import pytest

from golden.scenes.demo import make_demo


@pytest.fixture(scope="session")
def demo0():
    """The built-in demonstration, seed 0 (read-only: tests must not modify it)."""
    return make_demo(0)
