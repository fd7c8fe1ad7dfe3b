"""Bounds, certificates and proof checks built on the exact solvers."""

from ._checks import kernel_pde_residual as kernel_pde_residual
from ._closed_form import arz_type_kernels as arz_type_kernels
