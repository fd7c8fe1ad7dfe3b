"""The loop's stability margin against gain error (verify/_margin.py, verify/_hinf.py).

Every check goes through a route independent of the margin's own construction: the loop
matrices of :func:`linear_loop` / :func:`discrete_loop` with perturbed gains, ``simulate`` with
a perturbed provider, SLICOT's ``ab13dd`` (through python-control, when slycot is installed).
"""

from __future__ import annotations

import numpy as np
import pytest

import hyperno
from hyperno.discretize import discrete_loop, linear_loop
from hyperno.symbolic import Plant2x2
from hyperno.verify import UnstableLoopError, stability_margin
from hyperno.verify.margin._hinf import bilinear_to_continuous, hinf_norm, sigma_max
from hyperno.verify.margin._margin import FixedGains, _loop_gains, gain_norm, loop_matrices

PAPER = hyperno.paper_2x2_plant()
# A plant whose peak and real-radius frequency are not at omega = 0 (lam != mu).
OSC = Plant2x2(lam=1.0, mu=2.0, c1=0.5, c2=1.0, c3=3.0, c4=0.2, r=1.0)
PLANTS = {"paper-2x2": PAPER, "lam1-mu2": OSC}


@pytest.fixture(scope="module")
def margins():
    return {k: stability_margin(p, 20) for k, p in PLANTS.items()}


def _perturbed(plant, N, margin, s):
    Ku, Km = _loop_gains(plant, N, None)
    return FixedGains(Ku + s * margin.worst[0], Km + s * margin.worst[1])


def test_loop_matrices_are_linear_loops_and_its_node_values():
    N = 12
    Ku, Km = _loop_gains(OSC, N, None)
    A, B, C, D = loop_matrices(OSC, N, "upwind2", Ku, Km)
    lin = linear_loop(OSC, N, loop="backstepping")
    np.testing.assert_allclose(A, lin.A, rtol=0, atol=1e-12 * np.abs(lin.A).max())
    np.testing.assert_allclose(B, lin.B, rtol=0, atol=1e-12)
    rng = np.random.default_rng(1)
    q, v = rng.normal(size=2 * N), 0.7
    u, m = lin.full_state(q, v)
    w = np.full(N + 1, 1.0 / N)
    w[[0, -1]] /= 2
    y = np.concatenate([w * u, w * m]) / np.sqrt(1.0 / N)
    np.testing.assert_allclose(C @ q + D[:, 0] * v, y, rtol=1e-12, atol=1e-12)


def test_hinf_matches_a_frequency_sweep_and_slicot():
    Ku, Km = _loop_gains(OSC, 20, None)
    A, B, C, D = loop_matrices(OSC, 20, "upwind2", Ku, Km)
    res = hinf_norm(A, B, C, D)
    assert res.certified
    sweep = max(sigma_max(A, B, C, D, w) for w in np.linspace(0, 60, 1201))
    assert sweep <= res.gamma * (1 + 1e-9)
    assert sweep >= res.gamma * (1 - 1e-2)  # the sweep's step resolves the peak to 1 %
    control = pytest.importorskip("control")
    pytest.importorskip("slycot")
    g, _ = control.linfnorm(control.ss(A, B, C, D), tol=1e-10)
    assert abs(res.gamma / g - 1) < 1e-7


def test_bilinear_map_keeps_the_frequency_response():
    rng = np.random.default_rng(0)
    Ad = 0.3 * rng.normal(size=(6, 6))
    Bd, Cd, Dd = rng.normal(size=(6, 2)), rng.normal(size=(3, 6)), rng.normal(size=(3, 2))
    Ac, Bc, Cc, Dc = bilinear_to_continuous(Ad, Bd, Cd, Dd)
    for th in (0.3, 1.1, 2.5):
        z = np.exp(1j * th)
        Gd = Cd @ np.linalg.solve(z * np.eye(6) - Ad, Bd) + Dd
        s = 1j * np.tan(th / 2)
        Gc = Cc @ np.linalg.solve(s * np.eye(6) - Ac, Bc) + Dc
        np.testing.assert_allclose(Gc, Gd, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", list(PLANTS))
def test_worst_error_destabilizes_between_0_9_and_1_1(margins, name):
    plant, mg = PLANTS[name], margins[name]
    assert mg.certified
    assert mg.delta_c <= mg.delta_r * (1 + 1e-9)
    assert gain_norm(*mg.worst) == pytest.approx(mg.delta_r, rel=1e-9)
    a = {s: linear_loop(plant, 20, loop="backstepping",
                        provider=_perturbed(plant, 20, mg, s)).spectral_abscissa()
         for s in (0.9, 1.0, 1.1)}
    assert a[0.9] < 0 < a[1.1]
    assert abs(a[1.0]) < 1e-6 * max(1.0, abs(mg.spectral_abscissa))


def test_discrete_lft_is_the_simulated_map_with_perturbed_gains(margins):
    from hyperno.verify.margin._margin import _discrete_parts

    N, dt = 10, 0.02
    Ku, Km = _loop_gains(OSC, N, None)
    A, B, C, D = _discrete_parts(OSC, N, dt, "upwind2", Ku, Km)
    rng = np.random.default_rng(3)
    eu, em = rng.normal(size=N + 1), rng.normal(size=N + 1)
    es = np.concatenate([eu, em]) / np.sqrt(N)  # e' = sqrt(dx) e
    E = np.kron(np.eye(B.shape[1]), es[None, :])
    closed = A + B @ np.linalg.solve(np.eye(B.shape[1]) - E @ D, E @ C)
    ref = discrete_loop(OSC, N, dt, loop="backstepping", boundary="as_simulated",
                        provider=FixedGains(Ku + eu, Km + em)).Ad
    np.testing.assert_allclose(closed, ref, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("name", list(PLANTS))
def test_discrete_margin_brackets_the_simulated_map(margins, name):
    plant, mg = PLANTS[name], margins[name]
    d = mg.discrete
    assert d is not None and d.certified
    # small gain is sound: the simulated radius along worst is not below it
    assert d.delta_c <= d.worst_scale * mg.delta_r * (1 + 1e-6)
    rho = {s: discrete_loop(plant, 20, d.dt, loop="backstepping", boundary="as_simulated",
                            provider=_perturbed(plant, 20, mg, s * d.worst_scale)
                            ).spectral_radius() for s in (0.9, 1.1)}
    assert rho[0.9] < 1 < rho[1.1]


def test_gradient_ascent_on_the_sphere_finds_no_unstable_error(margins):
    """Projected gradient ascent of the loop's spectral abscissa over real errors with
    ||e|| = 0.9 delta_r, from 12 random starts and from worst itself."""
    mg = margins["paper-2x2"]
    N = 20
    Ku, Km = _loop_gains(PAPER, N, None)
    A, B, C, D = loop_matrices(PAPER, N, "upwind2", Ku, Km)
    radius = 0.9 * mg.delta_r
    rng = np.random.default_rng(7)
    starts = [rng.normal(size=C.shape[0]) for _ in range(12)]
    starts.append(np.concatenate(mg.worst) / np.sqrt(N))
    best = -np.inf
    for e in starts:
        e = radius * e / np.linalg.norm(e)
        step = 0.05 * radius
        for _ in range(60):
            den = 1.0 - e @ D[:, 0]
            Acl = A + np.outer(B[:, 0], e @ C) / den
            lam, V = np.linalg.eig(Acl)
            k = int(np.argmax(lam.real))
            best = max(best, float(lam[k].real))
            W = np.linalg.inv(V)
            wB, v = W[k] @ B[:, 0], V[:, k]
            grad = np.real(wB * ((C @ v) / den + (e @ C @ v) * D[:, 0] / den ** 2))
            grad -= (grad @ e) * e / radius ** 2   # tangent to the sphere
            if np.linalg.norm(grad) == 0:
                break
            e = e + step * grad / np.linalg.norm(grad)
            e = radius * e / np.linalg.norm(e)
    assert best < 0.0


def test_unstable_nominal_loop_is_one_clear_error():
    N = 20
    zeros = (np.zeros(N + 1), np.zeros(N + 1))
    with pytest.raises(UnstableLoopError, match="spectral abscissa"):
        stability_margin(PAPER, N, gains=zeros)
    with pytest.raises(hyperno.ParameterError, match="shape"):
        stability_margin(PAPER, N, gains=(np.zeros(5), np.zeros(5)))


def test_simulate_decays_at_0_9_and_grows_at_1_1(margins):
    """The time domain: ``simulate`` with gains k + s * worst_scale * worst."""
    mg = margins["paper-2x2"]
    N, d = 20, mg.discrete
    out = {}
    for s in (0.9, 1.1):
        prov = _perturbed(PAPER, N, mg, s * d.worst_scale)
        res = hyperno.simulate(PAPER, hyperno.Backstepping(provider=prov), T=60.0, dt=d.dt,
                               N=N, u0=lambda x: np.sin(np.pi * x), m0=1.0, record_every=40)
        nrm = res.norm()
        out[s] = np.log(nrm[-1] / nrm[len(nrm) // 2]) / (res.t[-1] - res.t[len(nrm) // 2])
    assert out[0.9] < 0 < out[1.1]


@pytest.mark.slow
def test_margin_converges_in_N():
    m80 = stability_margin(PAPER, 80, discrete=False)
    m160 = stability_margin(PAPER, 160, discrete=False)
    assert abs(m160.delta_c / m80.delta_c - 1) < 0.01


def test_margin_over_box_is_attained_and_labelled():
    from hyperno.verify import PAPER_BOX, margin_over_box

    box = dict(PAPER_BOX)
    b = margin_over_box(N=20, box=box, samples=6, starts=1, max_evals=8, seed=1)
    assert b.inf_upper == pytest.approx(float(np.min(b.delta_c)))
    assert np.all(b.worst >= b.lower) and np.all(b.worst <= b.upper)
    # attained: the loop at the worst point has that margin (recomputed by the full routine)
    p = hyperno.paper_2x2_plant(tuple(b.worst[:4]), float(b.worst[4]))
    assert b.unstable == 0
    assert stability_margin(p, 20, discrete=False).delta_c == pytest.approx(b.inf_upper,
                                                                            rel=1e-9)
    assert "ESTIMATE" in str(b) and "upper bound on the infimum" in str(b)
    with pytest.raises(hyperno.ParameterError, match="box"):
        margin_over_box(box={"r": (2.0, 5.0)})


def test_margin_over_a_parameter_set_matches_each_plant():
    from hyperno.verify import margin_over_set, parameter_set

    ps = parameter_set("paper-2x2")
    m = margin_over_set(ps, N=20, samples=4, seed=0)
    for z, d in zip(m.points, m.delta_c, strict=True):
        if d == 0.0:
            with pytest.raises(UnstableLoopError):
                stability_margin(ps.plant(z), 20, discrete=False)
        else:
            assert stability_margin(ps.plant(z), 20, discrete=False).delta_c == pytest.approx(
                d, rel=1e-9)
    assert m.inf_upper == float(np.min(m.delta_c)) and "upper bound on the infimum" in str(m)


def test_common_lmi_of_one_loop_is_its_margin():
    pytest.importorskip("cvxpy")
    from hyperno.verify.margin._common import common_margin

    cm = common_margin([PAPER], 20)
    assert cm.status == "verified" and cm.verified
    assert cm.delta_common == pytest.approx(stability_margin(PAPER, 20, discrete=False).delta_c,
                                            rel=1e-3)
