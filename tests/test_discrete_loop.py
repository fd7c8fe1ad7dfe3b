"""The linearized discretized loop (CasADi's Jacobian of one step) against the continuous
method-of-lines system of linear_loop and against the numpy simulate."""


import numpy as np
import pytest

from hyperno import Backstepping, OpenLoop, paper_2x2_plant, simulate
from hyperno.discretize import SCHEMES, CFLError, DiscreteLoop, discrete_loop, linear_loop


def polynomial_step(A: np.ndarray, B: np.ndarray, dt: float, stages: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Euler (stages = 1) or RK4 (stages = 4) one-step matrices of q' = A q + B v."""
    n = A.shape[0]
    Ad, Bd, term = np.eye(n), np.zeros_like(B), np.eye(n)
    for j in range(1, stages + 1):
        Bd = Bd + dt * term @ B / j  # dt^j A^(j-1) / j!
        term = term @ (dt * A) / j
        Ad = Ad + term
    return Ad, Bd


@pytest.mark.parametrize("scheme", ["upwind2", "upwind1"])
@pytest.mark.parametrize("loop", ["open-loop", "backstepping"])
def test_step_jacobian_is_the_time_stepper_polynomial(scheme: str, loop: str) -> None:
    """For this linear plant the RK4 step's Jacobian is the RK4 polynomial of A dt and
    Euler's is I + A dt, with linear_loop's A, B (independently built): 1e-12."""
    plant = paper_2x2_plant()
    N = 20
    stages = SCHEMES[scheme].stages
    dt = 0.5 * SCHEMES[scheme].cfl_limit / N
    d = discrete_loop(plant, N, dt, scheme=scheme, loop=loop)
    L = linear_loop(plant, N, scheme=scheme, loop=loop)
    Ad, Bd = polynomial_step(L.A, L.B, dt, stages)
    assert d.Ad.shape == (2 * N, 2 * N) and d.Bd.shape == (2 * N, 1)
    assert np.abs(d.Ad - Ad).max() <= 1e-12
    assert np.abs(d.Bd - Bd).max() <= 1e-12
    assert np.abs(d.Bd).max() > 0
    assert np.abs(d.Ad - d.continuous.discrete_step_matrix(dt)).max() <= 1e-12
    assert (d.N, d.scheme, d.loop) == (N, scheme, loop) and (d.gains is None) == (
        loop == "open-loop")
    ss = d.state_space()
    assert ss.dt == dt and ss.nstates == 2 * N and ss.ninputs == 1


def test_spectrum_open_loop_unstable_backstepping_stable() -> None:
    """paper-2x2: the open loop grows (spectral radius > 1), exact backstepping decays; the
    discrete abscissa ln(rho)/dt of the RK4 step equals the continuous one to O(dt^4)."""
    plant = paper_2x2_plant()
    N, dt = 20, 0.005
    for loop, sign in (("open-loop", 1), ("backstepping", -1)):
        d = discrete_loop(plant, N, dt, loop=loop)
        assert sign * (d.spectral_radius() - 1) > 0
        assert abs(d.spectral_abscissa() - linear_loop(plant, N, loop=loop).spectral_abscissa()
                   ) < 1e-6
        assert abs(d.eigenvalues()[0]) == pytest.approx(d.spectral_radius(), rel=1e-14)


@pytest.mark.parametrize("scheme", ["upwind2", "upwind1"])
def test_open_loop_step_map_reproduces_simulate(scheme: str) -> None:
    """The numpy simulate's open loop advances the reduced state by exactly Ad (1e-12)."""
    plant = paper_2x2_plant()
    N, dt = 20, 0.005
    res = simulate(plant, OpenLoop(), T=0.1, dt=dt, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                   m0=lambda x: x, scheme=scheme)
    d = discrete_loop(plant, N, dt, scheme=scheme)
    q = np.concatenate([res.u[:, 1:], res.m[:, :-1]], axis=1)
    pred = q[1:-1] @ d.Ad.T  # from t = dt on (the sample at t = 0 is before the first bc)
    assert np.abs(pred - q[2:]).max() <= 1e-12 * (1 + np.abs(q).max())


def test_discrete_loop_bad_input() -> None:
    plant = paper_2x2_plant()
    with pytest.raises(CFLError, match="CFL"):
        discrete_loop(plant, 20, 0.05)
    with pytest.raises(ValueError, match="dt = -0.1"):
        discrete_loop(plant, 20, -0.1)
    with pytest.raises(ValueError, match="loop = 'adaptive' is out of range"):
        discrete_loop(plant, 20, 0.005, loop="adaptive")
    with pytest.raises(TypeError, match="Plant2x2"):
        discrete_loop("paper-2x2", 20, 0.005)
    assert isinstance(discrete_loop(plant, 4, 0.01), DiscreteLoop)


@pytest.mark.parametrize("scheme", ["upwind2", "upwind1"])
def test_as_simulated_map_reproduces_simulate_backstepping(scheme: str) -> None:
    """boundary="as_simulated": the (2N+2)-state Jacobian is the map the numpy simulate
    iterates under backstepping (its lagged control law), to 1e-12; its spectral radius differs
    from the solved form's by O(dt) only."""
    plant = paper_2x2_plant()
    N, dt = 20, 0.005
    res = simulate(plant, Backstepping(), T=0.1, dt=dt, N=N,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, scheme=scheme)
    d = discrete_loop(plant, N, dt, scheme=scheme, loop="backstepping",
                      boundary="as_simulated")
    assert d.Ad.shape == (2 * N + 2, 2 * N + 2)
    # the state a step starts from: its interior nodes as recorded, its boundary values those
    # of the step before (the explicit step leaves them); from t = 2 dt on (the sample at
    # t = 0 is the initial data before the first boundary update)
    y = np.concatenate([res.u, res.m], axis=1)
    x = y.copy()
    x[1:, [0, 2 * N + 1]] = y[:-1, [0, 2 * N + 1]]
    pred = x[2:-1] @ d.Ad.T
    assert np.abs(pred - x[3:]).max() <= 1e-12 * (1 + np.abs(x).max())
    solved = discrete_loop(plant, N, dt, scheme=scheme, loop="backstepping")
    assert abs(d.spectral_radius() - solved.spectral_radius()) < 10 * dt
    assert d.spectral_radius() < 1


@pytest.mark.parametrize("scheme", ["upwind2", "upwind1"])
def test_plant_step_with_input_reproduces_delayed_simulate(scheme: str) -> None:
    """plant_step_function(control="input") (U held over the step, as an RL action) is the
    step numpy simulate takes with an actuation delay, where U(t - delay) is held: fed the
    recorded inputs it reproduces every recorded state to 1e-12."""
    from hyperno.discretize import plant_step_function

    plant = paper_2x2_plant()
    N, dt = 20, 0.005
    res = simulate(plant, Backstepping(), T=0.1, dt=dt, N=N, delay=0.01,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, scheme=scheme)
    f = plant_step_function(plant.lam, plant.mu, N, scheme=scheme, control="input")
    c = plant.sample(res.x).ravel()
    worst = 0.0
    for k in range(2, res.t.size - 1):
        u, m = res.u[k].copy(), res.m[k].copy()
        u[0], m[-1] = res.u[k - 1][0], res.m[k - 1][-1]  # left by the explicit step
        u_post, m_post, U, u_next, m_next = (np.array(v).ravel() for v in f(
            u, m, res.U[k], c, plant.r, dt))
        assert U[0] == res.U[k]
        worst = max(worst, np.abs(u_post - res.u[k]).max(), np.abs(m_post - res.m[k]).max(),
                    np.abs(u_next[1:] - res.u[k + 1][1:]).max(),
                    np.abs(m_next[:-1] - res.m[k + 1][:-1]).max())
    assert worst <= 1e-12
    assert np.abs(res.U[2:]).max() > 0.1  # the input matters
