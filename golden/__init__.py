"""Golden reference: the floating-point hybrid particle filter of quadric contacts."""
