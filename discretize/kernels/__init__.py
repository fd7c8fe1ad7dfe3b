"""The backstepping kernels on the triangle: the second-order characteristic Goursat scheme,
its CasADi Functions and compiled evaluation, the public solvers (kernels, their time
derivative, the inverse kernels) and the Richardson-extrapolated kernels layered over them."""
