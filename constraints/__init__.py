"""The board files: clock, PLL and resources per board (``<board>.toml``), installed
with the gateware as ``hdl.boards`` (see README.md here)."""
