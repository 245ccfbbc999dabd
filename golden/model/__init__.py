"""The floating-point model: object kinds, frames, the contact model, likelihoods, the
prior and the hybrid particle filter (the reference for every backend)."""
