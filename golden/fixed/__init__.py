"""The bit-accurate fixed-point model of the datapath: the formats table, the dataflow
graph and its exact NumPy semantics, the lane described once, the host's preparation."""
