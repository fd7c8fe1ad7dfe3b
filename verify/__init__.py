"""Bounds, certificates and proof checks built on the exact solvers."""

from ._bounds import BoundEstimate as BoundEstimate
from ._bounds import KernelBounds as KernelBounds
from ._bounds import LowerSearchOptions as LowerSearchOptions
from ._bounds import gronwall_kernel_bound as gronwall_kernel_bound
from ._bounds import kernel_bounds as kernel_bounds
from ._bounds import majorant_kernels as majorant_kernels
from ._bounds import majorant_plant as majorant_plant
from ._bounds import sensitivity_bounds as sensitivity_bounds
from ._bounds import sensitivity_norms as sensitivity_norms
from ._bounds import sensitivity_upper as sensitivity_upper
from ._bounds import weighted_majorant_plant as weighted_majorant_plant
from ._checks import arz_boundary_coefficient as arz_boundary_coefficient
from ._checks import identifier_boundary_residual as identifier_boundary_residual
from ._checks import kernel_pde_residual as kernel_pde_residual
from ._closed_form import arz_type_kernels as arz_type_kernels
from ._parameter_set import PARAMETER_SETS as PARAMETER_SETS
from ._parameter_set import ParameterSet as ParameterSet
from ._parameter_set import ParameterSetError as ParameterSetError
from ._parameter_set import parameter_set as parameter_set
