"""The software models: the floating-point filter (``golden.model``), the bit-accurate
fixed-point datapath (``golden.fixed``), synthetic demonstrations and scoring
(``golden.scenes``)."""
