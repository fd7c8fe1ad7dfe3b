"""2x2 closed loop: backstepping convergence, identifier Lyapunov function, projection, errors."""

import numpy as np
import pytest
from scipy.linalg import expm

from hyperno import (
    SCENARIOS,
    AdaptationOptions,
    AdaptiveBackstepping,
    Backstepping,
    OpenLoop,
    Plant2x2,
    SimulationBlowUp,
    paper_2x2_plant,
    simulate,
)
from hyperno.discretize import (
    SCHEMES,
    CFLError,
    ExactKernels,
    Linear2x2Plant,
    PassiveIdentifier,
)
from hyperno.discretize.loop._identifier import damped_flow, proj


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
    # the clip after each step only catches crossings; it never does the projection's work
    assert res.clips.crossings >= 1
    assert res.clips.violations == 0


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
    # the blow-up time, from the plant stepped by hand (no driver): the first step whose norm
    # exceeds the driver's default limit 1e6 * (1 + norm at t = 0)
    plant = Linear2x2Plant(model=paper_2x2_plant(), N=20, scheme="upwind1")
    state = plant.reset(lambda x: np.sin(2 * np.pi * x), lambda x: x)
    limit = 1e6 * (1.0 + plant.size(state))
    n = 0
    while plant.size(state) <= limit:
        state = plant.step(plant.actuate(state, 0.0), 0.0, 0.005)
        n += 1
    assert n * 0.005 < 20.0
    assert exc.value.result.t[-1] == pytest.approx((n - 1) * 0.005, abs=1e-9)
    assert f"at t = {n * 0.005:.4g} s" in str(exc.value)


class Scaled:
    """A provider that is not the exact solver: the exact gains times ``scale``."""

    def __init__(self, base: ExactKernels, scale: float) -> None:
        self.base, self.scale, self.calls = base, scale, 0

    def gains(self, c, r):
        self.calls += 1
        Ku, Km = self.base.gains(c, r)
        return self.scale * Ku, self.scale * Km


def test_provider_is_pluggable() -> None:
    """The loop uses whatever gains(c, r) returns, once per kernel update: with r = 4, half the
    exact gains leave the plant unstable while the exact ones stabilise it, and scale 1
    reproduces the default run exactly."""
    plant = c3_plant(4.0)
    exact = ExactKernels.for_grid(1.0, 1.0, 20)
    kw = dict(T=4.0, dt=0.005, N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    ref = simulate(plant, Backstepping(), **kw)
    one = simulate(plant, Backstepping(provider=Scaled(exact, 1.0)), **kw)
    half = simulate(plant, Backstepping(provider=Scaled(exact, 0.5)), **kw)
    assert np.array_equal(one.u, ref.u)
    assert ref.norm()[-1] < 0.05 * ref.norm().max()  # measured 0.197 against 6.4
    assert half.norm()[-1] > 10 * half.norm()[0]  # half the gain: unstable (measured 74)
    # an adaptive loop calls the provider at every kernel update, with the current estimates
    rec = Scaled(exact, 1.0)
    ad = simulate(plant, AdaptiveBackstepping(provider=rec, kernel_every=2),
                  **{**kw, "T": 1.0})
    assert rec.calls == 101
    assert ad.Ku1.shape == (201, 21)


def test_numpy_and_compiled_kernel_providers_agree() -> None:
    """ExactKernels with the numpy backend gives the compiled gains to round-off, for varying
    coefficients, and the same closed loop."""
    plant = paper_2x2_plant()
    x = np.arange(21) / 20
    c, r = plant.sample(x), plant.r
    comp = ExactKernels.for_grid(1.0, 1.0, 20)
    nump = ExactKernels.for_grid(1.0, 1.0, 20, backend="numpy")
    for a, b in zip(comp.gains(c, r), nump.gains(c, r), strict=True):
        assert np.abs(a).max() > 0.1
        assert np.abs(a - b).max() < 1e-11 * np.abs(a).max()
    kw = dict(T=1.0, dt=0.005, N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    ra = simulate(plant, AdaptiveBackstepping(provider=comp), **kw)
    rb = simulate(plant, AdaptiveBackstepping(provider=nump), **kw)
    assert np.abs(ra.u - rb.u).max() < 1e-9 * np.abs(ra.u).max()
    # and the printed kernel form (ERRATA item 1) is measurably another controller
    printed = ExactKernels.for_grid(1.0, 1.0, 20, kernel_form="as_printed")
    Ku_p, _ = printed.gains(c, r)
    assert np.abs(Ku_p - comp.gains(c, r)[0]).max() > 0.05 * np.abs(Ku_p).max()


def _rate(res, t0: float) -> float:
    """Least-squares slope of log ||(u, m)|| over t >= t0 (1/s)."""
    sel = res.t >= t0
    return float(np.polyfit(res.t[sel], np.log(res.norm()[sel]), 1)[0])


@pytest.mark.parametrize("scheme", ["upwind1", "upwind2"])
@pytest.mark.parametrize("delay", [0.01, 0.05])
def test_backstepping_with_actuation_delay_decays(scheme: str, delay: float) -> None:
    """ERRATA item 9: exact kernels and true parameters (only c3, r = 4) still stabilise with an
    actuation delay of 0.01 s and 0.05 s on both plant schemes, against the open loop that
    grows. Measured rates over t in [3, 10] s at N = 20, dt = 0.005 (1/s): upwind2 -1.16
    (0.01 s), -1.03 (0.05 s); upwind1 -1.83, -0.84. At N = 50, dt = 0.002: upwind2 -1.66,
    -0.39; upwind1 -1.61, -1.00 (ERRATA item 9 quotes about -0.9 and -0.4 for upwind2)."""
    plant = c3_plant(4.0)
    kw = dict(T=10.0, dt=0.005, N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x,
              scheme=scheme, record_every=20)
    res = simulate(plant, Backstepping(), delay=delay, **kw)
    rate = _rate(res, 3.0)
    assert rate < -0.3, rate
    assert res.norm()[-1] < 1e-2 * res.norm()[0]
    with pytest.raises(SimulationBlowUp, match="the open loop is unstable"):
        simulate(plant, OpenLoop(), blowup=1e2, **kw)


def test_initial_norm_is_the_same_for_every_controller() -> None:
    """norm()[0] is the norm of the initial data before the first boundary update, the same for
    every controller, and it is the initial value that the blow-up message quotes."""
    plant = paper_2x2_plant()
    kw = dict(T=0.05, dt=0.005, N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    norms = [simulate(plant, ctrl, **kw).norm()[0]
             for ctrl in (OpenLoop(), Backstepping(), AdaptiveBackstepping())]
    assert norms[0] == norms[1] == norms[2]
    # the exact norm of (sin 2 pi x, x) is sqrt(1/2 + 1/3); trapezoid error O(dx^2)
    assert abs(norms[0] - np.sqrt(1 / 2 + 1 / 3)) < 1e-3
    res = simulate(plant, Backstepping(), **kw)
    assert res.u[0, 0] == 0.0 and res.m[0, -1] == 1.0  # m0(1) = 1, not U(0)
    assert res.m[1, -1] == res.U[1]  # later samples carry their boundary values
    with pytest.raises(SimulationBlowUp) as exc:
        simulate(plant, OpenLoop(), blowup=1.0, **{**kw, "T": 20.0})
    msg = str(exc.value)
    assert f"(initial {norms[0]:.3g}," in msg and "the open loop is unstable" in msg
    assert exc.value.result.norm()[0] == norms[0]
    last = exc.value.result.norm()[-1]
    assert last <= 1.0 * (1 + norms[0]) < float(msg.split("reached ")[1].split(" ")[0])


def test_adaptive_step_is_stable_and_converges_in_dt() -> None:
    """Issue 8: with the then paper-2x2 options, dt = 0.02 blew up (norm 1e12 at t = 2.9 s).
    The adaptive loop is now stable up to the transport CFL limit, and the state and estimates at
    t = 2 s (through the stiff transient, norm 22) converge as dt is halved."""
    sc = SCENARIOS["paper-2x2"]()
    opt = AdaptationOptions(c_bounds=(3.0, 3.0, 3.0, 3.0), r_bound=6.0)
    out = {}
    for dt in (0.02, 0.01, 0.005):
        res = simulate(sc.plant, AdaptiveBackstepping(options=opt), T=2.0, dt=dt,
                       N=20, u0=sc.u0, m0=sc.m0, record_every=int(round(2.0 / dt)))
        out[dt] = np.concatenate([res.u[-1], res.m[-1], res.c_hat[-1].ravel()])
    res = simulate(sc.plant, AdaptiveBackstepping(options=opt), T=4.0, dt=0.02, N=20,
                   u0=sc.u0, m0=sc.m0)  # through the peak of the transient
    assert res.norm().max() < 100
    d1 = np.linalg.norm(out[0.02] - out[0.01])
    d2 = np.linalg.norm(out[0.01] - out[0.005])
    assert d2 < 0.6 * d1, (d1, d2)
    assert d2 < 0.1 * np.linalg.norm(out[0.005])  # measured 0.051


def test_damped_flow_matches_matrix_exponential() -> None:
    """The closed-form local flow against scipy's expm of the 3x3 system (e, q, int e), over
    over-, under- and critically damped, undamped and uncoupled cases."""
    cases = [(0.0, 0.0), (0.0, 4.0), (4.0, 4.0), (4.0, 4.0 + 1e-13), (3000.0, 5e4),
             (10.0, 0.0), (1e-3, 1e5), (2.0, 1.0)]
    rng = np.random.default_rng(3)
    for k, om2 in cases:
        for h in (1e-3, 0.01, 0.1):
            e0, q0 = rng.normal(size=2)
            M = np.array([[0.0, 1.0, 0.0], [0.0, -k, -1.0], [0.0, om2, 0.0]])
            E, e, _ = expm(M * h) @ np.array([0.0, e0, q0])
            eh, Eh = damped_flow(np.array([e0]), np.array([q0]), k, np.array([om2]), h)
            assert abs(eh[0] - e) < 1e-10 * (1 + abs(e)), (k, om2, h)
            assert abs(Eh[0] - E) < 1e-10 * (h + abs(E)), (k, om2, h)


def test_proj_matches_its_definition() -> None:
    """Proj{tau, hat} = 0 where |hat| >= bound and hat tau >= 0, else tau (paper, after eq.
    lawc12), elementwise; and the r-hat law uses it."""
    b = 2.0
    hat = np.array([2.0, 2.0, -2.0, -2.0, 1.0, -1.0, 3.0, 2.0, 0.0])
    tau = np.array([1.0, -1.0, -1.0, 1.0, 5.0, -5.0, -1.0, 0.0, 1.0])
    want = np.array([0.0, -1.0, 0.0, 1.0, 5.0, -5.0, -1.0, 0.0, 1.0])
    assert np.array_equal(proj(tau, hat, b), want)
    rng = np.random.default_rng(0)
    hat, tau = rng.uniform(-3, 3, 1000), rng.normal(size=1000)
    got = proj(tau, hat, b)
    stop = (np.abs(hat) >= b) & (hat * tau >= 0)
    assert np.all(got[stop] == 0) and np.array_equal(got[~stop], tau[~stop]) and stop.any()
    # the r-hat law: at the bound an outward rate is cut, an inward one passes
    x = np.linspace(0, 1, 5)
    ident = PassiveIdentifier(1.0, 1.0, x, SCHEMES["upwind2"],
                              AdaptationOptions(r_bound=4.0, gains=(1, 1, 1, 1, 2.0)))
    u, m = np.full(5, 1.0), np.full(5, 1.0)
    s = {"uh": np.zeros(5), "mh": np.zeros(5), "rh": 4.0}  # e1(0) m(0) = 1 > 0: outward
    assert ident.r_rate(s, u, m) == 0.0
    assert ident.r_rate({**s, "rh": -4.0}, u, m) == 2.0
    assert ident.r_rate({**s, "rh": 3.9}, u, m) == 2.0


def test_clip_counter_sees_a_projection_that_does_nothing(monkeypatch) -> None:
    """The violation count is what catches a broken projection: with proj() replaced by the
    identity, the clip has to hold estimates the projection should have held."""
    import hyperno.discretize.loop._identifier as ident_mod

    monkeypatch.setattr(ident_mod, "proj", lambda tau, hat, bound: tau)
    opt = AdaptationOptions(c_bounds=(1.05, 1.05, 2.05, 1.05), r_bound=4.2)
    res = simulate(paper_2x2_plant(), AdaptiveBackstepping(options=opt), T=2.0, dt=0.005,
                   N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    assert res.clips.violations > 0


@pytest.mark.parametrize("kwargs,error,fragment", [
    ({"dt": 0.05}, CFLError, "CFL = 1 > 0.6"),
    ({"dt": -1.0}, ValueError, "dt = -1.0 is out of range"),
    ({"T": float("nan")}, ValueError, "T = nan"),
    ({"N": 1}, ValueError, "N = 1"),
    ({"scheme": "weno"}, ValueError, "scheme must be one of"),
    ({"delay": 0.0007}, ValueError, "multiple of dt"),
    ({"record_every": 0}, ValueError, "record_every"),
    ({"T": "10"}, TypeError, "T = '10' must be a number"),
    ({"dt": None}, TypeError, "dt = None must be a number"),
    ({"T": 0.0125}, ValueError, r"T = 0.0125 is not a whole number of steps dt = 0.005"),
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


def test_r_hat_law_step_limit() -> None:
    """What stays explicit in the adaptive step has a limit of its own: the r-hat law's rate is
    below gains[4], so RK4 needs gains[4] * dt <= 2.78 and forward Euler <= 2."""
    kw = dict(T=0.1, dt=0.005, N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    for scheme, g5, ok in (("upwind2", 540.0, True), ("upwind2", 600.0, False),
                           ("upwind1", 390.0, True), ("upwind1", 410.0, False)):
        ctrl = AdaptiveBackstepping(options=AdaptationOptions(gains=(20, 20, 20, 20, g5)))
        if ok:
            simulate(paper_2x2_plant(), ctrl, scheme=scheme, **kw)
        else:
            with pytest.raises(ValueError, match=r"gains\[4\] \* dt <= 2"):
                simulate(paper_2x2_plant(), ctrl, scheme=scheme, **kw)


class WrongShape:
    """A provider whose gains lack the last node (a plausible off-by-one)."""

    def __init__(self, base: ExactKernels) -> None:
        self.base = base

    def gains(self, c, r):
        Ku, Km = self.base.gains(c, r)
        return Ku[:-1], Km[:-1]


@pytest.mark.parametrize("make", [
    lambda p: Backstepping(provider=p),
    lambda p: AdaptiveBackstepping(provider=p,
                                   options=AdaptationOptions(c_bounds=(3,) * 4, r_bound=6)),
])
def test_a_provider_with_wrongly_shaped_gains_is_named(make) -> None:
    from hyperno import ParameterError

    provider = WrongShape(ExactKernels.for_grid(1.0, 1.0, 20))
    with pytest.raises(ParameterError, match=r"kernel provider WrongShape returned gains of "
                       r"shapes \(20,\) and \(20,\).*each of shape \(21,\)") as exc:
        simulate(paper_2x2_plant(), make(provider), T=0.05, dt=0.005, N=20,
                 u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    assert exc.value.name == "provider"
