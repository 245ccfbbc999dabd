"""Synthetic demonstrations and their scoring against the ground truth."""
