"""hyperno: neural-operator adaptive boundary control of 2x2 hyperbolic PDEs and ARZ traffic.

The public API; the rooms are ``hyperno.symbolic``, ``hyperno.discretize``, ``hyperno.learn``
and ``hyperno.verify``.

Every name below is resolved on first access (PEP 562 ``__getattr__``): ``import hyperno`` itself
imports none of the rooms, so ``import hyperno.symbolic`` does not pay for ``discretize`` (scipy),
and nothing here ever imports torch. ``from hyperno import simulate`` and ``hyperno.simulate``
work as before.
"""

from typing import TYPE_CHECKING

from hyperno._lazy import lazy_attributes

__version__ = "0.1.0"

_NAMES: dict[str, str] = {
    # the rooms themselves
    "symbolic": "", "discretize": "", "learn": "", "verify": "",
    # closed loops and kernels
    "AdaptationOptions": "hyperno.discretize", "AdaptiveBackstepping": "hyperno.discretize",
    "Backstepping": "hyperno.discretize", "ExactKernels": "hyperno.discretize",
    "KernelProvider": "hyperno.discretize", "KernelRateSolution": "hyperno.discretize",
    "KernelSolution": "hyperno.discretize", "KernelSolver": "hyperno.discretize",
    "OpenLoop": "hyperno.discretize", "SimulationBlowUp": "hyperno.discretize",
    "inverse_kernels": "hyperno.discretize", "simulate": "hyperno.discretize",
    "simulate_arz": "hyperno.discretize", "solve_kernel_rates": "hyperno.discretize",
    "solve_kernels": "hyperno.discretize",
    # the steppable loop: plants, controllers, one driver, its failures
    "Controller": "hyperno.discretize", "HeldPolicy": "hyperno.discretize",
    "Measurement": "hyperno.discretize", "Linear2x2Plant": "hyperno.discretize",
    "ARZPlant": "hyperno.discretize", "run_loop": "hyperno.discretize",
    "SimulationError": "hyperno.discretize", "PositivityLoss": "hyperno.discretize",
    # problem definitions
    "ARZ": "hyperno.symbolic", "ParameterRates": "hyperno.symbolic",
    "Plant2x2": "hyperno.symbolic", "PlantParameterError": "hyperno.symbolic",
    # the paper's presets
    "PRESETS": "hyperno._scenarios", "SCENARIOS": "hyperno._scenarios",
    "paper_2x2_plant": "hyperno._scenarios",
    # errors
    "HypernoError": "hyperno._validation", "ParameterError": "hyperno._validation",
}

__all__ = sorted(n for n, m in _NAMES.items() if m)

__getattr__, __dir__ = lazy_attributes(__name__, _NAMES)

if TYPE_CHECKING:  # what the names are, for type checkers and IDEs
    from hyperno._scenarios import PRESETS as PRESETS
    from hyperno._scenarios import SCENARIOS as SCENARIOS
    from hyperno._scenarios import paper_2x2_plant as paper_2x2_plant
    from hyperno._validation import HypernoError as HypernoError
    from hyperno._validation import ParameterError as ParameterError
    from hyperno.discretize import AdaptationOptions as AdaptationOptions
    from hyperno.discretize import AdaptiveBackstepping as AdaptiveBackstepping
    from hyperno.discretize import ARZPlant as ARZPlant
    from hyperno.discretize import Backstepping as Backstepping
    from hyperno.discretize import Controller as Controller
    from hyperno.discretize import ExactKernels as ExactKernels
    from hyperno.discretize import HeldPolicy as HeldPolicy
    from hyperno.discretize import KernelProvider as KernelProvider
    from hyperno.discretize import KernelRateSolution as KernelRateSolution
    from hyperno.discretize import KernelSolution as KernelSolution
    from hyperno.discretize import KernelSolver as KernelSolver
    from hyperno.discretize import Linear2x2Plant as Linear2x2Plant
    from hyperno.discretize import Measurement as Measurement
    from hyperno.discretize import OpenLoop as OpenLoop
    from hyperno.discretize import PositivityLoss as PositivityLoss
    from hyperno.discretize import SimulationBlowUp as SimulationBlowUp
    from hyperno.discretize import SimulationError as SimulationError
    from hyperno.discretize import inverse_kernels as inverse_kernels
    from hyperno.discretize import run_loop as run_loop
    from hyperno.discretize import simulate as simulate
    from hyperno.discretize import simulate_arz as simulate_arz
    from hyperno.discretize import solve_kernel_rates as solve_kernel_rates
    from hyperno.discretize import solve_kernels as solve_kernels
    from hyperno.symbolic import ARZ as ARZ
    from hyperno.symbolic import ParameterRates as ParameterRates
    from hyperno.symbolic import Plant2x2 as Plant2x2
    from hyperno.symbolic import PlantParameterError as PlantParameterError
