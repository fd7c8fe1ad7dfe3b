"""The helpers behind the proof-check notebooks (hyperno.verify._proof_checks)."""

import math

import numpy as np
import pytest
from scipy.integrate import trapezoid

import hyperno
from hyperno._validation import ParameterError
from hyperno.verify import (
    L1Hypotheses,
    ProofBounds,
    identifier_run,
    kernel_rate_crosscheck,
    measured_hypotheses,
    proof_constants,
    stability_functional,
    target_residual_along_run,
    theorem3_estimate,
    transformation_matrices,
    triangle_norm,
    v6_functional,
)


def bump(x):
    return np.sin(np.pi * x) ** 2


@pytest.fixture(scope="module")
def adaptive():
    plant = hyperno.Plant2x2(lam=1.0, mu=1.0, c1=0.3, c2=-0.25, c3=lambda x: 0.5 * np.cos(2 * x),
                             c4=lambda x: 0.3 * np.sin(3 * x), r=0.8)
    opts = hyperno.AdaptationOptions(c_bounds=(0.5, 0.4, 0.6, 0.35), r_bound=1.0)
    res = hyperno.simulate(plant, hyperno.AdaptiveBackstepping(options=opts), T=2.0, dt=0.01,
                           N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    return plant, opts, res


def test_target_residual_along_run_separates_the_kernel_forms() -> None:
    """On simulated open-loop data of the paper plant the corrected kernels leave a residual
    that falls with the grid; the printed ones an O(1) residual."""
    plant = hyperno.paper_2x2_plant()
    out = {}
    for N in (20, 40):
        run = hyperno.simulate(plant, hyperno.OpenLoop(), T=1.0, dt=0.4 / N, N=N, u0=bump,
                               m0=bump)
        for form in ("corrected", "as_printed"):
            sol = hyperno.solve_kernels(plant, N, kernel_form=form, backend="numpy")
            out[N, form] = target_residual_along_run(run, sol, t_min=0.1)
    assert out[40, "corrected"] < 0.4 * out[20, "corrected"]
    assert out[40, "as_printed"] > 0.2 and out[40, "as_printed"] > 10 * out[40, "corrected"]
    with pytest.raises(ParameterError, match="solve the kernels on the run's grid"):
        target_residual_along_run(run, hyperno.solve_kernels(plant, 20, backend="numpy"))
    with pytest.raises(ParameterError, match="t_min"):
        target_residual_along_run(run, sol, t_min=5.0)


def test_transformation_matrices_integrate_by_the_trapezoidal_rule() -> None:
    """Kernels 1 and x*xi: z(x) = m - int_0^x u - int_0^x x xi m, exact for linear data."""
    N = 8
    x = np.arange(N + 1) / N
    X, XI = np.meshgrid(x, x, indexing="ij")
    low = XI <= X
    sol = hyperno.KernelSolution(x=x, Ku=np.where(low, 1.0, np.nan),
                                 Km=np.where(low, X * XI, np.nan), plant=None,
                                 kernel_form="corrected", backend="numpy")
    Au, Am = transformation_matrices(sol)
    u, m = 2.0 + 0 * x, 1.0 + 0 * x
    z = m - Au @ u - Am @ m
    assert np.allclose(z, 1.0 - 2.0 * x - x * x**2 / 2)


def test_identifier_run_dissipation_and_memberships(adaptive) -> None:
    """V1 decreases by at least the integral of the dissipation D (the identity of Lemma 1's
    proof); e_i at t = 0 are the initial data (zero identifier)."""
    plant, opts, res = adaptive
    run = identifier_run(res, plant, opts)
    assert np.all(np.diff(run.V1) <= 1e-8 * run.V1[0])
    assert np.all(run.dissipated <= (run.V1[0] - run.V1) + 1e-9 * run.V1[0])
    dx = 1.0 / 20
    u0 = np.sin(2 * np.pi * res.x)
    assert run.e1_norm2[0] == pytest.approx(np.sum(u0**2) * dx - 0.5 * dx * (u0[0]**2 + u0[-1]**2))
    assert run.integral(np.ones_like(run.t)) == pytest.approx(2.0)
    assert run.integral(np.ones_like(run.t_mid)) == pytest.approx(2.0)
    with pytest.raises(ParameterError, match="samples"):
        run.integral(np.ones(3))
    bs = hyperno.simulate(plant, hyperno.OpenLoop(), T=0.1, dt=0.01, N=20, u0=bump, m0=bump)
    with pytest.raises(ParameterError, match="adaptive run"):
        identifier_run(bs, plant, opts)
    frozen = hyperno.AdaptationOptions(adapt=(True, True, True, False, True))
    with pytest.raises(ParameterError, match="every parameter estimated"):
        identifier_run(res, plant, frozen)


def test_dissipation_is_the_whole_decrease_without_projection(adaptive) -> None:
    """With bounds the projection never reaches, dV1/dt = -D exactly for the PDEs: on the grid
    the integral of D falls short of the decrease of V1 only by the schemes' numerical
    dissipation, which halves with the grid (measured 0.85, 0.93, 0.966 of it for N = 20, 40,
    80). A wrong term in D (a factor 2 on the damping term, say) breaks either side."""
    plant = adaptive[0]
    opts = hyperno.AdaptationOptions(c_bounds=(5.0, 5.0, 5.0, 5.0), r_bound=10.0)
    share = []
    for N in (20, 40):
        res = hyperno.simulate(plant, hyperno.AdaptiveBackstepping(options=opts), T=2.0,
                               dt=0.16 / N, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                               m0=lambda x: x)
        assert res.clips.crossings == 0 and res.clips.violations == 0
        run = identifier_run(res, plant, opts)
        share.append(run.dissipated[-1] / (run.V1[0] - run.V1[-1]))
    assert share[0] < share[1] < 1.0
    assert 1.0 - share[1] < 0.6 * (1.0 - share[0])


def test_stability_functional_and_v6_at_t0(adaptive) -> None:
    """At t = 0 the identifier is zero: S(0) = ||u0||^2 + ||m0||^2 + sum ||c_i||^2 + r^2 (c_hat
    = 0, r_hat = 0) and V6(0) = V1(0) (w = z = 0)."""
    plant, opts, res = adaptive
    S = stability_functional(res, plant)
    x = res.x
    c = plant.sample(x)

    def l2(f):
        return float(trapezoid(f**2, x))

    expect = l2(np.sin(2 * np.pi * x)) + l2(x) + sum(l2(ci) for ci in c) + plant.r**2
    assert S[0] == pytest.approx(expect)
    assert v6_functional(res, plant, 0, delta=1.0, k=1.0, a=2.0) == pytest.approx(res.V1[0])
    assert v6_functional(res, plant, -1, delta=1.0, k=1.0, a=2.0) > res.V1[-1]
    with pytest.raises(ParameterError, match="index"):
        v6_functional(res, plant, res.t.size, delta=1.0, k=1.0, a=2.0)
    with pytest.raises(ParameterError, match="delta"):
        v6_functional(res, plant, 0, delta=-1.0, k=1.0, a=2.0)


def test_measured_hypotheses_and_the_theorem3_estimate(adaptive) -> None:
    plant, opts, res = adaptive
    hyp = measured_hypotheses(identifier_run(res, plant, opts))
    assert hyp.rates > 0 and hyp.e1_boundary > 0 and hyp.rz_boundary >= 0
    b = ProofBounds(K_bar=0.5, M=(0.1,) * 10, L_bar=1.0, Gamma_bar=2.0, c_bar=(0.5, 0.4, 0.6, 0.35),
                    r_bar=1.0, lam=1.0, mu=1.5)
    C = proof_constants(b, delta=3.0, k=2.0, a=1.0, young_weight=0.1,
                        hypotheses=L1Hypotheses(rates=1.0, e1_boundary=0.1, rz_boundary=0.1))
    S0 = 0.7
    direct = math.log10(2 * C.k2 / C.k1 * C.theta2 * S0) + C.theta1 * C.k2 * S0 / math.log(10)
    assert theorem3_estimate(C, S0) == pytest.approx(direct)
    huge = proof_constants(b, delta=800.0, k=2.0, a=1.0, young_weight=0.1,
                           hypotheses=L1Hypotheses(rates=1.0, e1_boundary=0.1, rz_boundary=0.1))
    assert huge.k1 == 0.0 and theorem3_estimate(huge, S0) == math.inf  # e^delta overflows
    with pytest.raises(ParameterError, match="theta1, theta2 are not determined"):
        theorem3_estimate(proof_constants(b, delta=3.0, k=2.0, a=1.0), S0)


def test_kernel_rate_crosscheck_three_ways() -> None:
    """B2a equals forward AD of the scheme to round-off and a central difference to 1e-7; a
    direction that differs only in r_t changes the rates (the check is not vacuous)."""
    plant = hyperno.paper_2x2_plant()
    x = np.linspace(0, 1, 13)
    rates = hyperno.ParameterRates(c1_t=np.cos(3 * x), c3_t=x, c4_t=lambda s: 1 - s, r_t=0.5)
    chk = kernel_rate_crosscheck(plant, rates, 12)
    assert chk.ad_error < 1e-12 and chk.fd_error < 1e-7
    other = kernel_rate_crosscheck(plant, hyperno.ParameterRates(c1_t=np.cos(3 * x), c3_t=x,
                                                                 c4_t=lambda s: 1 - s), 12)
    assert np.nanmax(np.abs(other.b2a[1] - chk.b2a[1])) > 1e-3 * chk.scale
    with pytest.raises(ParameterError, match="eps"):
        kernel_rate_crosscheck(plant, rates, 12, eps=0.0)


def test_triangle_norm() -> None:
    """||1||^2 over the triangle is its area 1/2 (the trapezoid rule is exact for constants up
    to the O(h) of its diagonal weights, here compared on two grids)."""
    for N in (10, 40):
        K = np.where(np.tri(N + 1, dtype=bool), 1.0, np.nan)
        assert triangle_norm(K) == pytest.approx(math.sqrt(0.5), abs=1.0 / N)
    with pytest.raises(ParameterError, match="square"):
        triangle_norm(np.ones((3, 4)))
