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
    from hyperno.verify._bounds import weighted_majorant_plant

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
    from hyperno.verify._bounds import _l2_weights, sensitivity_norms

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

    from hyperno._bounds_cli import add_subcommand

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
    """M upper (weighted majorant rate map) >= M of every sampled plant (same grid), for the
    eight constants it covers; with c1 = c2 = c4 = 0 known the corner plant attains it."""
    from hyperno.verify import sensitivity_upper
    from hyperno.verify._bounds import sensitivity_norms

    s = ParameterSet(**SMALL)
    up = sensitivity_upper(s, 12)
    assert np.isnan(up[3]) and np.isnan(up[8]) and np.all(np.isfinite(np.delete(up, [3, 8])))
    for z in s.sample(np.random.default_rng(4), 8):
        M = sensitivity_norms(s, z, 12)
        ok = np.isfinite(up)
        assert np.all(M[ok] <= up[ok] * (1 + 1e-9)), (M, up)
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
    from hyperno._cli import main

    out = tmp_path / "b.json"
    assert main(["bounds", "--scenario", "paper-arz", "--samples", "4", "--starts", "1",
                 "--no-sensitivities", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    eps = data["epsilon0"]
    assert data["Gamma_bar"]["lower"] < data["Gamma_bar"]["upper"]
    for lo, up in zip(eps["lower"], eps["upper"], strict=True):
        assert lo["converged"] and up["converged"] and lo["young_weight"] == up["young_weight"]
        assert up["log10_epsilon0"] < lo["log10_epsilon0"] < 0
    # a smaller Young weight trades larger theta_1, theta_2 for a larger epsilon_0
    logs = [e["log10_epsilon0"] for e in eps["lower"]]
    assert logs == sorted(logs)
    text = capsys.readouterr().out
    assert "epsilon_0 from the upper estimates (a certificate)" in text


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
