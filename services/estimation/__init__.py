"""Estimation: joint values of a learned model from new images (image sets, recorded sequences)."""
