"""Datasets, DeepONet models and training of the parameter-to-kernel operator (not yet built)."""
