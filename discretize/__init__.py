"""Grids and schemes: the second-order characteristic kernel scheme, its CasADi Functions and
compiled evaluation, and the public kernel solvers."""

from ._arz_fv import ARZResult as ARZResult
from ._arz_fv import arz_adaptation as arz_adaptation
from ._arz_fv import simulate_arz as simulate_arz
from ._closed_loop import AdaptiveBackstepping as AdaptiveBackstepping
from ._closed_loop import Backstepping as Backstepping
from ._closed_loop import ExactKernels as ExactKernels
from ._closed_loop import KernelProvider as KernelProvider
from ._closed_loop import OpenLoop as OpenLoop
from ._closed_loop import SimulationBlowUp as SimulationBlowUp
from ._closed_loop import SimulationResult as SimulationResult
from ._closed_loop import simulate as simulate
from ._compiled import CompiledKernelFunctions as CompiledKernelFunctions
from ._compiled import build_kernel_functions as build_kernel_functions
from ._goursat import GoursatScheme as GoursatScheme
from ._goursat import GridError as GridError
from ._goursat import check_grid_size as check_grid_size
from ._goursat import lagrange_weights as lagrange_weights
from ._goursat import march_numpy as march_numpy
from ._identifier import AdaptationOptions as AdaptationOptions
from ._identifier import PassiveIdentifier as PassiveIdentifier
from ._kernels import BACKENDS as BACKENDS
from ._kernels import KernelRateSolution as KernelRateSolution
from ._kernels import KernelSolution as KernelSolution
from ._kernels import KernelSolver as KernelSolver
from ._kernels import apply_volterra as apply_volterra
from ._kernels import inverse_kernels as inverse_kernels
from ._kernels import solve_kernel_rates as solve_kernel_rates
from ._kernels import solve_kernels as solve_kernels
from ._kernels import triangle_view as triangle_view
from ._richardson import KernelErrorEstimate as KernelErrorEstimate
from ._richardson import RichardsonKernelSolution as RichardsonKernelSolution
from ._richardson import interpolate_correction as interpolate_correction
from ._transport import SCHEMES as SCHEMES
from ._transport import CFLError as CFLError
from ._transport import TransportScheme as TransportScheme
