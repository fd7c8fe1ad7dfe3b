"""The discretized loop as a linear system (discretize/linear/_linear_loop.py,
verify/_spectrum.py)."""

import numpy as np
import pytest

from hyperno import Backstepping, OpenLoop, paper_2x2_plant, simulate
from hyperno.discretize import GridError, linear_loop, numpy_rhs
from hyperno.symbolic import paper_arz
from hyperno.verify import spectrum_sweep

SCHEMES = ("upwind1", "upwind2")
LOOPS = ("open-loop", "backstepping")


@pytest.fixture(scope="module")
def plant():
    return paper_2x2_plant()


@pytest.fixture(scope="module")
def arz():
    return paper_arz().to_plant2x2()


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("loop", LOOPS)
def test_jacobian_matches_finite_differences_of_numpy_rhs(plant, scheme: str, loop: str) -> None:
    N = 20
    L = linear_loop(plant, N, scheme=scheme, loop=loop)
    q = np.random.default_rng(0).normal(size=2 * N)
    h = 1e-6
    J = np.column_stack([(numpy_rhs(L, q + h * e) - numpy_rhs(L, q - h * e)) / (2 * h)
                         for e in np.eye(2 * N)])
    assert np.abs(J - L.A).max() <= 1e-8 * np.abs(L.A).max()
    Bfd = (numpy_rhs(L, q, 1e-6) - numpy_rhs(L, q, -1e-6)) / 2e-6
    assert np.abs(Bfd - L.B[:, 0]).max() <= 1e-8 * np.abs(L.A).max()
    assert np.abs(L.B).max() > 0  # the actuator reaches the state
    # the numpy right-hand side is linear, and A q + B v reproduces it
    assert np.allclose(numpy_rhs(L, q, 0.3), L.A @ q + 0.3 * L.B[:, 0], rtol=0,
                       atol=1e-10 * np.abs(L.A).max())


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("loop", LOOPS)
def test_one_simulate_step_is_the_stepper_polynomial_of_A(plant, scheme: str, loop: str) -> None:
    """simulate's one step equals I + dt A (Euler) or the RK4 polynomial of dt A, to round-off;
    except RK4 in closed loop, where simulate evaluates U with the previous stage's boundary
    nodes (a one-stage lag), which costs O(dt) relative to the step."""
    N, dt = 20, 0.005
    L = linear_loop(plant, N, scheme=scheme, loop=loop)
    ctl = OpenLoop() if loop == "open-loop" else Backstepping()

    def mismatch(dt: float, q: np.ndarray) -> float:
        u0, m0 = L.full_state(q)
        res = simulate(plant, ctl, T=dt, dt=dt, N=N, u0=u0, m0=m0, scheme=scheme)
        step = L.discrete_step_matrix(dt) @ q
        return np.abs(L.reduce(res.u[-1], res.m[-1]) - step).max() / np.abs(step - q).max()

    x = L.x
    q = L.reduce(np.sin(2 * np.pi * x), x)
    e1 = mismatch(dt, q)
    if scheme == "upwind2" and loop == "backstepping":
        e2 = mismatch(dt / 2, q)
        assert e1 < 1e-3
        assert 1.7 < e1 / e2 < 2.3  # first order in dt: the stage lag, nothing else
    else:
        assert e1 < 1e-11
        qr = np.random.default_rng(1).normal(size=2 * N)
        assert mismatch(dt, qr) < 1e-11


def measured_rate(plant, N: int, scheme: str, T: float, dt: float, t_fit: float,
                  record_every: int = 1) -> float:
    res = simulate(plant, OpenLoop(), T=T, dt=dt, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                   m0=lambda x: x, scheme=scheme, record_every=record_every, blowup=1e15)
    sel = res.t >= t_fit
    return float(np.polyfit(res.t[sel], np.log(res.norm()[sel]), 1)[0])


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("case", ["paper-2x2", "paper-arz"])
def test_eigenvalues_predict_measured_open_loop_rate(plant, arz, scheme: str, case: str) -> None:
    """Decay/growth rate of ||(u, m)|| from simulate runs against the spectral abscissa of A
    (same grid, same scheme). Tolerances: 1% against the continuous-time abscissa (forward
    Euler's time-stepping error is ~0.6% on paper-2x2 at dt = 0.005, the paper's step); 1e-4
    against the abscissa of the stepper's one-step matrix, which is what simulate iterates."""
    if case == "paper-2x2":
        p, N, T, dt, t_fit, rec = plant, 20, 8.0, 0.005, 4.0, 1
    else:
        p, N, T, dt, t_fit, rec = arz, 50, 900.0, 0.2, 300.0, 10
    L = linear_loop(p, N, scheme=scheme)
    rate = measured_rate(p, N, scheme, T, dt, t_fit, rec)
    sa = L.spectral_abscissa()
    discrete = np.log(np.abs(np.linalg.eigvals(L.discrete_step_matrix(dt))).max()) / dt
    assert rate == pytest.approx(sa, rel=1e-2)
    assert rate == pytest.approx(discrete, rel=1e-4)
    if case == "paper-2x2":
        assert sa > 2.0  # open-loop unstable
    else:
        assert -0.012 < sa < -0.010  # slowly stable (ERRATA item 10)


def test_arz_open_loop_root_converges_to_minus_one_ninetieth(arz) -> None:
    """Closed form: with c3 = -e^{-xi}/60, r = -2, lam = 1/60, mu = 1/30 the characteristic
    equation 1 = (r/mu) int_0^1 c3(xi) e^{-s xi (1/lam + 1/mu)} d xi becomes
    z = 1 - e^{-z}, z = 1 + 90 s, with the simple root z = 0: s = -1/90 exactly."""
    errs = [abs(linear_loop(arz, N, scheme="upwind2").spectral_abscissa() + 1 / 90)
            for N in (50, 100)]
    assert errs[1] < 1e-3 / 90
    assert errs[0] / errs[1] > 3.0  # second order in dx


def test_state_space(plant) -> None:
    """python-control's StateSpace of the loop (its import takes a few seconds)."""
    L = linear_loop(plant, 20, scheme="upwind2", loop="backstepping")
    sys = L.state_space()
    assert sys.nstates == 40 and sys.ninputs == 1
    assert np.allclose(np.sort_complex(sys.poles()), np.sort_complex(L.eigenvalues()))


def test_sweep_open_loop_unstable_backstepping_stable(plant) -> None:
    table = spectrum_sweep(plant, case="paper-2x2", Ns=(20, 40))
    assert len(table.rows) == 8
    for row in table.select(loop="open-loop"):
        assert row.abscissa > 2.0
    for row in table.select(loop="backstepping"):
        assert row.abscissa < -0.5
    assert "| paper-2x2 | upwind2 | backstepping | 40 |" in str(table)


def test_bad_input(plant) -> None:
    with pytest.raises(ValueError, match="loop = .closed. is out of range; allowed: one of"):
        linear_loop(plant, 20, loop="closed")
    with pytest.raises(ValueError, match="scheme must be one of"):
        linear_loop(plant, 20, scheme="upwind3")
    with pytest.raises(GridError):
        linear_loop(plant, 1)
    with pytest.raises(TypeError, match="Plant2x2"):
        linear_loop("paper-2x2", 20)  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.parametrize("N", [40, 80])
def test_eigenvalues_predict_closed_loop_decay(plant, N: int) -> None:
    """Exact backstepping, upwind2: the late-time decay of ||(u, m)|| in simulate runs against
    the spectral abscissa (5%: the closed-loop A is far from normal, and simulate's one-stage
    lag in U is O(dt))."""
    L = linear_loop(plant, N, scheme="upwind2", loop="backstepping")
    dt = 0.4 / N
    res = simulate(plant, Backstepping(), T=6.0, dt=dt, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                   m0=lambda x: x, scheme="upwind2")
    sel = res.t >= 3.0
    rate = float(np.polyfit(res.t[sel], np.log(res.norm()[sel]), 1)[0])
    assert rate == pytest.approx(L.spectral_abscissa(), rel=5e-2)
