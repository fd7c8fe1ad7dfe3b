"""The closed loop in generated C: the adaptive step as a CasADi Function and its compiled
driver."""
