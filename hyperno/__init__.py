"""hyperno: neural-operator adaptive boundary control of 2x2 hyperbolic PDEs and ARZ traffic.

The public API; the rooms are ``hyperno.symbolic``, ``hyperno.discretize``, ``hyperno.learn``
and ``hyperno.verify``.
"""

from hyperno.discretize import AdaptationOptions as AdaptationOptions
from hyperno.discretize import AdaptiveBackstepping as AdaptiveBackstepping
from hyperno.discretize import Backstepping as Backstepping
from hyperno.discretize import ExactKernels as ExactKernels
from hyperno.discretize import KernelProvider as KernelProvider
from hyperno.discretize import KernelRateSolution as KernelRateSolution
from hyperno.discretize import KernelSolution as KernelSolution
from hyperno.discretize import KernelSolver as KernelSolver
from hyperno.discretize import OpenLoop as OpenLoop
from hyperno.discretize import SimulationBlowUp as SimulationBlowUp
from hyperno.discretize import inverse_kernels as inverse_kernels
from hyperno.discretize import simulate as simulate
from hyperno.discretize import simulate_arz as simulate_arz
from hyperno.discretize import solve_kernel_rates as solve_kernel_rates
from hyperno.discretize import solve_kernels as solve_kernels
from hyperno.symbolic import ARZ as ARZ
from hyperno.symbolic import ParameterRates as ParameterRates
from hyperno.symbolic import Plant2x2 as Plant2x2
from hyperno.symbolic import PlantParameterError as PlantParameterError

from ._scenarios import PRESETS as PRESETS
from ._scenarios import SCENARIOS as SCENARIOS
from ._scenarios import paper_2x2_plant as paper_2x2_plant

__version__ = "0.1.0"
