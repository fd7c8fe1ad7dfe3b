"""The gymnasium environments: the env checker, seeding, exact step counts, bad input, and the
plant step against the library's own closed loops."""

from __future__ import annotations

import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import hyperno.envs  # noqa: E402  (registers the ids)
from hyperno import SCENARIOS, simulate, simulate_arz  # noqa: E402
from hyperno.discretize import ARZState, Linear2x2Plant, OpenLoop  # noqa: E402
from hyperno.envs import EnvActionError, EnvOptionError, EnvResetNeeded  # noqa: E402
from hyperno.envs._plant import linear_map_2x2, step_2x2  # noqa: E402

IDS = hyperno.envs.ENV_IDS
FAST = {"Hyperbolic2x2-v0": {"T": 0.5}, "ARZ-v0": {"T": 20.0, "N": 40}}


def _zero() -> np.ndarray:
    return np.zeros(1, dtype=np.float32)


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("env_id", IDS)
def test_env_checker_passes(env_id: str) -> None:
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)


def test_import_hyperno_does_not_import_the_envs_room() -> None:
    code = ("import sys, hyperno; assert 'gymnasium' not in sys.modules; "
            "assert 'hyperno.envs' not in sys.modules; assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode_and_reset_resets(env_id: str) -> None:
    rng = np.random.default_rng(1)
    env = gym.make(env_id, noise=0.05, **FAST[env_id]).unwrapped
    actions = rng.uniform(-1, 1, size=(15, 1)).astype(np.float32)

    def episode(seed: int) -> tuple[np.ndarray, list[float]]:
        obs0, _ = env.reset(seed=seed)
        rewards = [env.step(a)[1] for a in actions]
        return obs0, rewards

    o1, r1 = episode(7)
    o2, r2 = episode(7)  # the same env, reset again with the same seed
    other = gym.make(env_id, noise=0.05, **FAST[env_id]).unwrapped
    o3, _ = other.reset(seed=7)
    o4, _ = env.reset(seed=8)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(o1, o3)
    assert r1 == r2
    assert not np.array_equal(o1, o4)


@pytest.mark.parametrize(("env_id", "T", "dt", "n"), [("Hyperbolic2x2-v0", 0.05, 0.005, 10),
                                                      ("Hyperbolic2x2-v0", 0.0125, 0.0025, 5),
                                                      ("ARZ-v0", 2.0, 0.1, 20),
                                                      ("ARZ-v0", 0.3, 0.1, 3)])
def test_steps_are_counted_exactly(env_id: str, T: float, dt: float, n: int) -> None:
    env = gym.make(env_id, T=T, dt=dt).unwrapped
    env.reset(seed=0)
    k, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = env.step(_zero())
        k += 1
        assert not terminated
        assert k <= n
        # the time is the decimal k dt (6 * 0.1 is 0.6, not the product 0.6000000000000001)
        assert info["t"] == float(Fraction(k) * Fraction(str(dt)))
    assert k == n == env.n_steps
    assert info["step"] == n
    assert info["t"] == pytest.approx(T, rel=1e-12)


@pytest.mark.parametrize("env_id", IDS)
def test_episode_length_must_be_whole_steps(env_id: str) -> None:
    T, dt = (0.0125, 0.005) if env_id.startswith("Hyp") else (0.25, 0.1)
    with pytest.raises(EnvOptionError, match=r"T = .* is not a whole number of steps") as e:
        gym.make(env_id, T=T, dt=dt)
    assert e.value.name == "T"


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("action", [np.zeros(2, np.float32), np.array([np.nan], np.float32),
                                    np.array([[0.1]]), "zero", [np.inf], None])
def test_bad_action_is_a_gymnasium_error(env_id: str, action: object) -> None:
    env = gym.make(env_id, **FAST[env_id]).unwrapped
    env.reset(seed=0)
    with pytest.raises(gym.error.InvalidAction, match="action") as e:
        env.step(action)
    assert isinstance(e.value, EnvActionError)


@pytest.mark.parametrize("env_id", IDS)
def test_action_outside_the_box_is_clipped(env_id: str) -> None:
    env = gym.make(env_id, **FAST[env_id]).unwrapped
    env.reset(seed=0)
    u_max = env.options.u_max
    assert env.step(np.array([10 * u_max], np.float32))[4]["U"] == pytest.approx(u_max)
    assert env.step([-10 * u_max])[4]["U"] == pytest.approx(-u_max)


@pytest.mark.parametrize("env_id", IDS)
def test_step_before_reset_and_after_the_end_needs_a_reset(env_id: str) -> None:
    env = gym.make(env_id, **FAST[env_id]).unwrapped
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(_zero())
    env.reset(seed=0)
    truncated = False
    while not truncated:
        truncated = env.step(_zero())[3]
    with pytest.raises(EnvResetNeeded, match="episode has ended"):
        env.step(_zero())
    env.reset(seed=0)
    env.step(_zero())  # runs again


def test_step_after_termination_needs_a_reset() -> None:
    env = gym.make("Hyperbolic2x2-v0", blowup=2.0).unwrapped  # the open loop passes it
    env.reset(seed=0)
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(_zero())
    assert terminated and not truncated and info["blowup"]
    assert 0 < info["t"] < 10.0
    with pytest.raises(gym.error.ResetNeeded):
        env.step(_zero())


@pytest.mark.parametrize("env_id", IDS)
def test_unknown_or_bad_options_are_refused_with_their_name(env_id: str) -> None:
    with pytest.raises(EnvOptionError, match="unknown option 'omega'") as e:
        gym.make(env_id, omega=2.0)
    assert e.value.name == "omega"
    with pytest.raises(EnvOptionError, match=r"N = 1 is out of range; allowed: an integer"):
        gym.make(env_id, N=1)
    with pytest.raises(EnvOptionError, match=r"dt = -0.1 is out of range"):
        gym.make(env_id, dt=-0.1)
    env = gym.make(env_id, **FAST[env_id]).unwrapped
    with pytest.raises(EnvOptionError, match="unknown option 'speed' for reset"):
        env.reset(options={"speed": 1.0})
    with pytest.raises(EnvOptionError, match=r"'N' fixes the spaces .* gymnasium.make"):
        env.reset(options={"N": 10})
    with pytest.raises(EnvOptionError, match="noise = nan"):
        env.reset(options={"noise": float("nan")})


def test_make_passes_options_and_reset_options_change_the_episode() -> None:
    env = gym.make("Hyperbolic2x2-v0", omega0=10.0, N=40).unwrapped
    assert env.observation_space.shape == (82,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[:41], np.sin(10 * np.pi * env.x), atol=1e-6)
    obs, _ = env.reset(seed=0, options={"omega0": 2.0})
    np.testing.assert_allclose(obs[:41], np.sin(2 * np.pi * env.x), atol=1e-6)
    obs, _ = env.reset(seed=0)  # per-episode options do not stick
    np.testing.assert_allclose(obs[:41], np.sin(10 * np.pi * env.x), atol=1e-6)


@pytest.mark.parametrize(("env_id", "N", "dt"), [("Hyperbolic2x2-v0", 200, 0.005),
                                                ("ARZ-v0", 40, 2.0)])
def test_bad_cfl_is_refused_before_work(env_id: str, N: int, dt: float) -> None:
    with pytest.raises(EnvOptionError, match="CFL = .* use dt <="):
        gym.make(env_id, N=N, dt=dt, T=100 * dt)


@pytest.mark.parametrize("scheme", ["upwind1", "upwind2"])
def test_linear_map_equals_the_scheme_step(scheme: str) -> None:
    sc = SCENARIOS["paper-2x2"]()
    plant = Linear2x2Plant(model=sc.plant, N=20, scheme=scheme)
    A, B = linear_map_2x2(plant, 0.005)
    z = np.random.default_rng(0).standard_normal((2, 21))
    for U in (0.0, 1.7):
        np.testing.assert_allclose(A @ z.ravel() + B * U, step_2x2(plant, z, U, 0.005).ravel(),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("scheme", ["upwind1", "upwind2"])
def test_hyperbolic_env_is_simulates_open_loop(scheme: str) -> None:
    sc = SCENARIOS["paper-2x2"]()
    res = simulate(sc.plant, OpenLoop(), T=1.0, dt=0.005, N=20, scheme=scheme,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    env = gym.make("Hyperbolic2x2-v0", T=1.0, scheme=scheme).unwrapped
    env.reset(seed=0)
    norms = [env.step(_zero())[4]["norm"] for _ in range(env.n_steps)]
    assert res.norm()[-1] > 3 * res.norm()[0]  # it grows: a comparison that means something
    np.testing.assert_allclose(env.state, np.stack([res.u[-1], res.m[-1]]), rtol=0,
                               atol=1e-10 * np.abs(res.u[-1]).max())
    np.testing.assert_allclose(norms, res.norm()[1:], rtol=1e-10)


def test_arz_env_is_simulate_arz_open_loop() -> None:
    sc = SCENARIOS["paper-arz"]()
    res = simulate_arz(sc.arz, OpenLoop(), T=20.0, dt=sc.dt, N=40, rho0=sc.rho0, v0=sc.v0,
                       fv_scheme=sc.fv_scheme)
    env = gym.make("ARZ-v0", T=20.0, N=40).unwrapped
    env.reset(seed=0)
    devs = [env.step(_zero())[4]["deviation"] for _ in range(env.n_steps)]
    rho, v = env.state
    np.testing.assert_allclose(rho, res.rho[-1], rtol=1e-12)
    np.testing.assert_allclose(v, res.v[-1], rtol=1e-12)
    np.testing.assert_allclose(devs, res.deviation(sc.arz)[1:], rtol=1e-10)


@pytest.mark.parametrize(("env_id", "key"), [("Hyperbolic2x2-v0", "norm"),
                                             ("ARZ-v0", "deviation")])
def test_return_is_the_norm_lost_minus_the_control_cost(env_id: str, key: str) -> None:
    env = gym.make(env_id, control_cost=0.5, **FAST[env_id]).unwrapped
    _, info0 = env.reset(seed=0)
    U, total, truncated = 0.3, 0.0, False
    while not truncated:
        _, r, _, truncated, info = env.step(np.array([U], np.float32))
        total += r
    scale = 1.0 if env_id.startswith("Hyp") else float(env.arz.v_star)
    o = env.options
    cost = 0.5 * (float(np.float32(U)) / scale) ** 2 * o.dt * env.n_steps  # in float64
    assert total == pytest.approx(info0[key] - info[key] - cost, rel=1e-9, abs=1e-12)
    assert cost > 1e-3 * abs(total)  # the cost term is not negligible in this check


def test_arz_failure_terminates_with_a_reason() -> None:
    env = gym.make("ARZ-v0", T=20.0, N=40).unwrapped
    env.reset(seed=0)
    rho, v = env.state  # a state whose speeds break the CFL condition of the next step
    env._s = ARZState(rho, rho * (10 * v + env.arz.p(rho)), 10 * v)
    _, r, terminated, truncated, info = env.step(_zero())
    assert terminated and not truncated and info["blowup"]
    assert "CFL" in info["failure"]
    assert np.isfinite(r)


def _allowed_dt(message: str) -> float:
    import re

    return float(re.search(r"use dt <= ([0-9.e-]+) s", message).group(1))


def test_arz_dt_is_checked_against_the_schemes_own_cfl_limit() -> None:
    from hyperno.discretize import ARZ_CFL_LIMITS

    # dt = 0.2 s passes Rusanov's limit 1 but not MUSCL's 1/2 (the default scheme): refused at
    # creation, naming dt, the scheme and the allowed dt, instead of failing at every first step
    with pytest.raises(EnvOptionError, match=r"dt = 0.2 s .* > 0.5, the limit of the 'muscl' "
                                             r"scheme.* use dt <= ") as muscl:
        gym.make("ARZ-v0", dt=0.2)
    assert muscl.value.name == "dt"
    with pytest.raises(EnvOptionError, match="'rusanov' scheme") as rusanov:
        gym.make("ARZ-v0", dt=0.5, T=300.0, scheme="rusanov")
    dt_muscl, dt_rusanov = _allowed_dt(str(muscl.value)), _allowed_dt(str(rusanov.value))
    # the allowed dt scales with the scheme's limit (rounded down to 3 digits)
    ratio = ARZ_CFL_LIMITS["rusanov"] / ARZ_CFL_LIMITS["muscl"]
    assert dt_rusanov / dt_muscl == pytest.approx(ratio, rel=1e-2)
    # the allowed dt is allowed: the steps run without a CFL failure, and 1.2 dt is refused
    for scheme, dt in (("muscl", dt_muscl), ("rusanov", dt_rusanov)):
        env = gym.make("ARZ-v0", dt=dt, T=50 * dt, scheme=scheme)
        env.reset(seed=0)
        for _ in range(50):
            _, _, terminated, _, info = env.step(_zero())
            assert not terminated and info["failure"] is None
        with pytest.raises(EnvOptionError, match="use dt <="):
            gym.make("ARZ-v0", dt=1.2 * dt, T=60 * dt, scheme=scheme)
    gym.make("ARZ-v0", dt=0.2, scheme="rusanov")  # within Rusanov's limit


def test_step_returns_the_observation_after_the_step() -> None:
    # the planted bug of issue 17: step returning the observation from before the step
    sc = SCENARIOS["paper-2x2"]()
    res = simulate(sc.plant, OpenLoop(), T=0.1, dt=0.005, N=20,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    env = gym.make("Hyperbolic2x2-v0", T=0.1).unwrapped
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, np.concatenate([res.u[0], res.m[0]]), rtol=1e-6, atol=1e-6)
    for k in range(1, env.n_steps + 1):
        obs = env.step(_zero())[0]
        want = np.concatenate([res.u[k], res.m[k]])
        np.testing.assert_allclose(obs, want, rtol=1e-6, atol=1e-6 * np.abs(want).max())
        assert np.array_equal(obs, env.state.ravel().astype(np.float32))
    assert np.abs(np.concatenate([res.u[-1], res.m[-1]])
                  - np.concatenate([res.u[-2], res.m[-2]])).max() > 1e-3  # steps change it


def test_arz_step_returns_the_observation_after_the_step() -> None:
    sc = SCENARIOS["paper-arz"]()
    n = 5
    res = simulate_arz(sc.arz, OpenLoop(), T=n * sc.dt, dt=sc.dt, N=40, rho0=sc.rho0,
                       v0=sc.v0, fv_scheme=sc.fv_scheme)
    env = gym.make("ARZ-v0", T=n * sc.dt, N=40).unwrapped
    env.reset(seed=0)
    a = env.arz
    for k in range(1, n + 1):
        obs = env.step(_zero())[0]
        want = np.concatenate([res.rho[k] / a.rho_star - 1, res.v[k] / float(a.v_star) - 1])
        np.testing.assert_allclose(obs, want.astype(np.float32), rtol=1e-5, atol=1e-7)
    assert np.abs(res.rho[-1] - res.rho[-2]).max() / a.rho_star > 1e-6  # steps change it
