"""2x2 closed loop: backstepping convergence, identifier Lyapunov function, projection, errors."""

import numpy as np
import pytest

from hyperno import (
    AdaptationOptions,
    AdaptiveBackstepping,
    Backstepping,
    OpenLoop,
    Plant2x2,
    SimulationBlowUp,
    paper_2x2_plant,
    simulate,
)
from hyperno.discretize import CFLError, ExactKernels


def c3_plant(r: float) -> Plant2x2:
    return Plant2x2(lam=1.0, mu=1.0, c3=lambda x: np.sin(1 - 20.1 * x) + 1, r=r)


@pytest.mark.parametrize("scheme,grids,min_order", [
    ("upwind2", (50, 100, 200), 1.8),
    ("upwind1", (400, 800, 1600), 0.85),  # first order; pre-asymptotic below N = 400
])
def test_backstepping_converges_with_grid_refinement(scheme: str, grids: tuple,
                                                     min_order: float) -> None:
    """(a) True parameters, r <= 1: after t = 1/lam + 1/mu the state is at discretisation level
    and shrinks at the scheme's order as the grid is refined (measured: upwind2 1.87, 1.95;
    upwind1 0.88, 0.94)."""
    plant = paper_2x2_plant(r=1.0)
    norms = []
    for N in grids:
        provider = ExactKernels.for_grid(1.0, 1.0, N, backend="numpy")
        res = simulate(plant, Backstepping(provider=provider), T=2.5, dt=0.5 / N, N=N,
                       u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, scheme=scheme,
                       record_every=50)
        norms.append(res.norm()[-1])
        assert res.norm()[-1] < 0.01 * res.norm().max()
    orders = np.log2(np.array(norms[:-1]) / np.array(norms[1:]))
    assert orders.min() >= min_order, (norms, orders)


@pytest.mark.parametrize("scheme", ["upwind1", "upwind2"])
def test_identifier_lyapunov_and_projection(scheme: str) -> None:
    """(c) Along an adaptive run V1 does not increase beyond discretisation error, and every
    estimate stays within its bound; the bounds are tight enough that projection acts."""
    plant = paper_2x2_plant()
    bounds = (1.05, 1.05, 2.05, 1.05)
    opt = AdaptationOptions(c_bounds=bounds, r_bound=4.2)
    res = simulate(plant, AdaptiveBackstepping(options=opt), T=4.0, dt=0.005, N=20,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, scheme=scheme)
    V1 = res.V1
    assert V1[-1] < 0.5 * V1[0]
    assert np.diff(V1).max() <= 1e-6 * V1[0]
    for i, b in enumerate(bounds):
        assert np.abs(res.c_hat[:, i]).max() <= b + 1e-12
    assert np.abs(res.r_hat).max() <= 4.2 + 1e-12
    hits = sum(np.isclose(np.abs(res.c_hat[:, i]), b).any() for i, b in enumerate(bounds))
    assert hits >= 1  # the projection was active


def test_adaptive_paper_case_converges_and_identifies_r() -> None:
    sc_plant = paper_2x2_plant()
    opt = AdaptationOptions(c_bounds=(3.0, 3.0, 3.0, 3.0), r_bound=6.0)
    res = simulate(sc_plant, AdaptiveBackstepping(options=opt), T=10.0, dt=0.005, N=100,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, record_every=20)
    assert res.norm()[-1] < 1e-2 * res.norm()[0]
    assert abs(res.r_hat[-1] - 4.0) < 1e-3
    assert res.Ku1.shape == (res.t.size, 101)


def test_open_loop_blows_up_with_partial_result() -> None:
    with pytest.raises(SimulationBlowUp, match=r"at t = \d") as exc:
        simulate(paper_2x2_plant(), OpenLoop(), T=20.0, dt=0.005, N=20,
                 u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, scheme="upwind1")
    assert exc.value.result.t[-1] > 1.0
    assert np.all(np.isfinite(exc.value.result.u))


def test_provider_is_pluggable() -> None:
    """Any object with gains(c, r) can drive the loop; a provider scaled by 1 gives the same run."""
    plant = c3_plant(0.5)
    exact = ExactKernels.for_grid(1.0, 1.0, 20)

    class Recorded:
        calls = 0

        def gains(self, c, r):
            Recorded.calls += 1
            return exact.gains(c, r)

    kw = dict(T=1.0, dt=0.005, N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    a = simulate(plant, AdaptiveBackstepping(provider=Recorded()), **kw)
    b = simulate(plant, AdaptiveBackstepping(), **kw)
    assert Recorded.calls == 201
    assert np.array_equal(a.u, b.u)


@pytest.mark.parametrize("kwargs,error,fragment", [
    ({"dt": 0.05}, CFLError, "CFL = 1 > 0.6"),
    ({"dt": -1.0}, ValueError, "dt = -1.0 is out of range"),
    ({"T": float("nan")}, ValueError, "T = nan"),
    ({"N": 1}, ValueError, "N = 1"),
    ({"scheme": "weno"}, ValueError, "scheme must be one of"),
    ({"delay": 0.0007}, ValueError, "multiple of dt"),
    ({"record_every": 0}, ValueError, "record_every"),
])
def test_bad_simulation_arguments(kwargs: dict, error: type, fragment: str) -> None:
    args = dict(T=1.0, dt=0.005, N=20, u0=0.0, m0=0.0)
    args.update(kwargs)
    with pytest.raises(error, match=fragment):
        simulate(paper_2x2_plant(), Backstepping(), **args)
    with pytest.raises(TypeError, match="controller must be"):
        simulate(paper_2x2_plant(), "pid", T=1.0, dt=0.005, N=20, u0=0.0, m0=0.0)  # type: ignore


def test_bad_adaptation_options() -> None:
    with pytest.raises(ValueError, match="gains\\[2\\]"):
        AdaptationOptions(gains=(1.0, 1.0, -1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="r_hat0"):
        AdaptationOptions(r_hat0=20.0)
    with pytest.raises(ValueError, match="c_hat0 violates c_bounds"):
        simulate(paper_2x2_plant(), AdaptiveBackstepping(options=AdaptationOptions(
            c_hat0=(9.0, 0.0, 0.0, 0.0))), T=0.1, dt=0.005, N=20, u0=0.0, m0=0.0)
