"""The steppable plants on their own: the 2x2 method of lines and the ARZ finite volumes."""

import numpy as np
import pytest

from hyperno import Plant2x2, paper_2x2_plant
from hyperno._validation import ParameterError
from hyperno.discretize import (
    ARZPlant,
    CFLError,
    Linear2x2Plant,
    PlantState,
    PositivityLoss,
    SimulationError,
)
from hyperno.symbolic import paper_arz


def test_upwind1_at_cfl_one_is_the_exact_shift() -> None:
    """Pure transport (c = 0) with forward Euler at CFL 1 moves every node value exactly one
    node per step (to round-off): u to the right, m to the left, m(1) = U held, u(0) = r m(0)."""
    plant = Linear2x2Plant(model=Plant2x2(lam=1.0, mu=1.0, r=0.5), N=20, scheme="upwind1")
    x = plant.nodes
    s0 = plant.reset(np.sin(3 * x) + 1.0, np.cos(2 * x))
    U = 0.3
    s1 = plant.step(s0, U, 1.0 / 20)
    a = plant.actuate(s0, U)
    assert np.allclose(s1.u[1:], a.u[:-1], rtol=0, atol=1e-14)  # round-off of (a - b)/dx*dt
    assert np.allclose(s1.m[:-1], a.m[1:], rtol=0, atol=1e-14)
    assert s1.m[-1] == U and s1.u[0] == 0.5 * a.m[0]  # the step's start boundary values
    assert plant.settle(s1).u[0] == 0.5 * s1.m[0]
    assert np.array_equal(s0.u, np.sin(3 * x) + 1.0)  # the input state is not modified


@pytest.mark.parametrize("scheme,order", [("upwind1", 1.0), ("upwind2", 2.0)])
def test_transport_converges_at_the_scheme_order(scheme: str, order: float) -> None:
    """Against the exact solution of pure transport with r = 1, u = g(x - t), m = g(-(x + t))
    (consistent with u(0) = m(0)), the error at t = 0.25 falls at the scheme's order. The input
    m(1) is held over each step, an O(dt) error that enters at x = 1 and travels left at speed
    1, so m is compared on x <= 0.6 only."""
    def g(z):
        return np.sin(2 * np.pi * z)

    errs = []
    for N in (40, 80, 160):
        plant = Linear2x2Plant(model=Plant2x2(lam=1.0, mu=1.0, r=1.0), N=N, scheme=scheme)
        x = plant.nodes
        dt = 0.25 / N  # CFL 0.25
        s = plant.reset(g(x), g(-x))
        n = round(0.25 / dt)
        for k in range(n):
            s = plant.step(s, float(g(-(1 + k * dt))), dt)
        s = plant.settle(s)
        t = n * dt
        keep = x <= 0.6
        errs.append(max(np.abs(s.u - g(x - t)).max(),
                        np.abs(s.m[keep] - g(-(x[keep] + t))).max()))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert orders.min() > order - 0.2, (errs, orders)


def test_2x2_plant_checks() -> None:
    plant = Linear2x2Plant(model=paper_2x2_plant(), N=20)
    with pytest.raises(CFLError, match="CFL = 1 > 0.6"):
        plant.check_step(0.05)
    plant.check_step(0.005)
    with pytest.raises(ParameterError, match="scheme must be one of"):
        Linear2x2Plant(model=paper_2x2_plant(), N=20, scheme="weno")
    with pytest.raises(ValueError, match="N = 1"):
        Linear2x2Plant(model=paper_2x2_plant(), N=1)
    s = PlantState(np.full(21, 2.0), np.zeros(21))
    assert plant.size(s) == pytest.approx(2.0, rel=1e-14)  # the trapezoidal L2 norm
    y = plant.measure(s, rates=True)
    assert np.array_equal(y.u, s.u) and y.u_t is not None and y.u_t[0] == 0.0


def test_arz_equilibrium_is_a_fixed_point_and_measures_zero() -> None:
    a = paper_arz()
    plant = ARZPlant(arz=a, N=50)
    s = plant.reset(a.rho_star, a.v_star)
    for _ in range(20):
        s = plant.step(s, 0.0, 0.2)
    assert np.abs(s.rho / a.rho_star - 1).max() < 1e-13
    assert np.abs(s.v / a.v_star - 1).max() < 1e-13
    y = plant.measure(s)
    assert y.u.shape == (51,) and np.abs(y.u).max() < 1e-10 and np.abs(y.m).max() < 1e-10
    assert plant.size(s) < 1e-13


def test_arz_outlet_speed_acts_through_the_boundary() -> None:
    """A held outlet speed offset U changes only the cells next to the outlet in one step (the
    scheme's stencil), and moves the last cell's speed towards v* + U."""
    a = paper_arz()
    plant = ARZPlant(arz=a, N=50)
    s0 = plant.reset(a.rho_star, a.v_star)
    s1 = plant.step(s0, 2.0, 0.2)
    changed = np.flatnonzero(np.abs(s1.v - s0.v) > 1e-12)
    assert changed.tolist() == [49]
    assert a.v_star < s1.v[-1] < a.v_star + 2.0


def test_arz_plant_errors() -> None:
    a = paper_arz()
    with pytest.raises(ParameterError, match="scheme = 'weno' is out of range.*'rusanov'"):
        ARZPlant(arz=a, N=50, scheme="weno")
    plant = ARZPlant(arz=a, N=50)
    with pytest.raises(CFLError, match="use dt <="):
        plant.check_step(1.0)  # speed 20 m/s, dx = 12 m
    with pytest.raises(ParameterError, match="rho0 must lie in"):
        plant.reset(a.rho_max, a.v_star)
    # an outlet speed far above the road's free speed empties the last cell
    s = plant.reset(a.rho_star, a.v_star)
    with pytest.raises(PositivityLoss, match="density lost positivity") as exc, \
            np.errstate(all="ignore"):
        for _ in range(50):
            s = plant.step(s, 1e3, 0.01)
    assert isinstance(exc.value, SimulationError)
