"""One error hierarchy: every public error class of every room is a HypernoError, input errors
are ParameterErrors (also ValueErrors), and bad inputs across the rooms name the field, the
value and the allowed range in one message shape."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

import hyperno
from hyperno import HypernoError, ParameterError

ROOMS = ("hyperno", "hyperno.symbolic", "hyperno.discretize", "hyperno.learn", "hyperno.verify")


def _public_errors() -> dict[str, type]:
    found: dict[str, type] = {}
    for room in ROOMS:
        mod = importlib.import_module(room)
        for name in dir(mod):
            obj = getattr(mod, name)
            if (isinstance(obj, type) and issubclass(obj, Exception)
                    and not issubclass(obj, Warning)):
                found.setdefault(name, obj)
    from hyperno._names import UnknownNameError
    from hyperno.cli._common import CLIError

    found.update(CLIError=CLIError, UnknownNameError=UnknownNameError)
    return found


ERRORS = _public_errors()
INPUT_ERRORS = {"ParameterError", "PlantParameterError", "GridError", "KernelOverflowError",
                "CFLError", "ModelConfigError", "TrainingError", "ParameterSetError",
                "BoundsError"}


def test_the_rooms_export_the_errors_named_in_the_issue() -> None:
    named = {"PlantParameterError", "GridError", "KernelOverflowError", "CFLError",
             "DatasetError", "ModelConfigError", "OutOfDistributionError", "CheckpointError",
             "TrainingError", "ParameterSetError", "BoundsError", "CompilerError",
             "CacheDirError", "UnknownNameError", "SimulationError", "SimulationBlowUp",
             "PositivityLoss"}
    assert named <= set(ERRORS), named - set(ERRORS)


@pytest.mark.parametrize("name", sorted(ERRORS))
def test_every_public_error_is_a_hyperno_error(name: str) -> None:
    cls = ERRORS[name]
    assert issubclass(cls, HypernoError)
    if name in INPUT_ERRORS:
        assert issubclass(cls, ParameterError) and issubclass(cls, ValueError)


def _plant(**kw):
    return hyperno.Plant2x2(**{"lam": 1.0, "mu": 1.0, "r": 1.0, **kw})


def _arz(**kw):
    return hyperno.ARZ(**{"v_max": 40.0, "rho_max": 0.16, "rho_star": 0.12, "tau": 60.0,
                          "gamma": 1.0, "length": 600.0, **kw})


def _learn(name: str):
    return getattr(importlib.import_module("hyperno.learn"), name)


def _verify(name: str):
    return getattr(importlib.import_module("hyperno.verify"), name)


_SMALL_BOUNDS = dict(K_bar=1.0, M=(1.0,) * 10, L_bar=1.0, Gamma_bar=2.0, c_bar=(1.0,) * 4,
                     r_bar=1.0, lam=1.0, mu=1.0)
_SMALL_SET = dict(lam=1.0, mu=1.0, c_bounds=(1.0,) * 4, r_bound=1.0, slope_bounds=(1.0,) * 4)

# (room, call, error class name, field, value, a fragment of the allowed range)
CASES = [
    ("symbolic", lambda: _plant(lam=-1.0), "PlantParameterError", "lam", -1.0,
     "finite and > 0"),
    ("symbolic", lambda: _plant(r=math.inf), "PlantParameterError", "r", math.inf, "finite"),
    ("symbolic", lambda: _arz(tau=-60.0), "PlantParameterError", "tau", -60.0,
     "finite and > 0"),
    ("symbolic", lambda: importlib.import_module("hyperno.symbolic").check_kernel_form("x"),
     "ParameterError", "kernel_form", "x", "one of 'corrected', 'as_printed'"),
    ("discretize", lambda: hyperno.solve_kernels(_plant(), 1), "GridError", "N", 1,
     "an integer >= 2"),
    ("discretize", lambda: hyperno.KernelSolver(1.0, 1.0, 10, backend="gpu"),
     "ParameterError", "backend", "gpu", "one of 'compiled', 'numpy'"),
    ("learn", lambda: _learn("TheoremSet")(degree=-1), "ParameterError", "degree", -1,
     "an integer >= 0"),
    ("learn", lambda: _learn("PaperSet")(dt=0.0), "ParameterError", "dt", 0.0,
     "finite and > 0"),
    ("learn", lambda: _learn("DatasetSpec")(generator=_learn("TheoremSet")(), n=0, N=10),
     "ParameterError", "n", 0, "an integer >= 1"),
    ("learn", lambda: _learn("GainNetConfig")(N=20, width=0), "ModelConfigError", "width", 0,
     "an integer >= 1"),
    ("learn", lambda: _learn("TrainOptions")(test_fraction=1.0), "TrainingError",
     "test_fraction", 1.0, "finite, > 0 and < 1"),
    ("verify", lambda: _verify("ParameterSet")(**{**_SMALL_SET, "degree": 41}),
     "ParameterSetError", "degree", 41, "0 <= degree <= 40"),
    ("verify", lambda: _verify("ProofBounds")(**{**_SMALL_BOUNDS, "K_bar": -1.0}),
     "BoundsError", "K_bar", -1.0, "finite and >= 0"),
    ("verify", lambda: _verify("DesignGains")(gains=(1, 1, 1, 1, 0)), "BoundsError",
     "gains[4]", 0, "finite and > 0"),
]


@pytest.mark.parametrize("room,call,error,field,value,allowed", CASES,
                         ids=[f"{c[0]}-{c[3]}" for c in CASES])
def test_bad_inputs_name_field_value_and_range(room: str, call, error: str, field: str,
                                               value: object, allowed: str) -> None:
    with pytest.raises(ERRORS[error]) as info:
        call()
    err = info.value
    assert isinstance(err, ParameterError) and type(err) is ERRORS[error]
    assert err.name == field and allowed in err.allowed
    assert (err.value == value) or (isinstance(value, float) and np.isnan(value))
    text = str(err)
    assert text.startswith(f"{field} ") and repr(value) in text and allowed in text, text


def test_a_wrong_type_names_the_range_too() -> None:
    with pytest.raises(hyperno.PlantParameterError,
                       match=r"^mu must be a real number \(finite and > 0\); got '1' of type "
                             r"str\.$"):
        _plant(mu="1")
    with pytest.raises(_learn("TrainingError"),
                       match=r"^epochs must be an integer >= 1; got 2\.5 of type float\.$"):
        _learn("TrainOptions")(epochs=2.5)
