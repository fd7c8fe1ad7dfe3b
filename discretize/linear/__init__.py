"""The loop linearized: the semi-discrete loop as a sparse linear system and the discretized
one-step map from CasADi's Jacobian of the step (for spectra and robustness margins)."""
