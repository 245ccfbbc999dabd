"""quadpf: which object a hand-held probe touches, and each object's pose and shape
(``docs/interfaces.md``). ``quadpf.Filter`` is the filter from Python."""
from .live import Filter, Step

__all__ = ["Filter", "Step"]
