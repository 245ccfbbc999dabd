"""The bit-accurate fixed-point model of the datapath: ``formats`` (the one table of
formats), ``ops`` (the operations), ``dataflow`` (the graph and its exact NumPy
semantics), ``compiled`` (the same semantics as one Numba loop), ``lane`` (the lane
described once as a graph) and ``bisection`` (its root finder), ``host`` (the
registers the host prepares), ``model`` (``FixedModel``, the ``fixed`` backend)."""
