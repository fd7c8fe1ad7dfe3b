"""ARZ: equilibrium checks (ERRATA 3, 4), linearisation against the nonlinear model, closed loop."""

import numpy as np
import pytest
from scipy.optimize import brentq

from hyperno import ARZ, AdaptiveBackstepping, OpenLoop, simulate, simulate_arz
from hyperno.discretize import ExactKernels, arz_adaptation
from hyperno.symbolic import PlantParameterError, paper_arz, veh_per_km
from hyperno.verify import arz_type_kernels


def test_paper_equilibrium_numbers() -> None:
    a = paper_arz()
    assert a.v_star == pytest.approx(10.0)  # ERRATA 4: not 36 m/s
    assert a.p_star == pytest.approx(30.0)
    assert (a.lam, a.mu, a.r0) == pytest.approx((10.0, 20.0, -2.0))  # r0 from V', ERRATA 3
    assert a.q_star == pytest.approx(0.12 * 10.0)


@pytest.mark.parametrize("kwargs,fragment", [
    ({"v_star": 36.0}, "not on the fundamental diagram"),
    ({"rho_star": veh_per_km(40.0)}, "free flow"),
    ({"rho_star": veh_per_km(170.0)}, "below rho_max"),
    ({"tau": -60.0}, "tau"),
    ({"gamma": float("nan")}, "gamma"),
])
def test_bad_arz_parameters(kwargs: dict, fragment: str) -> None:
    base = dict(v_max=40.0, rho_max=veh_per_km(160.0), rho_star=veh_per_km(120.0), tau=60.0,
                gamma=1.0, length=600.0)
    base.update(kwargs)
    with pytest.raises(PlantParameterError, match=fragment):
        ARZ(**base)


def test_state_maps_round_trip() -> None:
    a = paper_arz()
    x = np.linspace(0, a.length, 7)
    rho = a.rho_star * (1 + 0.2 * np.cos(x / 100))
    v = a.v_star * (1 + 0.1 * np.sin(x / 50))
    u1, m1 = a.to_characteristic(rho, v, x)
    rho2, v2 = a.from_characteristic(u1, m1, x)
    assert np.allclose(rho2, rho, rtol=1e-13) and np.allclose(v2, v, rtol=1e-13)
    assert np.allclose(a.to_characteristic(np.full(3, a.rho_star), np.full(3, a.v_star),
                                           x[:3]), 0.0)


def _nonlinear(a: ARZ, eps: float, N: int, T: float = 60.0) -> np.ndarray:
    dt = T / np.ceil(T / (0.8 * (a.length / N) / 23.0))  # CFL 0.8, a whole number of steps
    res = simulate_arz(a, OpenLoop(), T=T, dt=dt, N=N,
                       rho0=lambda z: a.rho_star * (1 + eps * np.sin(3 * np.pi * z)),
                       v0=lambda z: a.v_star * (1 - 0.1 * eps * np.sin(3 * np.pi * z)),
                       record_every=10**9)
    return np.concatenate([res.loop.u[-1], res.loop.m[-1]])


def test_linearisation_against_nonlinear_model() -> None:
    """(b) The nonlinear response splits into an even part that scales like the amplitude
    squared and an odd part that converges, as the cells are refined, to the linear 2x2 plant of
    ``to_plant2x2`` (lam = v*, mu = gamma p* - v*, c(x), r0) started from the linearised state."""
    a = paper_arz()
    plant = a.to_plant2x2()
    L = a.length
    errs = []
    for N in (250, 500, 1000):
        out = {e: _nonlinear(a, e, N) for e in (0.02, -0.02, 0.01, -0.01)}
        even = [(out[e] + out[-e]) / 2 for e in (0.02, 0.01)]
        ratio = np.linalg.norm(even[0]) / np.linalg.norm(even[1])
        assert 3.9 < ratio < 4.1, ratio
        odd = (out[0.01] - out[-0.01]) / (2 * 0.01)

        def s(z):
            return np.sin(3 * np.pi * z)

        lin = simulate(plant, OpenLoop(), T=60.0, dt=0.25 / N / plant.mu, N=N,
                       u0=lambda z: s(z) * (a.gamma * a.p_star - 0.1 * a.v_star)
                       * np.exp(L * z / (a.tau * a.v_star)),
                       m0=lambda z: -0.1 * a.v_star * s(z), record_every=10**9)
        ref = np.concatenate([lin.u[-1], lin.m[-1]])
        errs.append(np.linalg.norm(odd - ref) / np.linalg.norm(ref))
    assert errs[-1] < 0.25 and errs[0] / errs[1] > 1.3 and errs[1] / errs[2] > 1.3, errs


def test_open_loop_rate_matches_theory_and_adaptive_converges() -> None:
    """(d) At the paper's values the open-loop ARZ does not diverge: the linearisation's loop
    gain is 1 - exp(-L/(tau v*)) < 1, and the measured decay rate of the nonlinear model equals
    the real root of its characteristic equation. The adaptive closed loop converges to
    (rho*, v*) much faster, with the estimate of c bounded."""
    a = paper_arz()
    lam, mu, tau, L = a.lam, a.mu, a.tau, a.length
    A = 1 / lam + 1 / mu

    def char(s: float) -> float:
        beta = 1 / (tau * lam) + s * A
        return abs(a.r0) / (mu * tau) * (1 - np.exp(-beta * L)) / beta - 1

    s_theory = brentq(char, -0.5, 0.5)
    rho0 = lambda z: a.rho_star * (1 + 0.1 * np.sin(3 * np.pi * z))  # noqa: E731
    v0 = lambda z: a.v_star * (1 - 0.01 * np.sin(3 * np.pi * z))  # noqa: E731
    ol = simulate_arz(a, OpenLoop(), T=600.0, dt=0.2, N=100, rho0=rho0, v0=v0, record_every=50)
    dev = ol.deviation(a)
    late = ol.t >= 300
    rate = np.polyfit(ol.t[late], np.log(dev[late]), 1)[0]
    assert rate == pytest.approx(s_theory, rel=1e-3)
    opts = arz_adaptation(a, 50.0)
    cl = simulate_arz(a, AdaptiveBackstepping(options=opts), T=300.0, dt=0.2, N=100, rho0=rho0,
                      v0=v0, record_every=50)
    dcl = cl.deviation(a)
    assert dcl[-1] < 1e-4 * dcl[0]
    assert dcl[-1] < 1e-2 * dev[ol.t.searchsorted(300.0)]
    assert np.abs(cl.loop.c_hat[:, 2]).max() <= opts.c_bounds[2] + 1e-15
    assert np.all(cl.rho > 0)


def test_controller_uses_closed_form_kernel() -> None:
    """(e) With c_hat = c the gains are the closed-form ARZ kernels K(1, xi)."""
    a = paper_arz()
    plant = a.to_plant2x2()
    N = 100
    x = np.arange(N + 1) / N
    Ku_cf, Km_cf = arz_type_kernels(np.ones_like(x), x, lam=plant.lam, mu=plant.mu, r=a.r0,
                                    C=-1 / a.tau, b=a.length / (a.tau * a.v_star))
    Ku, Km = ExactKernels.for_grid(plant.lam, plant.mu, N).gains(plant.sample(x), plant.r)
    scale = np.abs(Km_cf).max()
    assert np.abs(Ku - Ku_cf).max() < 1e-5 * scale and np.abs(Km - Km_cf).max() < 1e-5 * scale
    opts = arz_adaptation(a, a.tau)  # initial estimate = the true c
    res = simulate_arz(a, AdaptiveBackstepping(options=opts), T=1.0, dt=0.2, N=N,
                       rho0=lambda z: a.rho_star * (1 + 0.1 * np.sin(3 * np.pi * z)),
                       v0=a.v_star)
    assert np.abs(res.loop.Ku1[0] - Ku_cf).max() < 1e-5 * scale
    assert np.abs(res.loop.Km1[0] - Km_cf).max() < 1e-5 * scale


def test_bad_initial_state() -> None:
    a = paper_arz()
    with pytest.raises(ValueError, match="v0 must be > 0"):
        simulate_arz(a, OpenLoop(), T=1.0, dt=0.2, N=20, rho0=a.rho_star, v0=0.0)
    with pytest.raises(ValueError, match="rho0 must lie in"):
        simulate_arz(a, OpenLoop(), T=1.0, dt=0.2, N=20, rho0=a.rho_max, v0=a.v_star)


def test_blowup_rule_and_message_use_the_recorded_initial_deviation() -> None:
    """simulate_arz stops by the rule of simulate, relative to the deviation recorded at t = 0,
    and says which loop it was."""
    from hyperno import SimulationBlowUp

    a = paper_arz()
    kw = dict(T=20.0, dt=0.2, N=20, rho0=lambda z: a.rho_star * (1 + 0.1 * np.sin(3 * np.pi * z)),
              v0=a.v_star)
    with pytest.raises(SimulationBlowUp) as exc:
        simulate_arz(a, OpenLoop(), blowup=0.05, **kw)
    dev0 = exc.value.result.deviation(a)[0]
    msg = str(exc.value)
    assert dev0 > 0.05
    assert "relative deviation from (rho*, v*) reached" in msg
    assert f"(initial {dev0:.3g}, limit {0.05 * (1 + dev0):.3g})" in msg
    assert "the open loop is unstable" in msg
