"""The one driver: new controllers without editing it, one set of checks, one failure family."""

import dataclasses

import numpy as np
import pytest

from hyperno import (
    SCENARIOS,
    AdaptationOptions,
    AdaptiveBackstepping,
    Backstepping,
    OpenLoop,
    Plant2x2,
    paper_2x2_plant,
    simulate,
    simulate_arz,
)
from hyperno._validation import HypernoError, ParameterError
from hyperno.discretize import (
    CFLError,
    Controller,
    HeldPolicy,
    Linear2x2Plant,
    Measurement,
    PositivityLoss,
    SimulationBlowUp,
    SimulationError,
    run_loop,
)
from hyperno.symbolic import paper_arz


def sin2(x):
    return np.sin(2 * np.pi * x)


class Proportional(Controller):
    """A controller the driver has never seen: U = k m(0), the outflow fed back to the inlet
    of m."""

    name = "proportional"

    def __init__(self, k: float) -> None:
        self.k = k

    def control(self, y: Measurement) -> float:
        return self.k * float(y.m[0])


def test_a_new_controller_runs_without_editing_the_driver() -> None:
    """With c = 0, r = 0 and forward Euler at CFL 1 the plant is the exact shift, so
    U = k m(0) gives m(0, t_n) = k^floor(n/N) m0(x_{n mod N}) (to round-off): the driver
    applies a controller it does not know, sample by sample, with U(t_n) on m(1) at t_n."""
    N, k = 20, 0.5
    m0 = lambda x: np.cos(3 * x) + 2.0  # noqa: E731
    res = simulate(Plant2x2(lam=1.0, mu=1.0, r=0.0), Proportional(k), T=2.5, dt=1.0 / N, N=N,
                   u0=0.0, m0=m0, scheme="upwind1")
    x = np.arange(N + 1) / N
    n = np.arange(res.t.size)
    want = k ** (n // N) * m0(x[n % N])
    assert np.allclose(res.m[:, 0], want, rtol=1e-13, atol=0)
    assert np.allclose(res.U, k * res.m[:, 0], rtol=1e-13, atol=0)
    assert res.controller == "proportional" and res.dt == 1.0 / N


def test_adaptive_controller_does_not_read_the_plant_parameters() -> None:
    """Give the controllers a design model with wrong c1..c4 and r (same speeds): the adaptive
    run is unchanged bit for bit (except V1, the diagnostic for the 'true' parameters), while
    backstepping, which uses the nominal model by design, changes."""

    class Misinformed(Linear2x2Plant):
        def design_model(self) -> Plant2x2:
            return Plant2x2(lam=self.model.lam, mu=self.model.mu, c1=3.0, c2=-1.0, c3=0.5,
                            c4=2.0, r=-7.0)

    plant = paper_2x2_plant()
    opt = AdaptationOptions(c_bounds=(3.0,) * 4, r_bound=6.0)
    runs = {}
    for name, cls in (("true", Linear2x2Plant), ("wrong", Misinformed)):
        p = cls(model=plant, N=20)
        runs[name, "adaptive"] = run_loop(p, AdaptiveBackstepping(options=opt),
                                          p.reset(sin2, lambda x: x), T=1.0, dt=0.005)
        runs[name, "bs"] = run_loop(p, Backstepping(), p.reset(sin2, lambda x: x), T=1.0,
                                    dt=0.005)
    a, b = runs["true", "adaptive"], runs["wrong", "adaptive"]
    for f in ("u", "m", "U", "u_hat", "m_hat", "c_hat", "r_hat", "Ku1", "Km1"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.clips == b.clips
    assert not np.allclose(a.V1, b.V1)  # the diagnostic does use the given truth
    assert not np.allclose(runs["true", "bs"].U, runs["wrong", "bs"].U)


def test_held_policy_is_a_zero_order_hold() -> None:
    """A policy's action is held over ``hold`` samples; the policy sees the flat state; a zero
    policy is the open loop exactly."""
    calls = []

    def policy(obs):
        calls.append(obs.shape)
        return 0.1 * len(calls)

    kw = dict(T=0.5, dt=0.005, N=20, u0=sin2, m0=lambda x: x)
    res = simulate(paper_2x2_plant(), HeldPolicy(policy, hold=4), **kw)
    assert len(calls) == 26 and calls[0] == (42,)  # samples 0, 4, ..., 100
    assert np.array_equal(res.U, 0.1 * (1 + np.arange(101) // 4))
    zero = simulate(paper_2x2_plant(), HeldPolicy(lambda obs: 0.0), **kw)
    ol = simulate(paper_2x2_plant(), OpenLoop(), **kw)
    assert np.array_equal(zero.u, ol.u) and np.array_equal(zero.m, ol.m)
    with pytest.raises(ParameterError, match="U = nan"):
        simulate(paper_2x2_plant(), HeldPolicy(lambda obs: float("nan")), **kw)
    with pytest.raises(ParameterError, match="one finite number"):
        simulate(paper_2x2_plant(), HeldPolicy(lambda obs: np.ones(2)), **kw)
    with pytest.raises(ParameterError, match="hold = 0"):
        HeldPolicy(policy, hold=0)


def test_plant_api_reproduces_the_driver() -> None:
    """A hand-written loop over the plant API (what a gymnasium environment does) gives the
    driver's open-loop run exactly."""
    plant = paper_2x2_plant()
    res = simulate(plant, OpenLoop(), T=0.5, dt=0.005, N=20, u0=sin2, m0=lambda x: x,
                   scheme="upwind2")
    p = Linear2x2Plant(model=plant, N=20, scheme="upwind2")
    s = p.reset(sin2, lambda x: x)
    for _ in range(100):
        s = p.step(s, 0.0, 0.005)
    s = p.actuate(s, 0.0)
    assert np.array_equal(s.u, res.u[-1]) and np.array_equal(s.m, res.m[-1])
    assert p.size(s) == pytest.approx(res.norm()[-1], rel=1e-14)


def test_one_failure_family_with_results() -> None:
    """Blow-up and the ARZ positivity loss are both SimulationErrors (HypernoErrors) carrying
    what was recorded; a wild outlet speed empties the last cell."""
    assert issubclass(SimulationBlowUp, SimulationError)
    assert issubclass(PositivityLoss, SimulationError)
    assert issubclass(SimulationError, HypernoError)
    a = paper_arz()
    with pytest.raises(PositivityLoss, match="density lost positivity") as exc, \
            np.errstate(all="ignore"):
        simulate_arz(a, HeldPolicy(lambda obs: 1e3), T=20.0, dt=0.01, N=50,
                     rho0=a.rho_star, v0=a.v_star)
    res = exc.value.result
    assert res.t.size >= 1 and res.dt == 0.01 and np.all(res.rho > 0)


def test_arz_loop_checks_the_identifier_cfl() -> None:
    """The issue's case: an upwind2 identifier at dt = 0.2 s on 100 cells runs at CFL 0.67
    above its 0.6 limit; the ARZ loop used to skip this check."""
    sc = SCENARIOS["paper-arz"]()
    kw = dict(T=1.0, N=100, rho0=sc.rho0, v0=sc.v0)
    with pytest.raises(CFLError, match="CFL = 0.667 > 0.6 for the upwind2 scheme"):
        simulate_arz(sc.arz, AdaptiveBackstepping(options=sc.adaptation), dt=0.2,
                     identifier_scheme="upwind2", **kw)
    res = simulate_arz(sc.arz, AdaptiveBackstepping(options=sc.adaptation), dt=0.1,
                       identifier_scheme="upwind2", **kw)
    assert res.dt == 0.1 and res.loop.scheme == "arz-rusanov/upwind2"


def test_arz_wrapper_arguments() -> None:
    a = paper_arz()
    kw = dict(N=20, rho0=a.rho_star, v0=a.v_star)
    with pytest.raises(ParameterError, match="scheme = 'weno' is out of range.*'rusanov'"):
        simulate_arz(a, OpenLoop(), T=1.0, dt=0.2, fv_scheme="weno", **kw)
    with pytest.raises(ParameterError, match="identifier_scheme must be one of"):
        simulate_arz(a, OpenLoop(), T=1.0, dt=0.2, identifier_scheme="weno", **kw)
    with pytest.raises(ValueError, match="not a whole number of steps"):
        simulate_arz(a, OpenLoop(), T=1.1, dt=0.2, **kw)
    with pytest.raises(TypeError, match="controller must be a Controller"):
        simulate_arz(a, "pid", T=1.0, dt=0.2, **kw)  # type: ignore[arg-type]


def test_controller_instance_is_reset_between_runs() -> None:
    """One controller instance, two runs: the second starts from its reset state."""
    ctrl = AdaptiveBackstepping(options=AdaptationOptions(c_bounds=(3.0,) * 4, r_bound=6.0))
    kw = dict(T=0.5, dt=0.005, N=20, u0=sin2, m0=lambda x: x)
    one = simulate(paper_2x2_plant(), ctrl, **kw)
    two = simulate(paper_2x2_plant(), ctrl, **kw)
    assert np.array_equal(one.c_hat, two.c_hat) and one.clips == two.clips
    fresh = dataclasses.replace(ctrl)
    assert np.array_equal(simulate(paper_2x2_plant(), fresh, **kw).U, one.U)
