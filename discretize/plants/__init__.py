"""The steppable plants: method-of-lines transport schemes, the linear 2x2 plant, and the
nonlinear ARZ model by conservative finite volumes."""
