"""CasADi expressions of the models: kernel equations (corrected and as printed), their time
derivative, problem definitions, and C code generation with an on-disk cache."""

from ._arz import ARZ as ARZ
from ._arz import kmh as kmh
from ._arz import paper_arz as paper_arz
from ._arz import to_veh_per_km as to_veh_per_km
from ._arz import veh_per_km as veh_per_km
from ._codegen import DEFAULT_FLAGS as DEFAULT_FLAGS
from ._codegen import CacheDirError as CacheDirError
from ._codegen import CompiledLibrary as CompiledLibrary
from ._codegen import CompilerError as CompilerError
from ._codegen import compile_c as compile_c
from ._codegen import compile_functions as compile_functions
from ._codegen import default_cache_dir as default_cache_dir
from ._codegen import fallback_cache_dir as fallback_cache_dir
from ._codegen import find_compiler as find_compiler
from ._codegen import generate_c as generate_c
from ._codegen import library_problem as library_problem
from ._codegen import record_path as record_path
from ._kernel_equations import KERNEL_FORMS as KERNEL_FORMS
from ._kernel_equations import KernelForm as KernelForm
from ._kernel_equations import check_kernel_form as check_kernel_form
from ._kernel_equations import kernel_equations as kernel_equations
from ._kernel_equations import kernel_rate_equations as kernel_rate_equations
from ._kernel_equations import kernel_rate_rhs as kernel_rate_rhs
from ._kernel_equations import kernel_rhs as kernel_rhs
from ._network import MLPSpec as MLPSpec
from ._network import ScaledMLPSpec as ScaledMLPSpec
from ._network import mlp_expression as mlp_expression
from ._network import mlp_gain_function as mlp_gain_function
from ._network import scaled_expression as scaled_expression
from ._plant import Coefficient as Coefficient
from ._plant import ParameterRates as ParameterRates
from ._plant import Plant2x2 as Plant2x2
from ._plant import PlantParameterError as PlantParameterError
from ._plant import sample_coefficient as sample_coefficient
