"""The ARZ finite-volume schemes: order on smooth solutions, shocks, positivity, CFL limits.

Independent references: the exact solution of a contact (for ARZ a density profile carried at
the constant speed v with w = v + p(rho)), self-convergence on smooth data with the relaxation
source on, the exact Riemann data (left, middle and right states of ARZ are explicit), the root
of the linearisation's characteristic equation for the late open-loop decay (ERRATA item 10).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import brentq

from hyperno import SCENARIOS
from hyperno.discretize import CFLError
from hyperno.discretize.loop._arz_fv import relative_deviation
from hyperno.discretize.plants._arz_schemes import (
    ARZ_CFL_LIMITS,
    ARZ_SCHEME_ORDERS,
    ARZ_SCHEMES,
    DEFAULT_ARZ_SCHEME,
    ARZSchemeError,
    arz_fv_step,
    muscl_faces,
    rusanov_flux,
)
from hyperno.symbolic import ARZ, paper_arz, veh_per_km

GAUSS = np.polynomial.legendre.leggauss(6)


def _no_source() -> ARZ:
    """The paper's ARZ with a relaxation time so long that the source is off (exp(-dt/tau)
    rounds to 1), so that exact solutions of the homogeneous system apply."""
    return ARZ(v_max=40.0, rho_max=veh_per_km(160.0), rho_star=veh_per_km(120.0), tau=1e18,
               gamma=1.0, length=600.0)


def _cell_averages(f, N: int, L: float) -> np.ndarray:
    """Cell averages of ``f`` (a function of x in m) over N equal cells, by 6-point Gauss."""
    gx, gw = GAUSS
    pts = (np.arange(N) * (L / N))[:, None] + 0.5 * (L / N) * (gx + 1)[None, :]
    return (f(pts) * gw).sum(axis=1) / 2


def _initial(arz: ARZ, rho0, v0, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell averages of rho and y = rho (v + p(rho)) of point profiles, and v of the cells."""
    rho = _cell_averages(rho0, N, arz.length)
    y = _cell_averages(lambda x: rho0(x) * (v0(x) + arz.p(rho0(x))), N, arz.length)
    return rho, y, y / rho - arz.p(rho)


def _run(arz: ARZ, state, scheme: str, T: float, cfl: float, speed: float, *, U=lambda s: 0.0,
         each=None):
    """March ``state`` to T with the largest dt <= cfl dx / speed giving whole steps."""
    rho, y, v = state
    dx = arz.length / rho.size
    n = int(np.ceil(T / (cfl * dx / speed)))
    dt = T / n
    for k in range(n):
        rho, y, v = arz_fv_step(arz, rho, y, v, U((rho, y, v)), dt, dx, scheme=scheme, t=k * dt)
        if each is not None:
            each(rho, y, v)
    return rho, y, v


CFL = {"rusanov": 0.8, "muscl": 0.4}


def test_scheme_tables_and_bad_input() -> None:
    assert set(ARZ_SCHEMES) == set(ARZ_CFL_LIMITS) == set(ARZ_SCHEME_ORDERS)
    assert DEFAULT_ARZ_SCHEME in ARZ_SCHEMES
    a = paper_arz()
    rho, y, v = _initial(a, lambda x: a.rho_star + 0 * x, lambda x: a.v_star + 0 * x, 20)
    with pytest.raises(ARZSchemeError, match="scheme = 'weno'.*'rusanov', 'muscl'"):
        arz_fv_step(a, rho, y, v, 0.0, 0.1, 30.0, scheme="weno")
    with pytest.raises(ValueError):  # ARZSchemeError is a ValueError too
        arz_fv_step(a, rho, y, v, 0.0, 0.1, 30.0, scheme="MUSCL")
    for bad in (-0.1, 0.0, float("nan")):
        with pytest.raises(ARZSchemeError, match=r"dt = .* allowed: finite and > 0"):
            arz_fv_step(a, rho, y, v, 0.0, bad, 30.0)
    with pytest.raises(ARZSchemeError, match=r"dx = -30\.0 is out of range"):
        arz_fv_step(a, rho, y, v, 0.0, 0.1, -30.0, scheme="muscl")
    with pytest.raises(ARZSchemeError, match="at least 3 cells"):
        arz_fv_step(a, rho[:2], y[:2], v[:2], 0.0, 0.1, 30.0, scheme="muscl")


def test_cfl_limits() -> None:
    """The paper-arz grid (100 cells) at dt = 0.2 s is at CFL 0.77: allowed for Rusanov
    (<= 1), refused for MUSCL (<= 1/2) with a time step that then works (the scenario itself
    runs MUSCL at dt = 0.1 s)."""
    sc = dataclasses.replace(SCENARIOS["paper-arz"](), dt=0.2)
    a, N = sc.arz, sc.N
    rho, y, v = _initial(a, lambda x: sc.rho0(x / a.length), lambda x: sc.v0(x / a.length), N)
    dx = a.length / N
    arz_fv_step(a, rho, y, v, 0.0, sc.dt, dx, scheme="rusanov")
    with pytest.raises(CFLError, match=r"CFL = 0\.7\d > 0\.5 .*'muscl'.*use dt <= ") as info:
        arz_fv_step(a, rho, y, v, 0.0, sc.dt, dx, scheme="muscl")
    dt_ok = float(str(info.value).rsplit("dt <= ", 1)[1].split(" s")[0])
    assert 0.5 * sc.dt < dt_ok < sc.dt
    arz_fv_step(a, rho, y, v, 0.0, 0.99 * dt_ok, dx, scheme="muscl")
    with pytest.raises(CFLError, match="> 1 "):
        arz_fv_step(a, rho, y, v, 0.0, 2 * sc.dt, dx, scheme="rusanov")


def _orders(errors: list[float]) -> np.ndarray:
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


@pytest.mark.parametrize("scheme", ARZ_SCHEMES)
def test_order_on_an_exact_contact(scheme: str) -> None:
    """A smooth density bump carried at v = v* (w = v* + p(rho), the linearly degenerate
    field): L1 error against the exact cell averages at t = 20 s, N = 50 ... 400."""
    a = _no_source()
    T = 20.0

    def bump(x):
        s = np.clip((x - 100.0) / 200.0, 0.0, 1.0)
        return a.rho_star * (1 + 0.1 * np.sin(np.pi * s) ** 4)

    errors, v_err = [], []
    for N in (50, 100, 200, 400):
        rho, _, v = _run(a, _initial(a, bump, lambda x: a.v_star + 0 * x, N), scheme, T,
                         CFL[scheme], 23.0)
        exact = _cell_averages(lambda x: bump(x - a.v_star * T), N, a.length)
        errors.append(np.abs(rho - exact).mean() / a.rho_star)
        v_err.append(np.abs(v - a.v_star).mean() / a.v_star)  # exact: v = v* everywhere
    orders, v_orders = _orders(errors), _orders(v_err)
    if ARZ_SCHEME_ORDERS[scheme] == 2:
        assert orders.min() >= 1.8 and v_orders.min() >= 1.8, (errors, orders, v_err)
        assert errors[-1] < 1e-4
    else:
        # first order, still short of its asymptote at these grids (0.5-0.7)
        assert 0.3 < orders.min() and orders.max() < 1.1, (errors, orders)
        assert 0.0 < v_orders.min() and v_orders.max() < 1.1, (v_err, v_orders)


@pytest.mark.parametrize("scheme", ARZ_SCHEMES)
def test_self_convergence_with_source(scheme: str) -> None:
    """Both families and the relaxation source (tau = 60 s): smooth data that meet the boundary
    conditions to third order (a sin^4 bump of 10 % in rho, -1 % in v), run to t = 20 s, so
    the waves leave through both ends. L1 differences of successive grids (50 ... 400 cells,
    the finer restricted to the coarser)."""
    a = paper_arz()
    L = a.length

    def shape(x):
        return np.sin(np.pi * x / L) ** 4

    sol = [_run(a, _initial(a, lambda x: a.rho_star * (1 + 0.1 * shape(x)),
                            lambda x: a.v_star * (1 - 0.01 * shape(x)), N),
                scheme, 20.0, CFL[scheme], 24.0)[0] for N in (50, 100, 200, 400)]
    diffs = [np.abs(c - f.reshape(-1, 2).mean(axis=1)).mean() / a.rho_star
             for c, f in zip(sol[:-1], sol[1:], strict=True)]
    orders = _orders(diffs)
    if ARZ_SCHEME_ORDERS[scheme] == 2:
        assert orders.min() >= 1.8, (diffs, orders)
    else:
        assert orders.max() < 1.1, (diffs, orders)


# Riemann data (rho veh/m, v m/s) that meet both boundary conditions (rho v = q* = 1.2 veh/s on
# the left, v = v* = 10 m/s on the right), so the exact solution has no boundary waves until
# the Riemann waves arrive (after 10 s at the fastest); rho is monotone through L, M, R.
RIEMANN = {
    "1-shock": ((0.08, 15.0), (0.10, 10.0)),
    "1-shock + contact": ((0.08, 15.0), (0.14, 10.0)),
    "1-shock + contact to near jam": ((0.08, 15.0), (0.158, 10.0)),
    "rarefaction + contact to near vacuum": ((0.15, 8.0), (0.005, 10.0)),
}


def _middle(a: ARZ, left: tuple[float, float], right: tuple[float, float]) -> float:
    """Density of the middle state: w of the left, v of the right (the ARZ Riemann solution)."""
    return float(a.rho_of_p(left[1] + a.p(left[0]) - right[1]))


@pytest.mark.parametrize("case", RIEMANN)
@pytest.mark.parametrize("scheme", ARZ_SCHEMES)
def test_riemann_problem(scheme: str, case: str) -> None:
    """At every step up to t = 8 s: 0 < rho < rho_max, v > 0 and no new extrema of w (the
    maximum principle of the module doc). On the pure shock also no new extrema of rho and a
    total variation of rho that never grows beyond round-off. The far cells keep L and R and
    the middle state (w of L, v of R) appears between the waves.

    Where a contact is present, every conservative ARZ scheme mixes two states of equal v in
    a cell and gets a larger v there (the artifact of Chalons and Goatin), which sends small
    1-waves off the contact: the variation of rho then grows by 3-4 % (MUSCL; 0 for the more
    diffusive Rusanov), and at the near-vacuum contact by 30 % (Rusanov) and 50 % (MUSCL);
    see docs/arz_schemes.md.
    """
    a = _no_source()
    left, right = RIEMANN[case]
    N, L = 200, a.length
    x = (np.arange(N) + 0.5) * L / N
    rho = np.where(x < 300.0, left[0], right[0])
    v = np.where(x < 300.0, left[1], right[1])
    y = rho * (v + a.p(rho))
    w_lo, w_hi = sorted(float(s[1] + a.p(s[0])) for s in (left, right))
    r_lo, r_hi = sorted((left[0], right[0]))
    tv = [np.abs(np.diff(rho)).sum()]
    pure_shock = case == "1-shock"

    def check(r, q, s):
        w = q / r
        assert 0 < r.min() and r.max() < a.rho_max and s.min() > 0
        assert w_lo - 1e-12 <= w.min() and w.max() <= w_hi + 1e-12
        if pure_shock:
            assert r_lo - 1e-14 <= r.min() and r.max() <= r_hi + 1e-14
            tv.append(np.abs(np.diff(r)).sum())
            assert tv[-1] <= tv[-2] + 1e-14

    speed = max(abs(s[1] - a.gamma * a.p(s[0])) for s in (left, right)) + 5.0
    rho, y, v = _run(a, (rho, y, v), scheme, 8.0, CFL[scheme], speed, each=check)
    assert rho[:3] == pytest.approx(left[0], rel=1e-4)
    assert rho[-3:] == pytest.approx(right[0], rel=1e-4)
    rho_m = _middle(a, left, right)
    i_mid = np.argmin(np.abs(rho - rho_m))
    assert abs(rho[i_mid] - rho_m) < 0.02 * abs(right[0] - left[0])
    assert v[i_mid] == pytest.approx(right[1], rel=0.02)


def test_muscl_is_sharper_on_the_shock() -> None:
    """The same 1-shock + contact after 8 s: MUSCL's L1 error against the exact solution is at
    most half of Rusanov's (both first order at discontinuities; MUSCL smears fewer cells)."""
    a = _no_source()
    left, right = RIEMANN["1-shock + contact"]
    N, L = 200, a.length
    x = (np.arange(N) + 0.5) * L / N
    rho_m = _middle(a, left, right)
    s1 = (rho_m * right[1] - left[0] * left[1]) / (rho_m - left[0])  # Rankine-Hugoniot
    T = 8.0
    exact = np.where(x < 300 + s1 * T, left[0], np.where(x < 300 + right[1] * T, rho_m, right[0]))
    err = {}
    for scheme in ARZ_SCHEMES:
        rho = np.where(x < 300.0, left[0], right[0])
        v = np.where(x < 300.0, left[1], right[1])
        rho, _, _ = _run(a, (rho, rho * (v + a.p(rho)), v), scheme, T, CFL[scheme], 25.0)
        err[scheme] = np.abs(rho - exact).mean()
    assert err["muscl"] < 0.5 * err["rusanov"], err


def test_reconstruction_keeps_the_means_and_the_ranges() -> None:
    """The two facts the positivity and maximum-principle argument needs, on random cells: the
    mean of a cell's two face values is its average, in rho and in y (the product-rule y; a
    plain rho^+- w^+- breaks it by drho dw), and the face values of rho and w lie between the
    neighbours' averages (inner cells) or keep rho >= rho/2 (the two boundary cells)."""
    a = _no_source()
    rng = np.random.default_rng(3)
    N = 300
    rho = rng.uniform(0.01, 0.15, N)
    y = rho * (rng.uniform(2.0, 25.0, N) + a.p(rho))
    (rho_L, y_L), (rho_R, y_R) = muscl_faces(a, np.stack([rho, y]), 0.0)
    rho_m, rho_p, y_m, y_p = rho_R[:-1], rho_L[1:], y_R[:-1], y_L[1:]
    assert 0.5 * (rho_m + rho_p) == pytest.approx(rho, rel=1e-14, abs=0)
    assert 0.5 * (y_m + y_p) == pytest.approx(y, rel=1e-14, abs=0)
    ends = [0, -1]
    assert np.all(rho_m[ends] >= 0.5 * rho[ends]) and np.all(rho_p[ends] >= 0.5 * rho[ends])
    w = y / rho
    for u, faces in ((rho, (rho_m, rho_p)), (w, (y_m / rho_m, y_p / rho_p))):
        lo = np.minimum(np.minimum(u[:-2], u[1:-1]), u[2:])
        hi = np.maximum(np.maximum(u[:-2], u[1:-1]), u[2:])
        for f in faces:
            assert np.all(f[1:-1] >= lo * (1 - 1e-14)) and np.all(f[1:-1] <= hi * (1 + 1e-14))


def test_w_maximum_principle_on_rough_data() -> None:
    """Random cells (rho in (0.01, 0.15) veh/m, v in (2, 25) m/s), one MUSCL step at CFL 1/2:
    rho stays positive and every new w of a cell lies within the range of the old w over the
    nine cells around it (two stages of a five-cell stencil), the discrete maximum principle
    that the (rho, w) reconstruction with the product-rule y is built to keep."""
    a = _no_source()
    rng = np.random.default_rng(7)
    N = 400
    dx = a.length / N
    for _ in range(20):
        rho = rng.uniform(0.01, 0.15, N)
        v = rng.uniform(2.0, 25.0, N)
        y = rho * (v + a.p(rho))
        w = y / rho
        speed = rusanov_flux(a, *muscl_faces(a, np.stack([rho, y]), 0.0).reshape(4, -1))[2]
        dt = 0.3 * dx / speed  # the second stage's faces may be faster still
        r1, y1, _ = arz_fv_step(a, rho, y, v, 0.0, dt, dx, scheme="muscl")
        w1 = y1 / r1
        assert r1.min() > 0
        win = np.lib.stride_tricks.sliding_window_view(w, 9)
        inner = slice(5, N - 5)  # the stencil of these cells avoids the boundary cells
        assert np.all(w1[inner] >= win.min(axis=1)[1:-1][:N - 10] - 1e-12)
        assert np.all(w1[inner] <= win.max(axis=1)[1:-1][:N - 10] + 1e-12)


def _decay_rate_theory(a: ARZ) -> float:
    """The real root of the open loop's characteristic equation (ERRATA item 10)."""
    lam, mu, tau, L = a.lam, a.mu, a.tau, a.length

    def char(s: float) -> float:
        beta = 1 / (tau * lam) + s * (1 / lam + 1 / mu)
        return abs(a.r0) / (mu * tau) * (1 - np.exp(-beta * L)) / beta - 1

    return brentq(char, -0.5, 0.5)


@pytest.mark.slow
def test_paper_arz_open_loop_both_schemes() -> None:
    """paper-arz, open loop: deviation at t = 30 s and its error against the same scheme's
    1600-cell run at 100 and 400 cells (issue 9: Rusanov 0.30 and 0.08 of the deviation), and
    the late decay rate against the characteristic root (-0.01111 1/s)."""
    sc = SCENARIOS["paper-arz"]()
    a, L = sc.arz, sc.arz.length

    def state(N):
        return _initial(a, lambda x: sc.rho0(x / L), lambda x: sc.v0(x / L), N)

    err = {}
    for scheme in ARZ_SCHEMES:
        fine = _run(a, state(1600), scheme, 30.0, CFL[scheme], 24.0)
        dev_fine = relative_deviation(a, fine[0], fine[2])
        for N in (100, 400):
            rho, _, v = _run(a, state(N), scheme, 30.0, CFL[scheme], 24.0)
            f = 1600 // N
            diff = relative_deviation(a, a.rho_star + rho - fine[0].reshape(-1, f).mean(1),
                                      a.v_star + v - fine[2].reshape(-1, f).mean(1))
            err[scheme, N] = diff / dev_fine
    assert 0.25 < err["rusanov", 100] < 0.35 and 0.06 < err["rusanov", 400] < 0.1, err
    assert err["muscl", 100] < 0.1 * err["rusanov", 100], err
    assert err["muscl", 400] < 0.1 * err["rusanov", 400], err

    s_theory = _decay_rate_theory(a)
    for scheme in ARZ_SCHEMES:
        dev = []
        _run(a, state(100), scheme, 600.0, CFL[scheme], 24.0,
             each=lambda r, q, s, d=dev: d.append(relative_deviation(a, r, s)))
        t = np.linspace(0, 600.0, len(dev) + 1)[1:]
        late = t >= 300
        rate = np.polyfit(t[late], np.log(np.array(dev)[late]), 1)[0]
        assert rate == pytest.approx(s_theory, rel=1e-3), scheme


def test_paper_arz_runs_the_default_scheme_inside_its_cfl_limit() -> None:
    """The scenario and the ARZ dataset use the default (MUSCL) scheme, at a dt whose CFL at the
    equilibrium is inside that scheme's limit (paper-arz at dt = 0.2 s would be refused)."""
    from hyperno import SCENARIOS
    from hyperno.discretize import ARZ_CFL_LIMITS, DEFAULT_ARZ_SCHEME
    from hyperno.learn import ArzSet

    sc = SCENARIOS["paper-arz"]()
    assert sc.fv_scheme == DEFAULT_ARZ_SCHEME == ArzSet().fv_scheme == "muscl"
    a = sc.arz
    speed = max(abs(a.v_star), abs(a.v_star - a.gamma * a.p(a.rho_star)))
    cfl = speed * sc.dt / (a.length / sc.N)
    assert cfl <= ARZ_CFL_LIMITS[sc.fv_scheme] < speed * 0.2 / (a.length / sc.N)


def _flux_by_hand(a: ARZ, q: np.ndarray) -> np.ndarray:
    """The ARZ flux ``(rho v, y v)`` of ``q = (rho, y)``, with ``v = y/rho - p(rho)``."""
    rho, y = q
    v = y / rho - a.p(rho)
    return np.array([rho * v, y * v])


@pytest.mark.parametrize("gamma", [0.5, 1.0, 2.0])
def test_rusanov_speed_is_the_spectral_radius_where_v_minus_gamma_p_dominates(gamma) -> None:
    """Dense, slow traffic (|v - gamma p(rho)| > |v|): the flux's speed is the spectral radius
    of the flux Jacobian, here from central differences of the flux written out by hand, and
    the Rusanov dissipation uses that speed."""
    a = ARZ(v_max=40.0, rho_max=veh_per_km(160.0), rho_star=veh_per_km(120.0), tau=1e18,
            gamma=gamma, length=600.0)
    rho = np.array([0.12, 0.14])
    v = np.array([1.0, 0.5])  # m/s, slow
    y = rho * (v + a.p(rho))
    radius = []
    for k in range(2):
        q = np.array([rho[k], y[k]])
        J = np.empty((2, 2))
        for j in range(2):
            h = np.zeros(2)
            h[j] = 1e-6 * abs(q[j])
            J[:, j] = (_flux_by_hand(a, q + h) - _flux_by_hand(a, q - h)) / (2 * h[j])
        radius.append(np.abs(np.linalg.eigvals(J)).max())
        assert abs(v[k] - gamma * a.p(rho[k])) > 2 * abs(v[k])  # the case this test is for
    F1, F2, speed = rusanov_flux(a, rho[:1], y[:1], rho[1:], y[1:])
    assert speed == pytest.approx(max(radius), rel=1e-6)
    fa, fb = _flux_by_hand(a, np.array([rho[0], y[0]])), _flux_by_hand(a, np.array([rho[1],
                                                                                     y[1]]))
    np.testing.assert_allclose(F1, 0.5 * (fa[0] + fb[0]) - 0.5 * max(radius) * (rho[1] - rho[0]),
                               rtol=1e-6)
    np.testing.assert_allclose(F2, 0.5 * (fa[1] + fb[1]) - 0.5 * max(radius) * (y[1] - y[0]),
                               rtol=1e-6)
