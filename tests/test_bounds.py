"""K-bar, L-bar, Gamma-bar over a compact parameter set (issue 11, section 1)."""

import json
import math

import numpy as np
import pytest

from hyperno import SCENARIOS, Plant2x2, inverse_kernels, paper_2x2_plant, solve_kernels
from hyperno.verify import (
    LowerSearchOptions,
    ParameterSet,
    ParameterSetError,
    arz_type_kernels,
    gronwall_kernel_bound,
    kernel_bounds,
    majorant_kernels,
    parameter_set,
)

SMALL = dict(lam=1.0, mu=1.5, c_bounds=(1.0, 0.8, 1.2, 0.7), r_bound=1.5,
             slope_bounds=(3.0, 3.0, 3.0, 2.0), degree=4, name="small")


def sup_k(sol) -> float:
    return float(max(np.nanmax(np.abs(sol.Ku)), np.nanmax(np.abs(sol.Km))))


@pytest.mark.parametrize("kw,fragment", [
    ({"c_bounds": (1.0, -1.0, 1.0, 1.0)}, "c_bounds[1] = -1.0"),
    ({"c_bounds": (1.0, 1.0, math.inf, 1.0)}, "c_bounds[2] = inf"),
    ({"r_bound": -2.0}, "r_bound = -2.0"),
    ({"slope_bounds": (1.0, 1.0, 1.0)}, "slope_bounds must have 4 values; got 3"),
    ({"slope_bounds": (1.0, 1.0, 1.0, math.nan)}, "slope_bounds[3] = nan"),
    ({"degree": -1}, "degree"),
    ({"mu": 0.0}, "mu"),
])
def test_bad_parameter_sets(kw: dict, fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        ParameterSet(**{**SMALL, **kw})
    assert fragment in str(info.value)


def test_presets_contain_their_plants_and_a_too_small_set_says_why() -> None:
    s = parameter_set("paper-2x2")
    opts = SCENARIOS["paper-2x2"]().adaptation  # the set is the projection box of the scenario
    assert s.c_bounds == tuple(opts.c_bounds) and s.r_bound == opts.r_bound
    assert s.violations(paper_2x2_plant()) == []
    arz = parameter_set("paper-arz")
    assert arz.active == (2,)
    tight = ParameterSet(**{**SMALL, "lam": 1.0, "mu": 1.0, "c_bounds": (3.0, 3.0, 1.5, 3.0),
                            "r_bound": 6.0, "slope_bounds": (21.0, 1.0, 21.0, 5.0)})
    with pytest.raises(ParameterSetError) as info:
        tight.check_contains(paper_2x2_plant())
    msg = str(info.value)
    assert "max |c3| = 2" in msg and "c4'" in msg and "Widen" in msg
    with pytest.raises(ParameterSetError, match="unknown scenario"):
        parameter_set("paper-3x3")


def test_samples_lie_in_the_set() -> None:
    s = ParameterSet(**SMALL)
    Z = s.sample(np.random.default_rng(1), 12)
    for z in Z:
        assert s.violations(s.plant(z)) == []


def test_upper_bounds_dominate_sampled_kernels() -> None:
    """No sampled kernel (40 plants of the set, N = 100) exceeds either upper estimate, and the
    majorant is sharper than the Gronwall bound."""
    s = ParameterSet(**SMALL)
    gu, gm = gronwall_kernel_bound(s)
    maj = majorant_kernels(s, 100, backend="numpy")
    mu_, mm_ = np.nanmax(maj.U), np.nanmax(maj.M)
    worst_u = worst_m = 0.0
    valid = ~np.isnan(maj.U)
    for z in s.sample(np.random.default_rng(2), 40):
        sol = solve_kernels(s.plant(z), 100, backend="numpy")
        worst_u = max(worst_u, float(np.nanmax(np.abs(sol.Ku))))
        worst_m = max(worst_m, float(np.nanmax(np.abs(sol.Km))))
        assert np.all((np.abs(sol.Ku) <= maj.U)[valid]) and np.all((np.abs(sol.Km) <= maj.M)[valid])
    assert worst_u <= mu_ <= gu and worst_m <= mm_ <= gm, (worst_u, mu_, gu, worst_m, mm_, gm)


def test_weighted_majorant_needs_no_smoothness() -> None:
    """Upper estimate 3 uses amplitudes only: plants whose c4 oscillates far faster than the
    slope bound allows (so outside the set) still stay below it."""
    from hyperno.verify._majorants import weighted_majorant_plant

    s = ParameterSet(**SMALL)
    b = solve_kernels(weighted_majorant_plant(s), 200, backend="numpy")
    w = np.exp(2 * 0.7 * b.x / 1.5)[:, None]
    rng = np.random.default_rng(5)
    for k in range(6):
        sg = rng.choice([-1.0, 1.0], size=4)
        plant = Plant2x2(lam=1.0, mu=1.5, c1=sg[0] * 1.0, c2=sg[1] * 0.8, c3=sg[2] * 1.2,
                         c4=lambda x, k=k: 0.7 * np.sign(np.sin((20 + 7 * k) * x)), r=sg[3] * 1.5)
        sol = solve_kernels(plant, 200, backend="numpy")
        assert np.nanmax(np.abs(sol.Ku)) <= np.nanmax(w * b.Ku)
        assert np.nanmax(np.abs(sol.Km)) <= np.nanmax(-w * b.Km)


def test_majorant_is_attained_when_c4_is_known_zero() -> None:
    """With c1 = c2 = c4 = 0 known, the majorant is the kernel of the corner plant c3 = -c-bar,
    r = -r-bar, whose closed form (verify._closed_form, b = 0) it matches; Gronwall is above."""
    s = ParameterSet(lam=1.3, mu=0.7, c_bounds=(0.0, 0.0, 2.0, 0.0), r_bound=1.5,
                     slope_bounds=(0.0, 0.0, 1.0, 0.0), degree=3)
    maj = majorant_kernels(s, 128, backend="numpy")
    x = maj.x
    assert len(set(round(v, 9) for v in maj.sups.values())) == 1  # c4-bar = 0: all agree
    X, XI = np.meshgrid(x, x, indexing="ij")
    Ku, Km = arz_type_kernels(X, XI, lam=1.3, mu=0.7, r=-1.5, C=-2.0, b=0.0)
    lower = XI <= X
    exact = max(np.abs(Ku[lower]).max(), np.abs(Km[lower]).max())
    # above the exact value by about the solver's error estimate that the majorant adds
    assert exact <= maj.sup <= exact * (1 + 1e-4)
    assert max(gronwall_kernel_bound(s)) >= exact


def test_closed_form_kernel_below_gronwall() -> None:
    """Independent: the closed-form ARZ-type kernel with |c3| <= c-bar stays below the bound."""
    for lam, mu, C, r in ((1.0, 1.0, -1.0, 0.9), (0.5, 1.0, 1.0, -0.9), (2.0, 1.0, -1.0, -0.9)):
        s = ParameterSet(lam=lam, mu=mu, c_bounds=(0.0, 0.0, 1.0, 0.0), r_bound=1.0,
                         slope_bounds=(0.0, 0.0, 1.0, 0.0))
        x = np.linspace(0, 1, 101)
        X, XI = np.meshgrid(x, x, indexing="ij")
        Ku, Km = arz_type_kernels(X, XI, lam=lam, mu=mu, r=r, C=C, b=0.7)
        lower = XI <= X
        gu, gm = gronwall_kernel_bound(s)
        assert np.abs(Ku[lower]).max() <= gu and np.abs(Km[lower]).max() <= gm


@pytest.fixture(scope="module")
def small_bounds():
    s = ParameterSet(**SMALL)
    opts = LowerSearchOptions(samples=12, starts=1, N_sample=24, N_nlp=16, N_check=64,
                              max_iter=60, backend="numpy")
    return s, kernel_bounds(s, opts)


def test_lower_kernel_bound_is_attained_by_an_actual_kernel(small_bounds) -> None:
    """The lower K-bar is reached by the maximizer's kernel, recomputed independently on a
    finer grid (N = 256, plain solver); lower <= upper; the report explains itself."""
    s, b = small_bounds
    plant = s.plant(b.maximizer)
    assert s.violations(plant) == []
    fine = solve_kernels(plant, 256, backend="numpy")
    assert sup_k(fine) >= b.K.lower * (1 - 1e-4)
    assert sup_k(fine) <= b.K.lower * (1 + 1e-2)
    assert b.K.lower <= b.K.upper and b.K.upper == min(b.K.uppers.values())
    assert b.K.gap == pytest.approx(b.K.upper / b.K.lower)
    assert b.L.lower <= b.L.upper and b.Gamma.lower == pytest.approx(1 + b.L.lower)
    assert "K_bar" in str(b) and "gap" in str(b.K)
    json.dumps(b.to_dict())  # serializable


def test_lower_inverse_bound_is_attained(small_bounds) -> None:
    s, b = small_bounds
    sol = solve_kernels(s.plant(b.maximizer), 256, backend="numpy")
    Lu, Lm = inverse_kernels(sol)
    L = float(max(np.nanmax(np.abs(Lu)), np.nanmax(np.abs(Lm))))
    assert L <= b.L.lower * (1 + 1e-2)  # the L maximizer may be another sample
    assert b.L.lower <= b.L.upper


def test_nlp_improves_on_samples_or_reports(small_bounds) -> None:
    """The lower estimate is at least the best sample's (recomputed); the IPOPT status is
    reported, and 'converged' reflects it."""
    s, b = small_bounds
    ok = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert b.nlp_status and b.K.converged == any(st in ok for st in b.nlp_status)
    best_sample = max(sup_k(solve_kernels(s.plant(z), 64, backend="numpy"))
                      for z in s.sample(np.random.default_rng(0), 12))
    assert b.K.lower >= best_sample * (1 - 1e-2)


def test_upper_bound_holds_for_a_plant_outside_the_chebyshev_subset() -> None:
    """The set is not only polynomials: a clipped steepest c4 ramp (Lipschitz, in the set)
    stays below the majorant too."""
    s = ParameterSet(**SMALL)
    plant = Plant2x2(lam=1.0, mu=1.5, c1=1.0, c2=-0.8, c3=-1.2,
                     c4=lambda x: np.clip(0.7 - 2.0 * x, -0.7, 0.7), r=-1.5)
    assert s.violations(plant) == []
    maj = majorant_kernels(s, 100, backend="numpy")
    sol = solve_kernels(plant, 100, backend="numpy")
    assert np.all((np.abs(sol.Ku) <= maj.U)[~np.isnan(maj.U)])
    assert np.all((np.abs(sol.Km) <= maj.M)[~np.isnan(maj.M)])


def test_sensitivity_norms_match_casadi_ad_and_finite_differences() -> None:
    """M_1..M_10 from the B2a rate solver equal the same norms of CasADi's Jacobian of the
    discrete scheme (round-off), and M_5, M_10 (r) equal central differences in r."""
    import casadi as ca

    from hyperno.discretize import GoursatScheme, build_kernel_functions
    from hyperno.verify._rate_bounds import _l2_weights, sensitivity_norms

    s = ParameterSet(**SMALL)
    z = s.sample(np.random.default_rng(3), 1)[0]
    N = 12
    M = sensitivity_norms(s, z, N)
    tri, _ = build_kernel_functions(GoursatScheme(s.lam, s.mu, N))
    x = np.arange(N + 1) / N
    c = s.coefficients(z, x)
    csym = [ca.MX.sym(f"c{j}", N + 1) for j in range(4)]
    rsym = ca.MX.sym("r")
    Ku, Km = tri(*csym, rsym)
    wx, wT = _l2_weights(N)
    # storage order: entry (k, i) of the output is K(x_i, xi_{i-k}); a column-major vec
    kk, ii = np.meshgrid(np.arange(N + 1), np.arange(N + 1), indexing="ij")
    valid = (kk <= ii).ravel(order="F")
    w = wT[ii.ravel(order="F"), (ii - kk).ravel(order="F").clip(0)][valid]
    args = [ca.DM(ci) for ci in c] + [float(z[-1])]
    for j in range(4):
        for K, slot in ((Ku, j), (Km, 5 + j)):
            J = np.array(ca.Function("J", [*csym, rsym], [ca.jacobian(ca.vec(K), csym[j])])(*args))
            A = J[valid] * np.sqrt(w)[:, None] / np.sqrt(wx)[None, :]
            assert np.linalg.norm(A, 2) == pytest.approx(M[slot], rel=1e-8)
    eps = 1e-6
    for K_name, slot in (("Ku", 4), ("Km", 9)):
        hi = solve_kernels(s.plant(np.r_[z[:-1], z[-1] + eps]), N, backend="numpy")
        lo = solve_kernels(s.plant(np.r_[z[:-1], z[-1] - eps]), N, backend="numpy")
        d = (getattr(hi, K_name) - getattr(lo, K_name)) / (2 * eps)
        low = np.tri(N + 1, dtype=bool)
        fd = np.sqrt(np.sum(wT[low] * d[low] ** 2))
        assert fd == pytest.approx(M[slot], rel=1e-6)


def _bounds_parser():
    import argparse

    from hyperno.cli.verify._bounds import add_subcommand

    p = argparse.ArgumentParser(prog="hyperno")
    add_subcommand(p.add_subparsers(dest="command", required=True))
    return p


def test_bounds_cli_registers_and_rejects_bad_input() -> None:
    p = _bounds_parser()
    with pytest.raises(SystemExit):
        p.parse_args(["bounds", "--scenario", "paper-3x3"])
    for bad in (["--samples", "0"], ["--starts", "-1"], ["--degree", "1.5"]):
        with pytest.raises(SystemExit):
            p.parse_args(["bounds", "--scenario", "paper-arz", *bad])


@pytest.mark.slow
def test_bounds_cli_paper_arz_writes_json(tmp_path, capsys) -> None:
    out = tmp_path / "b.json"
    args = _bounds_parser().parse_args(["bounds", "--scenario", "paper-arz", "--samples", "8",
                                        "--starts", "1", "--json", str(out)])
    assert args.func(args) == 0
    data = json.loads(out.read_text())
    assert data["set"] == "paper-arz" and len(data["M"]) == 10
    assert data["K_bar"]["lower"] <= data["K_bar"]["upper"]
    assert "K_bar" in capsys.readouterr().out


def test_sensitivity_upper_dominates_sampled_plants_and_is_attained_without_c4() -> None:
    """M upper (weighted majorant rate map; the c4 one by the majorant march) >= M of every
    sampled plant (same grid), all ten; with c1 = c2 = c4 = 0 known the corner plant attains
    it."""
    from hyperno.verify import sensitivity_upper
    from hyperno.verify._rate_bounds import sensitivity_norms

    s = ParameterSet(**SMALL)
    up = sensitivity_upper(s, 12)
    assert np.all(np.isfinite(up)) and np.all(up > 0)
    for z in s.sample(np.random.default_rng(4), 8):
        M = sensitivity_norms(s, z, 12)
        assert np.all(M <= up * (1 + 1e-9)), (M, up)
    arz_like = ParameterSet(lam=1.3, mu=0.7, c_bounds=(0.0, 0.0, 2.0, 0.0), r_bound=1.5,
                            slope_bounds=(0.0, 0.0, 1.0, 0.0), degree=3)
    corner = np.zeros(arz_like.n_vars)
    corner[0], corner[-1] = -2.0, -1.5  # c3 = -c3-bar, r = -r-bar
    M = sensitivity_norms(arz_like, corner, 12)
    up = sensitivity_upper(arz_like, 12)
    for k in (2, 4, 7, 9):  # c3 and r directions
        assert M[k] == pytest.approx(up[k], rel=1e-9)


def test_bounds_command_reports_epsilon0_from_both_estimates(tmp_path, capsys) -> None:
    """``hyperno bounds`` (through the main CLI) gives epsilon_0 from the lower and the upper
    estimates; epsilon_0 falls as Gamma-bar grows, so the certified value (upper estimates) can
    never exceed the optimistic one (lower estimates)."""
    from hyperno.cli import main

    out = tmp_path / "b.json"
    assert main(["bounds", "--scenario", "paper-arz", "--samples", "4", "--starts", "1",
                 "--no-sensitivities", "--no-progress", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    eps = data["epsilon0"]
    assert data["Gamma_bar"]["lower"] < data["Gamma_bar"]["upper"]
    for lo, up in zip(eps["lower"], eps["upper"], strict=True):
        assert lo["converged"] and up["converged"] and lo["young_weight"] == up["young_weight"]
        assert up["log10_epsilon0"] < lo["log10_epsilon0"] < 0
    # a smaller Young weight trades larger theta_1, theta_2 for a larger epsilon_0
    logs = [e["log10_epsilon0"] for e in eps["lower"]]
    assert logs == sorted(logs)
    captured = capsys.readouterr()
    assert "epsilon_0 from the upper estimates (a certificate)" in captured.out
    assert "K-bar samples" not in captured.err  # --no-progress: no bars


def test_bounds_runs_through_the_dataset_executor_with_the_same_numbers(small_bounds) -> None:
    """Sampling, IPOPT starts and M_j samples through run_tasks on a Dask LocalCluster (the
    CLI's --scheduler path, RunOptions(scheduler=ADDRESS)) give the numbers of the in-process
    run. (run_tasks on local processes is exercised by the dataset tests, which use it too.)"""
    distributed = pytest.importorskip("distributed")
    from hyperno.verify import RunOptions, sensitivity_bounds

    s, b = small_bounds
    opts = LowerSearchOptions(samples=12, starts=1, N_sample=24, N_nlp=16, N_check=64,
                              max_iter=60, backend="numpy")
    serial_M = [m.lower for m in sensitivity_bounds(s, b, opts, N=8, extra_samples=2)]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        run = RunOptions(scheduler=cluster.scheduler_address)
        d = kernel_bounds(s, opts, run=run)
        d_M = [m.lower for m in sensitivity_bounds(s, d, opts, N=8, extra_samples=2, run=run)]
    assert (d.K.lower, d.L.lower, d.nlp_status) == (b.K.lower, b.L.lower, b.nlp_status)
    assert np.array_equal(d.maximizer, b.maximizer) and d_M == serial_M
    with pytest.raises(ValueError, match="workers"):
        RunOptions(workers=0)


def _weighted_majorant_kernels(s, N):
    from hyperno.discretize import KernelSolver
    from hyperno.verify._majorants import weighted_majorant_plant

    P = weighted_majorant_plant(s)
    solver = KernelSolver(s.lam, s.mu, N, backend="numpy")
    return P, solver, P.sample(solver.x)


@pytest.mark.parametrize("direction", [0, 1, 3])
def test_majorant_march_agrees_with_the_rate_map_where_both_apply(direction: int) -> None:
    """The majorant march, given the sources the rate map forms itself (c1t, c2t, c4t of the
    weighted majorant plant, lam/mu = 2/3 so the K^u feet fall between nodes), reproduces the
    compiled scheme's rate kernels (Kut, -Kmt): the two second-order schemes differ by less
    than 1% and the difference falls at second order with the grid."""
    from hyperno.verify._rate_bounds import majorant_march

    s = ParameterSet(**SMALL)
    c1, c2, c3, c4 = s.c_bounds
    diffs = []
    for N in (20, 40, 80):
        P, solver, c = _weighted_majorant_kernels(s, N)
        x = solver.x
        f = 1.0 + 0.5 * np.sin(3.0 * x)
        ct = np.zeros((4, N + 1))
        ct[direction] = -f if direction == 1 else f
        Ku, Km, Kut, Kmt = (np.array(a) for a in solver.triangle(c, P.r, ct, 0.0))
        U, M = np.nan_to_num(Ku), np.nan_to_num(-Km)
        Su, Sm = np.zeros((1, N + 1, N + 1)), np.zeros((1, N + 1, N + 1))
        if direction == 0:
            Su[0] = f[None, :] * U
        elif direction == 1:
            Sm[0] = f[None, :] * U
        else:
            Su[0] = -f[:, None] * U
            Sm[0] = (f[None, :] - f[:, None]) * M
        V, W = majorant_march(s.lam, s.mu, (c1 - c4, c3, c2, 0.0), s.lam * s.r_bound / s.mu,
                              Su, Sm)
        scale = max(np.nanmax(np.abs(Kut)), np.nanmax(np.abs(Kmt)))
        d = max(np.nanmax(np.abs(V[0] - Kut)), np.nanmax(np.abs(W[0] + Kmt))) / scale
        diffs.append(d)
    assert diffs[-1] < 1e-2, diffs
    assert diffs[0] / diffs[1] > 3.0 and diffs[1] / diffs[2] > 3.0, diffs


def test_M4_M9_upper_dominates_finite_differences_of_a_random_plant() -> None:
    """||K(c4 + e g) - K(c4 - e g)|| / (2 e ||g||) of random plants of the set and random
    directions g (central differences in c4, the L2 norms of sensitivity_norms) stays below
    the M_4 (Ku) and M_9 (Km) upper estimates, computed on the same grid."""
    from hyperno.verify import sensitivity_upper
    from hyperno.verify._rate_bounds import _l2_weights

    s = ParameterSet(**SMALL)
    N, eps = 12, 1e-6
    up = sensitivity_upper(s, N)
    wx, wT = _l2_weights(N)
    low = np.tri(N + 1, dtype=bool)
    x = np.arange(N + 1) / N
    rng = np.random.default_rng(11)
    ratios = []
    for z in s.sample(rng, 4):
        base = s.plant(z)
        a = rng.normal(size=4)
        g = np.polynomial.chebyshev.chebval(2 * x - 1, a)

        def c4(t, sign, base=base, a=a):
            return base.c4(t) + sign * eps * np.polynomial.chebyshev.chebval(
                2 * np.asarray(t) - 1, a)

        sols = [solve_kernels(Plant2x2(lam=s.lam, mu=s.mu, c1=base.c1, c2=base.c2, c3=base.c3,
                                       c4=lambda t, sg=sg: c4(t, sg), r=base.r), N,
                              backend="numpy") for sg in (1.0, -1.0)]
        g_norm = math.sqrt(np.sum(wx * g**2))
        for name, k in (("Ku", 3), ("Km", 8)):
            d = (getattr(sols[0], name) - getattr(sols[1], name)) / (2 * eps)
            fd = math.sqrt(np.sum(wT[low] * d[low] ** 2)) / g_norm
            assert fd <= up[k], (name, fd, up[k])
            ratios.append(fd / up[k])
    assert max(ratios) > 1e-3  # a real comparison, not a vacuous one


@pytest.mark.parametrize("name", ["paper-2x2", "paper-arz"])
def test_M4_M9_upper_dominates_the_sampled_lower_estimate_on_the_presets(name: str) -> None:
    from hyperno.verify import sensitivity_upper
    from hyperno.verify._rate_bounds import sensitivity_norms

    s = parameter_set(name, degree=4)
    up = sensitivity_upper(s, 24)  # the CLI's grid (N = 12 is too coarse for paper-2x2)
    for z in s.sample(np.random.default_rng(5), 2):
        M = sensitivity_norms(s, z, 24)
        assert M[3] <= up[3] and M[8] <= up[8], (M, up)
        assert M[3] > 0 and M[8] > 0


def test_inverse_kernels_solve_the_inverse_goursat_system() -> None:
    """The inverse-kernel system of verify/_bounds.py's docstring (the basis of the L-bar
    majorant), checked on the resolvent of a varying-coefficient plant: the residuals of both
    equations (central differences, trapezoid for the quadratic terms) fall at second order,
    and the diagonal and boundary conditions hold to round-off."""
    lam, mu = 1.0, 0.7
    plant = Plant2x2(lam=lam, mu=mu, c1=lambda s: 0.5 + np.sin(3 * np.asarray(s)),
                     c2=lambda s: 0.8 * np.cos(2 * np.asarray(s)),
                     c3=lambda s: -0.7 + np.asarray(s),
                     c4=lambda s: 0.6 * np.sin(5 * np.asarray(s)), r=1.3)
    res = []
    for N in (40, 80):
        sol = solve_kernels(plant, N, backend="numpy")
        Lu, Lm = inverse_kernels(sol)
        h = 1.0 / N
        c = plant.sample(sol.x)
        Ii, J = np.nonzero(np.tri(N + 1, k=-2, dtype=bool))
        keep = (Ii >= 1) & (Ii <= N - 1) & (J >= 1)
        Ii, J = Ii[keep], J[keep]

        def d(A, di, dj, Ii=Ii, J=J, h=h):
            return (A[Ii + di, J + dj] - A[Ii - di, J - dj]) / (2 * h)

        Qu, Qm = np.zeros(len(Ii)), np.zeros(len(Ii))
        for n, (a, b) in enumerate(zip(Ii, J, strict=True)):
            sgrid = np.arange(b, a + 1)
            Qu[n] = np.trapezoid(Lu[a, sgrid] * c[1, sgrid] * Lu[sgrid, b], dx=h)
            Qm[n] = np.trapezoid(Lu[a, sgrid] * c[1, sgrid] * Lm[sgrid, b], dx=h)
        ru = mu * d(Lu, 1, 0) - lam * d(Lu, 0, 1) - (c[0, J] - c[3, Ii]) * Lu[Ii, J] - Qu
        rm = (mu * (d(Lm, 1, 0) + d(Lm, 0, 1)) - (c[3, J] - c[3, Ii]) * Lm[Ii, J]
              - c[1, J] * Lu[Ii, J] - Qm)
        res.append((np.abs(ru).max(), np.abs(rm).max()))
        assert np.allclose(np.diag(Lu), -c[2] / (lam + mu), atol=1e-14)
        assert np.allclose(Lm[:, 0], lam * plant.r / mu * Lu[:, 0], atol=1e-14)
    for k in range(2):
        assert res[0][k] / res[1][k] > 3.0, res
    assert max(res[1]) < 1e-2 * max(np.nanmax(np.abs(Lu)), np.nanmax(np.abs(Lm)))


def test_inverse_majorant_dominates_sampled_inverse_kernels_pointwise() -> None:
    """|L^u| <= U and |L^m| <= M (plus the Richardson error) at every grid point for random
    plants of the set and for a clipped c4 ramp outside the Chebyshev subset."""
    from hyperno.verify._majorants import inverse_majorant

    s = ParameterSet(**SMALL)
    maj = inverse_majorant(s, 64, backend="numpy")
    assert 1.8 < maj.order < 2.5
    plants = [s.plant(z) for z in s.sample(np.random.default_rng(8), 10)]
    plants.append(Plant2x2(lam=1.0, mu=1.5, c1=-1.0, c2=0.8, c3=1.2,
                           c4=lambda x: np.clip(0.7 - 2.0 * x, -0.7, 0.7), r=1.5))
    low = np.tri(65, dtype=bool)
    worst = 0.0
    for plant in plants:
        assert s.violations(plant) == []
        Lu, Lm = inverse_kernels(solve_kernels(plant, 64, backend="numpy"))
        # the plant's own grid error (Richardson, as the majorant's): at the corners the
        # plant's L^u solves the majorant's equation, and the two discrete errors differ
        Lu2, Lm2 = inverse_kernels(solve_kernels(plant, 32, backend="numpy"))
        err = max(np.nanmax(np.abs(Lu[::2, ::2] - Lu2)), np.nanmax(np.abs(Lm[::2, ::2] - Lm2))) / 3
        assert np.all(np.abs(Lu[low]) <= maj.U[low] + maj.error + err)
        assert np.all(np.abs(Lm[low]) <= maj.M[low] + maj.error + err)
        worst = max(worst, np.abs(Lm[low]).max() / maj.sup, np.abs(Lu[low]).max() / maj.sup)
    assert worst > 0.1


def test_inverse_majorant_is_attained_in_closed_form_without_c1_c2_c4() -> None:
    """With c1 = c2 = c4 = 0 known, L^u = -c3(p)/(lam + mu) and L^m = (lam r/mu) L^u(x-xi, 0)
    exactly, so sup |L| over the set is c3-bar/(lam+mu) max(1, lam r-bar/mu), attained at the
    constant corner; the upper estimate equals it."""
    from hyperno.verify._majorants import inverse_majorant

    s = ParameterSet(lam=1.3, mu=0.7, c_bounds=(0.0, 0.0, 2.0, 0.0), r_bound=1.5,
                     slope_bounds=(0.0, 0.0, 1.0, 0.0), degree=3)
    exact = 2.0 / 2.0 * max(1.0, 1.3 * 1.5 / 0.7)
    corner = Plant2x2(lam=1.3, mu=0.7, c3=-2.0, r=-1.5)
    Lu, Lm = inverse_kernels(solve_kernels(corner, 128, backend="numpy"))
    # the discrete inverse kernels converge to it at second order (error 2e-3 at N = 128)
    assert max(np.nanmax(np.abs(Lu)), np.nanmax(np.abs(Lm))) == pytest.approx(exact, rel=2e-3)
    up = inverse_majorant(s, 128, backend="numpy").sup
    assert exact <= up <= exact * (1 + 2e-3)


@pytest.mark.parametrize("name", ["paper-2x2", "paper-arz"])
def test_inverse_majorant_is_finite_and_above_the_sampled_presets(name: str) -> None:
    """The L-bar upper estimate is finite on both presets (the resolvent of the majorant and
    Gronwall overflow on paper-2x2) and above sup |L| of grid-converged sampled plants."""
    from hyperno.verify._bounds import _converged_inverse_sup
    from hyperno.verify._majorants import inverse_majorant

    s = parameter_set(name, degree=4)
    up = inverse_majorant(s, 64, backend="numpy").sup
    assert math.isfinite(up)
    seen = [v for z in s.sample(np.random.default_rng(2), 6)
            if (v := _converged_inverse_sup(s.plant(z), 64, "numpy", rtol=0.05)) is not None]
    assert seen and max(seen) <= up


def test_a_set_where_the_nlp_fails_says_not_converged() -> None:
    """IPOPT stopped after one iteration: the K-bar report says "NLP NOT converged" (the lower
    value is then the best sample, still an attained kernel), never a silent number."""
    s = ParameterSet(**SMALL)
    opts = LowerSearchOptions(samples=4, starts=1, N_sample=16, N_nlp=8, N_check=32,
                              max_iter=1, backend="numpy")
    b = kernel_bounds(s, opts)
    assert not b.K.converged and b.nlp_status == ("Maximum_Iterations_Exceeded",)
    assert "NLP NOT converged" in str(b.K) and b.K.to_dict()["converged"] is False
    assert 0 < b.K.lower <= b.K.upper


def test_majorant_march_and_inverse_majorant_reject_bad_input() -> None:
    from hyperno.verify._majorants import inverse_majorant
    from hyperno.verify._rate_bounds import majorant_march

    S = np.zeros((1, 5, 5))
    with pytest.raises(ValueError, match=r"S_u and S_m must have one shape \(B, N\+1, N\+1\)"):
        majorant_march(1.0, 1.0, (0.0, 0.0, 0.0, 0.0), 0.0, S, np.zeros((1, 5, 4)))
    bad = S.copy()
    bad[0, 3, 1] = math.nan
    with pytest.raises(ValueError, match="must be finite"):
        majorant_march(1.0, 1.0, (0.0, 0.0, 0.0, 0.0), 0.0, bad, S)
    with pytest.raises(ParameterSetError, match="N = 30 must be divisible by 4"):
        inverse_majorant(ParameterSet(**SMALL), 30)


def _true_L_sup(s: ParameterSet, zs) -> float:
    """sup |L| over the plants ``zs`` of ``s``, from their inverse kernels at N = 128."""
    top = 0.0
    for z in zs:
        Lu, Lm = inverse_kernels(solve_kernels(s.plant(z), 128, backend="numpy"))
        top = max(top, float(np.nanmax(np.abs(Lu))), float(np.nanmax(np.abs(Lm))))
    return top


def test_each_L_upper_estimate_is_its_formula_and_above_the_truth(small_bounds) -> None:
    """Each upper estimate of L-bar on its own, not only their minimum (issue 17: the Gronwall
    entry without its factor exp(K-bar_m) went unnoticed, another one always being smaller)."""
    from hyperno.verify._bounds import _majorant_resolvent
    from hyperno.verify._majorants import inverse_majorant

    s, b = small_bounds
    gu, gm = gronwall_kernel_bound(s)
    up = b.L.uppers
    # Gronwall: |L| <= K-bar exp(K-bar_m), both from the Gronwall bound of the kernels
    assert up["Gronwall"] == pytest.approx(max(gu, gm) * math.exp(gm), rel=1e-12)
    assert up["Gronwall"] == pytest.approx(b.K.uppers["Gronwall"] * math.exp(gm), rel=1e-12)
    Mu, Mm = _majorant_resolvent(majorant_kernels(s, 64, "numpy"), s)
    assert up["majorant resolvent"] == pytest.approx(max(np.nanmax(Mu), np.nanmax(Mm)))
    assert up["inverse-kernel majorant"] == pytest.approx(inverse_majorant(s, 64, "numpy").sup)
    truth = _true_L_sup(s, [b.maximizer, *s.sample(np.random.default_rng(2), 6)])
    assert truth > 0.5 * b.L.lower
    for name, value in up.items():
        assert value >= truth, (name, value, truth)
    assert b.L.upper == min(up.values()) and b.Gamma.upper == pytest.approx(1 + b.L.upper)


def test_the_gronwall_L_bound_where_it_is_the_only_one(monkeypatch) -> None:
    """With the two majorant estimates unavailable (as when they are not grid-converged), the
    upper L-bar is the Gronwall bound: its formula, and above the true sup |L| of the set."""
    from hyperno.verify import _bounds

    def unavailable(*args, **kwargs):
        raise RuntimeError("not grid-converged (planted by the test)")

    monkeypatch.setattr(_bounds, "inverse_majorant", unavailable)
    monkeypatch.setattr(_bounds, "_majorant_resolvent", lambda maj, pset: (None, None))
    s = ParameterSet(**SMALL)
    b = kernel_bounds(s, LowerSearchOptions(samples=8, starts=1, N_sample=24, N_nlp=16,
                                            N_check=64, max_iter=40, backend="numpy"))
    gu, gm = gronwall_kernel_bound(s)
    assert b.L.upper_method == "Gronwall"
    assert b.L.upper == pytest.approx(max(gu, gm) * math.exp(gm), rel=1e-12)
    assert math.isinf(b.L.uppers["majorant resolvent"])
    assert b.L.upper >= _true_L_sup(s, [b.maximizer, *s.sample(np.random.default_rng(3), 6)])
