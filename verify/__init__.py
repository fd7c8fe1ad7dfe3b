"""Bounds, certificates and proof checks built on the exact solvers."""

from ._checks import arz_boundary_coefficient as arz_boundary_coefficient
from ._checks import identifier_boundary_residual as identifier_boundary_residual
from ._checks import kernel_pde_residual as kernel_pde_residual
from ._checks import target_system_residual as target_system_residual
from ._closed_form import arz_type_kernels as arz_type_kernels
from ._epsilon import BoundsError as BoundsError
from ._epsilon import DesignGains as DesignGains
from ._epsilon import Epsilon0Result as Epsilon0Result
from ._epsilon import L1Hypotheses as L1Hypotheses
from ._epsilon import ProofBounds as ProofBounds
from ._epsilon import TheoremConstants as TheoremConstants
from ._epsilon import maximize_epsilon0 as maximize_epsilon0
from ._epsilon import proof_constants as proof_constants
from ._spectrum import SpectrumRow as SpectrumRow
from ._spectrum import SpectrumTable as SpectrumTable
from ._spectrum import paper_spectra as paper_spectra
from ._spectrum import spectrum_row as spectrum_row
from ._spectrum import spectrum_sweep as spectrum_sweep
