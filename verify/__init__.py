"""Bounds, certificates and proof checks built on the exact solvers."""

from ._checks import arz_boundary_coefficient as arz_boundary_coefficient
from ._checks import identifier_boundary_residual as identifier_boundary_residual
from ._checks import kernel_pde_residual as kernel_pde_residual
from ._checks import target_system_residual as target_system_residual
from ._closed_form import arz_type_kernels as arz_type_kernels
