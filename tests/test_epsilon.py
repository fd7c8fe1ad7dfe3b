"""Theorem 3's constants and the maximized epsilon_0 (verify/_epsilon.py)."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from hyperno.verify import (
    BoundsError,
    DesignGains,
    L1Hypotheses,
    ProofBounds,
    maximize_epsilon0,
    proof_constants,
)

# Moderate bounds (epsilon0 ~ 1e-8) and paper-like ones (epsilon0 ~ 10^-4900, log10 only).
SMALL = dict(K_bar=0.5, M=(1.0,) * 10, L_bar=0.5, Gamma_bar=1.5, c_bar=(0.1, 0.2, 0.3, 0.4),
             r_bar=0.5, lam=1.0, mu=2.0)
LARGE = dict(K_bar=5.0, M=(1.0,) * 10, L_bar=10.0, Gamma_bar=11.0, c_bar=(3.0,) * 4,
             r_bar=6.0, lam=1.0, mu=1.0)


@pytest.fixture(scope="module")
def small() -> ProofBounds:
    return ProofBounds(**SMALL)


def sample_feasible(b: ProofBounds, rng: np.random.Generator, n: int, eta: float = 0.5,
                    nu: float = 1.0):
    """Random (delta, k, a, alpha3, alpha5) with d > eta and a mu >= h1, over several decades
    (alpha3, alpha5 log-uniform around their default, a from its lower bound up to 100x)."""
    out = []
    for _ in range(n):
        c = proof_constants(b, delta=1.0, k=1.0, a=1.0, young_weight=nu)
        a = max(c.h1 / b.mu, 1e-3) * 10 ** (2 * rng.uniform(0, 1) ** 4)  # dense near the bound
        c = proof_constants(b, delta=1.0, k=1.0, a=a, young_weight=nu)
        al3 = c.alpha3 * 10 ** rng.uniform(-1, 1)
        al5 = c.alpha5 * 10 ** rng.uniform(-1, 1)
        c = proof_constants(b, delta=1.0, k=1.0, a=a, alpha3=al3, alpha5=al5, young_weight=nu)
        d_target = eta + 10 ** rng.uniform(-3, 1)
        delta = (d_target + c.h2 + a * c.h5) / b.lam + 10 ** rng.uniform(-4, 1)
        k = (d_target + c.h6 + c.h3 / a) / b.mu + 10 ** rng.uniform(-4, 1)
        out.append((delta, k, a, al3, al5))
    return out


@pytest.mark.parametrize("params,nu", [(SMALL, 1.0), (LARGE, 1.0), (LARGE, 1e-3)],
                         ids=["small", "paper-like", "paper-like-nu1e-3"])
@pytest.mark.parametrize("form", ["corrected", "as_printed"])
def test_nlp_maximum_beats_random_feasible_points(params: dict, nu: float, form: str) -> None:
    b = ProofBounds(**params)
    res = maximize_epsilon0(b, form=form, young_weight=nu)
    assert res.converged, res.status
    rng = np.random.default_rng(0)
    values = []
    for dl, kk, aa, a3, a5 in sample_feasible(b, rng, 1500, nu=nu):
        c = proof_constants(b, delta=dl, k=kk, a=aa, alpha3=a3, alpha5=a5, young_weight=nu,
                            form=form)
        assert c.feasible
        values.append(c.log10_epsilon0)
    values = np.array(values)
    tol = 1e-9 * max(1.0, abs(res.log10_value))
    assert values.max() <= res.log10_value + tol
    # the sampler gets close (within a factor 3 of epsilon0, or 0.1% of its log10 where that
    # is thousands of decades), so the comparison is not vacuous
    assert values.max() >= res.log10_value - max(math.log10(3.0), 1e-3 * abs(res.log10_value))


@pytest.mark.parametrize("params,nu", [(SMALL, 1.0), (LARGE, 1.0), (LARGE, 1e-3)],
                         ids=["small", "paper-like", "paper-like-nu1e-3"])
def test_maximizer_matches_an_independent_reduction(params: dict, nu: float) -> None:
    """Independent: at the optimum both decay constraints are active, so delta and k are
    affine in d; maximize over (d, a, alpha3, alpha5) with scipy's Nelder-Mead instead."""
    b = ProofBounds(**params)
    res = maximize_epsilon0(b, young_weight=nu)
    c0 = proof_constants(b, delta=1.0, k=1.0, a=1.0, alpha3=1.0, alpha5=1.0, young_weight=nu)
    eta = 0.5
    om = b.c_bar[1] * b.L_bar
    h2_fixed = c0.h2 - 2.0
    h3_fixed = c0.h3 - b.c_bar[1] ** 2 - om**2 / 2

    def neg_log_eps2(z: np.ndarray) -> float:
        d = eta + math.exp(z[0])
        a = c0.h1 / b.mu + math.exp(z[1])
        al3, al5 = math.exp(z[2]), math.exp(z[3])
        delta = (d + h2_fixed + al3 + al5 + a * c0.h5) / b.lam
        k = (d + c0.h6 + (h3_fixed + b.c_bar[1] ** 2 / al3 + om**2 / (2 * al5)) / a) / b.mu
        return delta + float(np.logaddexp(math.log(a), -delta)) + k - math.log(d - eta)

    m = res.maximizer
    best = None
    for start in ([0.0, 0.0, 0.0, 0.0], [math.log(m["d"] - eta + 1e-3),
                                        math.log(max(m["a"] - c0.h1 / b.mu, 1e-6)),
                                        math.log(m["alpha3"]), math.log(m["alpha5"])]):
        opt = minimize(neg_log_eps2, start, method="Nelder-Mead",
                       options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000,
                                "maxfev": 40000})
        best = opt if best is None or opt.fun < best.fun else best
    log10_ref = -0.5 * (best.fun + math.log(b.mu * b.Gamma_bar**2)) / math.log(10)
    # IPOPT is at least as good as Nelder-Mead, and they agree
    assert res.log10_value >= log10_ref - 1e-7 * max(1, abs(log10_ref))
    assert res.log10_value == pytest.approx(log10_ref, abs=1e-5 * max(1, abs(log10_ref)))


def test_constraints_hold_at_maximizer_and_report_active(small: ProofBounds) -> None:
    res = maximize_epsilon0(small)
    c = res.constants
    assert res.converged and c.feasible
    assert c.d > c.decay_margin
    assert c.d == pytest.approx(min(small.lam * c.delta - c.h2 - c.a * c.h5,
                                    small.mu * c.k - c.h6 - c.h3 / c.a), rel=1e-12)
    assert c.a * small.mu >= c.h1
    # both decay constraints bind (objective falls with delta and k, rises with d)
    assert c.d_V4 == pytest.approx(c.d_V5, rel=1e-6)
    assert any(n.startswith("V4 decay") for n in res.active)
    assert any(n.startswith("V5 decay") for n in res.active)
    assert c.h2 == pytest.approx(2 * small.c_bar[0] + c.alpha3 + math.sqrt(2) * c.omega_bar
                                 + c.alpha5 + 4 + 4 * c.A3**2)
    # a1 is the best constant of a1 (p + q)^2 <= e^-delta p^2 + a q^2
    p, q = c.a, math.exp(-c.delta)  # the extremal ratio p/q = a e^delta
    assert c.a1 * (p + q) ** 2 == pytest.approx(math.exp(-c.delta) * p**2 + c.a * q**2)
    # epsilon0 = sqrt(a1 (2d - 1) / (2 a mu e^k Gamma^2)) at the maximizer
    ref = math.sqrt(c.a1 * (2 * c.d - 1) / (2 * c.a * small.mu * math.exp(c.k)
                                             * small.Gamma_bar**2))
    assert res.value == pytest.approx(ref, rel=1e-10)
    text = str(res)
    assert "epsilon0 =" in text and "active constraints" in text and "L2(0,1)" in text


def test_paper_like_bounds_underflow_but_report_log10() -> None:
    res = maximize_epsilon0(ProofBounds(**LARGE))
    assert res.converged
    assert res.value == 0.0 and res.log10_value < -1000
    assert "10^" in str(res)
    # a mu >= h1 = 3 lam r_bar^2 binds when r_bar is large
    assert any(n.startswith("boundary cancellation") for n in res.active)


def test_as_printed_differs_by_sqrt_a(small: ProofBounds) -> None:
    c = proof_constants(small, delta=30.0, k=30.0, a=3.0)
    assert c.feasible
    assert c.epsilon0_as_printed == pytest.approx(c.epsilon0 * math.sqrt(3.0), rel=1e-12)


def test_epsilon0_scales_as_one_over_gamma_bar() -> None:
    prev = None
    base = None
    for G in (1.5, 2.0, 4.0, 10.0):
        res = maximize_epsilon0(ProofBounds(**{**SMALL, "Gamma_bar": G}))
        assert res.converged
        if base is None:
            base = (G, res.value, res.maximizer)
        else:
            # closed form: Gamma_bar enters only as the factor 1/Gamma_bar
            assert res.value == pytest.approx(base[1] * base[0] / G, rel=1e-7)
            assert res.maximizer["a"] == pytest.approx(base[2]["a"], rel=1e-6)
            assert res.value < prev
        prev = res.value


def test_epsilon0_falls_as_bounds_grow() -> None:
    values = [maximize_epsilon0(ProofBounds(**{**SMALL, "K_bar": K, "L_bar": K,
                                                "Gamma_bar": 1 + K})).value
              for K in (0.1, 0.5, 1.0, 2.0)]
    assert all(x > y for x, y in zip(values, values[1:], strict=False))


def test_gamma_bar_bounds_the_perturbation() -> None:
    """|Gamma| <= eps Gamma_bar (||w|| + ||z||) for random kernels with |L| <= L_bar and gain
    errors of L2 norm eps, on a fine grid (the inequality the derivation uses)."""
    rng = np.random.default_rng(1)
    N = 200
    x = np.linspace(0, 1, N + 1)
    wq = np.full(N + 1, 1.0 / N)
    wq[[0, -1]] /= 2
    L_bar, eps = 2.0, 0.1
    G_lo = 1 + L_bar / math.sqrt(2)
    # the aligned case w = z = 1, L = L_bar, gain errors = eps gives exactly 1 + L_bar/2
    ones = np.ones(N + 1)
    mhat = ones + 2 * L_bar * x
    aligned = (wq @ (eps * ones) + wq @ (eps * mhat)) / (eps * 2)
    assert aligned == pytest.approx(1 + L_bar / 2, rel=1e-6)
    assert aligned <= G_lo
    worst = 0.0
    for _ in range(200):
        Lu = L_bar * rng.uniform(-1, 1, (N + 1, N + 1)) * (rng.random() < 0.5 or 1.0)
        Lm = L_bar * np.sign(rng.uniform(-1, 1)) * np.ones((N + 1, N + 1))
        w, z = rng.normal(size=N + 1), rng.normal(size=N + 1)
        tri = np.tril(np.ones((N + 1, N + 1)))
        mhat = z + (tri * Lu) @ (wq * w) + (tri * Lm) @ (wq * z)
        Ku, Km = rng.normal(size=N + 1), rng.normal(size=N + 1)
        Ku *= eps / math.sqrt(wq @ Ku**2)
        Km *= eps / math.sqrt(wq @ Km**2)
        Gamma = -(wq @ (Ku * w)) - (wq @ (Km * mhat))
        nw, nz = math.sqrt(wq @ w**2), math.sqrt(wq @ z**2)
        worst = max(worst, abs(Gamma) / (eps * (nw + nz)))
    assert worst <= G_lo * (1 + 1e-2)  # quadrature slack only
    assert worst > 0.1  # not vacuous


def test_k1_k2_bracket_and_theta_need_hypotheses(small: ProofBounds) -> None:
    c = proof_constants(small, delta=12.0, k=20.0, a=3.0, design=DesignGains())
    assert 0 < c.k1 < c.k2
    assert c.theta1 is None and c.theta2 is None and "not determined" in c.theta_note
    h = L1Hypotheses(rates=1.0, e1_boundary=1.0, rz_boundary=1.0)
    c2 = proof_constants(small, delta=12.0, k=20.0, a=3.0, hypotheses=h)
    assert c2.theta1 > 0 and c2.theta2 >= 1
    c3 = proof_constants(small, delta=12.0, k=20.0, a=3.0,
                         hypotheses=L1Hypotheses(rates=2.0, e1_boundary=1.0, rz_boundary=1.0))
    assert c3.theta1 > c2.theta1


def test_nlp_failure_is_reported_not_silent(small: ProofBounds) -> None:
    res = maximize_epsilon0(small, ipopt_options={"max_iter": 1})
    assert not res.converged
    assert math.isnan(res.value)
    assert "NOT CONVERGED" in str(res)


@pytest.mark.parametrize("field,value,match", [
    ("K_bar", -1.0, "K_bar = -1.0 is out of range"),
    ("L_bar", math.inf, "L_bar = inf is out of range"),
    ("lam", 0.0, "lam = 0.0 is out of range"),
    ("mu", math.nan, "mu = nan"),
    ("M", (1.0,) * 9, "M must have 10 values"),
    ("M", (1.0,) * 9 + (-2.0,), r"M\[9\] = -2.0"),
    ("c_bar", (1.0, 1.0, math.inf, 1.0), r"c_bar\[2\] = inf"),
    ("Gamma_bar", 1.1, "Gamma_bar = 1.1 is out of range"),
    ("r_bar", "x", r"r_bar must be a real number \(finite and >= 0\); got 'x' of type str"),
])
def test_bad_bounds_are_named(field: str, value: object, match: str) -> None:
    with pytest.raises(BoundsError, match=match):
        ProofBounds(**{**SMALL, field: value})


def test_bad_options_are_named(small: ProofBounds) -> None:
    with pytest.raises(BoundsError, match="form = 'printed' is out of range; allowed: one of"):
        maximize_epsilon0(small, form="printed")  # type: ignore[arg-type]
    with pytest.raises(BoundsError, match="decay_margin = -1"):
        maximize_epsilon0(small, decay_margin=-1)
    with pytest.raises(BoundsError, match="delta = 0"):
        proof_constants(small, delta=0, k=1.0, a=1.0)
    with pytest.raises(BoundsError, match=r"gains\[4\] = 0"):
        DesignGains(gains=(1, 1, 1, 1, 0))


def test_success_with_an_infeasible_projected_point_says_so(small: ProofBounds, monkeypatch,
                                                            caplog) -> None:
    """IPOPT succeeding while the point projected onto the feasible set is infeasible is
    reported as exactly that (it used to log 'did not converge: Solve_Succeeded'); the value is
    NaN and the report says NOT CONVERGED."""
    import dataclasses
    import logging

    import hyperno.verify._epsilon as E

    real = E.proof_constants
    monkeypatch.setattr(E, "proof_constants",
                        lambda *a, **k: dataclasses.replace(real(*a, **k), feasible=False))
    with caplog.at_level(logging.WARNING, logger=E.logger.name):
        res = maximize_epsilon0(small)
    assert not res.converged and math.isnan(res.value)
    assert res.status.startswith("Solve_Succeeded (but the projected point is infeasible")
    msg = caplog.records[-1].getMessage()
    assert "did not converge" not in msg and "projected point is infeasible" in msg
    assert "NOT CONVERGED" in str(res)


def test_large_bounds_converge_after_the_tolerance_retry() -> None:
    """paper-2x2's upper estimates (K-bar 1.64e6, L-bar 1360) at nu = 1e-2: IPOPT's tol 1e-12
    ends in Search_Direction_Becomes_Too_Small at delta ~ 1e6; the retry with tol 1e-10
    converges, says so in the status, and beats random feasible points."""
    b = ProofBounds(K_bar=1.637e6, M=(0.0,) * 10, L_bar=1360.36, Gamma_bar=1361.36,
                    c_bar=(1.5, 1.5, 3.0, 1.5), r_bar=6.0, lam=1.0, mu=1.0)
    res = maximize_epsilon0(b, young_weight=1e-2)
    assert res.converged and math.isfinite(res.log10_value), res.status
    assert "retried with tol 1e-10" in res.status
    rng = np.random.default_rng(1)
    best = max(proof_constants(b, delta=dl, k=kk, a=aa, alpha3=a3, alpha5=a5,
                               young_weight=1e-2).log10_epsilon0
               for dl, kk, aa, a3, a5 in sample_feasible(b, rng, 300, nu=1e-2))
    assert best <= res.log10_value + 1e-9 * abs(res.log10_value)
