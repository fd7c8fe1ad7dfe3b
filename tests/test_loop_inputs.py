"""Bad input to the steppable loop: a controller's bad output, a plant stepped by hand with a bad
U or dt, a bad blow-up factor, coefficients of the wrong kind (issue 9 follow-up)."""

from __future__ import annotations

import numpy as np
import pytest

import hyperno
from hyperno import (
    ARZPlant,
    Controller,
    HypernoError,
    Linear2x2Plant,
    Measurement,
    OpenLoop,
    ParameterError,
    PlantParameterError,
    simulate,
)
from hyperno.discretize import CFLError, ControllerOutputError
from hyperno.symbolic import paper_arz, sample_coefficient

PLANT = hyperno.paper_2x2_plant()
RUN = dict(T=0.05, dt=0.005, N=20, u0=lambda x: np.sin(np.pi * x), m0=0.0)


class Returns(Controller):
    name = "returns"

    def __init__(self, value: object) -> None:
        self.value = value

    def control(self, y: Measurement) -> object:  # type: ignore[override]
        return self.value


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "x", np.zeros(3), None, True])
def test_a_controller_returning_garbage_is_named(bad: object) -> None:
    with pytest.raises(ControllerOutputError, match=r"controller 'returns' \(Returns\) returned "
                       r"U = .* at t = 0 s; control\(\) must return a finite real number") as e:
        simulate(PLANT, Returns(bad), **RUN)
    assert isinstance(e.value, HypernoError) and e.value.result is not None


@pytest.mark.parametrize("good", [np.float32(0.25), np.array(0.25), np.array([0.25]), 1])
def test_numpy_scalars_are_accepted(good: object) -> None:
    a = simulate(PLANT, Returns(good), **RUN)
    b = simulate(PLANT, Returns(float(np.asarray(good).reshape(()))), **RUN)
    np.testing.assert_array_equal(a.u, b.u)


@pytest.mark.parametrize("blowup", [-1.0, 0.0, float("nan")])
def test_blowup_factor_must_be_positive(blowup: float) -> None:
    with pytest.raises(ParameterError, match="blowup"):
        simulate(PLANT, OpenLoop(), blowup=blowup, **RUN)


def test_a_non_controller_is_a_type_error_and_a_hyperno_error() -> None:
    with pytest.raises(TypeError, match="controller must be a Controller") as e:
        simulate(PLANT, "adaptive", **RUN)  # type: ignore[arg-type]
    assert isinstance(e.value, HypernoError) and e.value.name == "controller"


@pytest.mark.parametrize(("U", "dt", "field"), [(None, 0.005, "U"), (float("nan"), 0.005, "U"),
                                                ("1", 0.005, "U"), (0.0, 0.0, "dt"),
                                                (0.0, -0.005, "dt"), (0.0, float("nan"), "dt")])
def test_stepping_a_plant_by_hand_checks_its_input(U: object, dt: float, field: str) -> None:
    p = Linear2x2Plant(model=PLANT, N=20)
    s = p.reset(0.0, 0.0)
    with pytest.raises(ParameterError) as e:
        p.step(s, U, dt)  # type: ignore[arg-type]
    assert e.value.name == field
    a = ARZPlant(arz=paper_arz(), N=20)
    sa = a.reset(paper_arz().rho_star, paper_arz().v_star)
    with pytest.raises(ParameterError) as e:
        a.step(sa, U, dt)  # type: ignore[arg-type]
    assert e.value.name == field


@pytest.mark.parametrize("dt", [-0.005, float("nan"), 0.0])
def test_check_step_refuses_a_non_positive_dt(dt: float) -> None:
    with pytest.raises(ParameterError, match="dt"):
        Linear2x2Plant(model=PLANT, N=20).check_step(dt)
    with pytest.raises(ParameterError, match="dt"):
        ARZPlant(arz=paper_arz(), N=100).check_step(dt)


def test_arz_check_step_uses_the_schemes_own_cfl_limit() -> None:
    """At 100 cells and the equilibrium speed 20 m/s, dt = 0.2 s is CFL 0.667: fine for Rusanov
    (<= 1), refused for MUSCL (<= 1/2) with the largest dt that works (0.15 s)."""
    a = paper_arz()
    ARZPlant(arz=a, N=100, scheme="rusanov").check_step(0.2)
    with pytest.raises(CFLError, match=r"CFL = 0.667 > 0.5 .*'muscl'.*use dt <= 0.15 s"):
        ARZPlant(arz=a, N=100, scheme="muscl").check_step(0.2)
    ARZPlant(arz=a, N=100, scheme="muscl").check_step(0.1)


@pytest.mark.parametrize(("value", "message"), [
    ("sin", "must be a real number, a callable"), (True, "must be a real number"),
    ([[1.0, 2.0], [3.0, 4.0]], "1-D array of at least 2"), ([1.0], "1-D array of at least 2"),
    (float("nan"), "must be finite")])
def test_coefficients_of_the_wrong_kind_name_the_field(value: object, message: str) -> None:
    with pytest.raises(PlantParameterError, match=message) as e:
        sample_coefficient("u0", value, np.linspace(0, 1, 5))  # type: ignore[arg-type]
    assert e.value.name == "u0" and e.value.allowed


def test_plant_coefficient_errors_carry_the_field() -> None:
    with pytest.raises(PlantParameterError) as e:
        hyperno.Plant2x2(lam=1.0, mu=1.0, c1="x", r=1.0)  # type: ignore[arg-type]
    assert (e.value.name, e.value.value) == ("c1", "x") and e.value.allowed
