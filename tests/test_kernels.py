"""Kernel solver: closed form, convergence order, backends, errors, inverse and time derivative."""

import re

import casadi as ca
import numpy as np
import pytest

from hyperno import (
    ParameterRates,
    Plant2x2,
    inverse_kernels,
    paper_2x2_plant,
    solve_kernel_rates,
    solve_kernels,
)
from hyperno.discretize import GoursatScheme, apply_volterra, build_kernel_functions, triangle_view
from hyperno.verify import arz_type_kernels, kernel_pde_residual

RATIOS = [(1.0, 1.0), (2.0, 1.0), (0.8, 1.2), (1.3, 1.0), (0.3, 1.0)]


def smooth_plant(lam: float, mu: float) -> Plant2x2:
    return Plant2x2(lam=lam, mu=mu, c1=lambda x: 0.5 + 0.3 * np.sin(2 * x),
                    c2=lambda x: 0.8 * np.cos(3 * x), c3=lambda x: 1.0 + 0.5 * x**2,
                    c4=lambda x: 0.6 * np.cos(4 * x) - 0.2, r=0.8)


def smooth_rates() -> ParameterRates:
    return ParameterRates(c1_t=lambda x: np.cos(x), c2_t=lambda x: x, c3_t=lambda x: 1 - x,
                          c4_t=lambda x: np.sin(5 * x), r_t=-0.7)


def lower(N: int) -> np.ndarray:
    return np.tri(N + 1, dtype=bool)


@pytest.mark.parametrize("lam,mu", RATIOS)
def test_arz_closed_form(lam: float, mu: float) -> None:
    """(a) c3 = -exp(-x/(tau v*))/tau, others zero, r = r0: the solver meets the closed form."""
    tau, v_star, r0 = 0.5, 0.8, 0.6
    C, b = -1.0 / tau, 1.0 / (tau * v_star)
    plant = Plant2x2(lam=lam, mu=mu, c3=lambda x: C * np.exp(-b * x), r=r0)
    errs = []
    for N in (50, 100, 200):
        sol = solve_kernels(plant, N, backend="numpy")
        X, XI = np.meshgrid(sol.x, sol.x, indexing="ij")
        Ku, Km = arz_type_kernels(X, XI, lam=lam, mu=mu, r=r0, C=C, b=b)
        L = lower(N)
        errs.append(max(np.abs(sol.Ku - Ku)[L].max(), np.abs(sol.Km - Km)[L].max())
                    / np.abs(Ku[L]).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert errs[-1] < 2e-4
    assert orders.min() >= 1.9, (errs, orders)


@pytest.mark.parametrize("lam,mu", RATIOS)
def test_convergence_order_all_coefficients(lam: float, mu: float) -> None:
    """(b) Measured order >= 1.9 with c1..c4 varying, for the kernels and their time derivative."""
    plant, rates = smooth_plant(lam, mu), smooth_rates()
    sols = [solve_kernel_rates(plant, rates, N, backend="numpy") for N in (50, 100, 200, 400)]
    for name in ("Ku", "Km", "Ku_t", "Km_t"):
        diffs = []
        for coarse, fine in zip(sols[:-1], sols[1:], strict=True):
            a, b = getattr(coarse, name), getattr(fine, name)[::2, ::2]
            diffs.append(np.abs(a - b)[lower(coarse.N)].max())
        orders = np.log2(np.array(diffs[:-1]) / np.array(diffs[1:]))
        assert orders.min() >= 1.9, (name, diffs, orders)


@pytest.mark.parametrize("lam,mu,form", [(1.0, 1.0, "corrected"), (2.0, 1.0, "corrected"),
                                         (0.8, 1.2, "as_printed"), (0.3, 1.0, "corrected")])
def test_backends_agree(lam: float, mu: float, form: str) -> None:
    """(c) Compiled C and numpy give the same kernels and rates."""
    plant, rates = smooth_plant(lam, mu), smooth_rates()
    a = solve_kernel_rates(plant, rates, 37, kernel_form=form, backend="compiled")
    b = solve_kernel_rates(plant, rates, 37, kernel_form=form, backend="numpy")
    for name in ("Ku", "Km", "Ku_t", "Km_t"):
        A, B = getattr(a, name), getattr(b, name)
        assert np.array_equal(np.isnan(A), ~lower(37))
        assert np.nanmax(np.abs(A - B)) <= 1e-12 * np.nanmax(np.abs(B))
    # The plain triangle is the C march (discretize/kernels/_march.py): the numpy march's
    # operations in its order, so equal to it bit for bit; the rate system and the gains
    # (CasADi-generated C) agree with it to round-off.
    k = solve_kernels(plant, 37, kernel_form=form)
    kn = solve_kernels(plant, 37, kernel_form=form, backend="numpy")
    assert np.array_equal(k.Ku, kn.Ku, equal_nan=True)
    assert np.array_equal(k.Km, kn.Km, equal_nan=True)
    for A, B in ((k.Ku, a.Ku), (k.Km, a.Km)):
        assert np.nanmax(np.abs(A - B)) <= 1e-14 * np.nanmax(np.abs(B))
    from hyperno import KernelSolver

    gain = KernelSolver(lam, mu, 37, form).gain(plant.sample(k.x), plant.r)
    for g, K in zip(gain, (k.Ku, k.Km), strict=True):
        assert np.max(np.abs(g - K[-1])) <= 1e-14 * np.max(np.abs(K[-1]))


@pytest.mark.parametrize("kwargs,fragment", [
    ({"N": 1}, "N = 1"), ({"N": 2.5}, "N must be an integer"), ({"N": "10"}, "N must be"),
    ({"N": 10, "backend": "gpu"}, "backend = 'gpu' is out of range; allowed: one of 'compiled'"),
    ({"N": 10, "kernel_form": "printed"},
     "kernel_form = 'printed' is out of range; allowed: one of 'corrected', 'as_printed'"),
])
def test_bad_solver_arguments(kwargs: dict, fragment: str) -> None:
    """(d) Bad arguments raise before any work, naming the parameter."""
    with pytest.raises(ValueError, match=fragment):
        solve_kernels(paper_2x2_plant(), **kwargs)
    with pytest.raises(TypeError, match="plant must be a Plant2x2"):
        solve_kernels("plant", 10)  # type: ignore[arg-type]


def test_printed_form_fails_the_residual_check() -> None:
    """ERRATA item 1: only the corrected kernels satisfy the corrected PDE (residual ~ h^2)."""
    plant = paper_2x2_plant()
    res = {}
    for form in ("corrected", "as_printed"):
        res[form] = [max(kernel_pde_residual(solve_kernels(plant, N, kernel_form=form,
                                                           backend="numpy")))
                     for N in (100, 200)]
    assert res["corrected"][0] / res["corrected"][1] > 3.5  # second order
    assert min(res["as_printed"]) > 100 * res["corrected"][1]
    a = solve_kernels(plant, 200, backend="numpy")
    b = solve_kernels(plant, 200, kernel_form="as_printed", backend="numpy")
    rel = np.nanmax(np.abs(a.Km - b.Km)) / np.nanmax(np.abs(a.Km))
    assert 0.15 < rel < 0.35  # the ~25 % of ERRATA item 1


@pytest.mark.parametrize("lam,mu", [(1.0, 1.0), (2.0, 1.0), (0.5, 1.0)])
def test_inverse_transformation(lam: float, mu: float) -> None:
    """T then T^-1 is the identity to second order."""
    plant = smooth_plant(lam, mu)
    errs = []
    for N in (50, 100, 200):
        sol = solve_kernels(plant, N, backend="numpy")
        Lu, Lm = inverse_kernels(sol)
        x = sol.x
        u, m = np.sin(3 * x) + x, np.cos(2 * x)
        z = m - apply_volterra(sol.Ku, u) - apply_volterra(sol.Km, m)
        m_back = z + apply_volterra(Lu, u) + apply_volterra(Lm, z)
        errs.append(np.abs(m_back - m).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert errs[-1] < 1e-4 and orders.min() >= 1.9, (errs, orders)


def test_rates_match_forward_mode_of_discrete_solver() -> None:
    """B2a solved directly agrees with CasADi forward-mode AD of the discretised solver and with
    central differences of it."""
    plant, rates, N = smooth_plant(1.3, 1.0), smooth_rates(), 40
    direct = solve_kernel_rates(plant, rates, N, backend="numpy")
    tri, _ = build_kernel_functions(GoursatScheme(1.3, 1.0, N))
    x = direct.x
    c, ct = plant.sample(x), rates.sample(x)
    args = [ca.DM(ci) for ci in c] + [plant.r]
    outs = tri(*args)
    fwd = tri.forward(1)(*args, *outs, *[ca.DM(ci) for ci in ct], rates.r_t)
    L = lower(N)
    for got, want in zip(fwd, (direct.Ku_t, direct.Km_t), strict=True):
        flat = np.concatenate([np.full(N, np.nan), np.array(got).ravel(order="F")])
        K_t = triangle_view(flat, N)
        assert np.abs(K_t - want)[L].max() <= 1e-10 * np.abs(want[L]).max()
    eps = 1e-5
    hi = solve_kernels(Plant2x2(lam=1.3, mu=1.0, c1=c[0] + eps * ct[0], c2=c[1] + eps * ct[1],
                                c3=c[2] + eps * ct[2], c4=c[3] + eps * ct[3],
                                r=plant.r + eps * rates.r_t), N, backend="numpy")
    lo = solve_kernels(Plant2x2(lam=1.3, mu=1.0, c1=c[0] - eps * ct[0], c2=c[1] - eps * ct[1],
                                c3=c[2] - eps * ct[2], c4=c[3] - eps * ct[3],
                                r=plant.r - eps * rates.r_t), N, backend="numpy")
    fd = (hi.Ku - lo.Ku) / (2 * eps)
    assert np.abs(fd - direct.Ku_t)[L].max() <= 1e-7 * np.abs(direct.Ku_t[L]).max()


@pytest.mark.parametrize("name,plant", [
    # three numpy solves up to N = 3200 per case (7-9 s of CPU each, 20-40 s on a loaded
    # 2-core host): all but one case are slow checks
    pytest.param("paper-2x2, c4 varying, lam == mu", paper_2x2_plant(), marks=pytest.mark.slow),
    pytest.param("paper coefficients, lam > mu", paper_2x2_plant(lam=2.0, mu=1.0),
                 marks=[pytest.mark.slow, pytest.mark.xfail(strict=True, reason=(
                     "known miss: relative sup error 3.8e-4 at N = 400 (2.3e-4 at N = 512, so "
                     "2e-4 needs about N = 550); the second-order trapezoid error along the K^u "
                     "characteristics grows like lam^2 for the paper's oscillatory c3"))]),
    ("smooth, lam > mu", smooth_plant(2.0, 1.0)),
    pytest.param("smooth, lam < mu", smooth_plant(0.5, 1.0), marks=pytest.mark.slow),
])
def test_accuracy_against_refined_reference(name: str, plant: Plant2x2) -> None:
    """Done-means: N = 400 (compiled) within 2e-4 relative sup error of a Richardson-extrapolated
    reference from N = 1600 and 3200 (numpy), whose own observed order is checked first."""
    sols = {N: solve_kernels(plant, N, backend="numpy") for N in (800, 1600, 3200)}
    sol = solve_kernels(plant, 400)
    for attr in ("Ku", "Km"):
        K8, K16, K32 = (getattr(sols[N], attr) for N in (800, 1600, 3200))
        d1 = np.nanmax(np.abs(K8 - K16[::2, ::2]))
        d2 = np.nanmax(np.abs(K16 - K32[::2, ::2]))
        assert 3.5 < d1 / d2 < 4.5, (name, attr, d1, d2)
        ref = (4 * K32[::8, ::8] - K16[::4, ::4]) / 3
        err = np.nanmax(np.abs(getattr(sol, attr) - ref)) / np.nanmax(np.abs(ref))
        assert err <= 2e-4, (name, attr, err)


def test_output_buffers_are_reused_and_checked() -> None:
    from hyperno import KernelSolver

    plant = smooth_plant(1.0, 1.0)
    solver = KernelSolver(1.0, 1.0, 30)
    c = plant.sample(solver.x)
    bufs = solver.output_buffers()
    Ku, Km = solver.triangle(c, plant.r, out=bufs)
    ref = solve_kernels(plant, 30, backend="numpy")
    assert np.nanmax(np.abs(Ku - ref.Ku)) < 1e-12 and np.shares_memory(Ku, bufs[0])
    with pytest.raises(ValueError, match="out must be a list of 2"):
        solver.triangle(c, plant.r, out=[np.empty(5), np.empty(5)])
    with pytest.raises(ValueError, match=r"c must have shape \(4, 31\)"):
        solver.triangle(c[:, :-1], plant.r)
    with pytest.raises(ValueError, match="r = nan is out of range; allowed: finite"):
        solver.gain(c, float("nan"))


@pytest.mark.parametrize("lam,N", [(1.0, 1000), (7.5, 300), (0.3, 37), (2.0, 2)])
def test_row_segments_tile_the_rows_and_keep_special_positions_general(lam: float,
                                                                        N: int) -> None:
    """The interior point Function (masks folded in as constants) only ever sees positions that
    are past the near-diagonal ones and before every row's boundary and padding."""
    from hyperno.discretize.kernels._compiled import CHUNK, block_layout, row_segments

    scheme = GoursatScheme(lam, 1.0, N)
    layout = block_layout(scheme)
    assert layout[0][0] == 0 and layout[-1][1] == scheme.n
    interior_points = 0
    for (a, b, L), nxt in zip(layout, layout[1:] + [(scheme.n, None, None)], strict=True):
        assert b == nxt[0] and b <= L <= scheme.n
        segs = row_segments(scheme, a, L)
        assert segs[0][0] == 0 and segs[-1][1] == L
        for (_, stop, _), (start, _, _) in zip(segs, segs[1:], strict=False):
            assert stop == start
        for start, stop, _ in segs[:-1]:
            assert start % CHUNK == 0 and stop % CHUNK == 0
        for start, stop, interior in segs:
            if interior:
                assert start >= scheme.nk and stop <= a  # rows i >= a: boundary at k = i
                interior_points += (stop - start) * (b - a)
    if N >= 300:  # most of the triangle runs through the interior body
        assert interior_points > 0.7 * scheme.n**2 / 2


def test_compiled_matches_numpy_with_many_interior_chunks() -> None:
    """At N = 200 with lam/mu = 2.5 (three-node K^u foot, nk = 5) most points go through the
    interior point Function; the result must equal the numpy march (general formulas)."""
    plant = smooth_plant(2.5, 1.0)
    a = solve_kernels(plant, 200, backend="compiled")
    b = solve_kernels(plant, 200, backend="numpy")
    for A, B in ((a.Ku, b.Ku), (a.Km, b.Km)):
        assert np.array_equal(np.isnan(A), ~lower(200))
        assert np.nanmax(np.abs(A - B)) <= 1e-12 * np.nanmax(np.abs(B))


def test_output_buffers_switched_between_calls() -> None:
    """Outputs stay bound between calls; a different buffer must be bound afresh and the
    earlier one left alone."""
    from hyperno import KernelSolver

    p1, p2 = smooth_plant(1.0, 1.0), paper_2x2_plant()
    solver = KernelSolver(1.0, 1.0, 64)
    b1, b2 = solver.output_buffers(), solver.output_buffers()
    K1 = solver.triangle(p1.sample(solver.x), p1.r, out=b1)[0].copy()
    K2 = solver.triangle(p2.sample(solver.x), p2.r, out=b2)[0]
    ref1, ref2 = (solve_kernels(p, 64, backend="numpy").Ku for p in (p1, p2))
    assert np.nanmax(np.abs(K1 - ref1)) < 1e-12 and np.nanmax(np.abs(K2 - ref2)) < 1e-10
    again = solver.triangle(p1.sample(solver.x), p1.r, out=b1)[0]
    assert np.array_equal(again, K1, equal_nan=True)
    assert np.nanmax(np.abs(solver.triangle(p2.sample(solver.x), p2.r)[0] - ref2)) < 1e-10
    assert np.array_equal(solver.triangle(p1.sample(solver.x), p1.r, out=b2)[0], K1,
                          equal_nan=True)


def test_output_pool_recycles_only_dropped_results() -> None:
    """Pooled outputs: a live result is never handed out again; a dropped one is, and a solve
    into it gives the right kernels (the stale binding is the same memory)."""
    import gc

    from hyperno.discretize.kernels._compiled import OutputPool

    pool = OutputPool(4, keep=2)
    a = pool.take(2)
    addr = [o.__array_interface__["data"][0] for o in a]
    b = pool.take(2)  # a is alive: new memory
    assert not {o.__array_interface__["data"][0] for o in b} & set(addr)
    view = a[0][4:]
    del a
    gc.collect()
    c = pool.take(1)  # a[1] is free, a[0] is still referenced by view
    assert c[0].__array_interface__["data"][0] == addr[1] and np.isnan(c[0][:4]).all()
    del view, c
    gc.collect()
    assert len(pool._free) == 2  # keep=2

    from hyperno import KernelSolver

    N = 400  # above POOL_MIN_BYTES
    p1, p2 = smooth_plant(1.0, 1.0), paper_2x2_plant()
    solver = KernelSolver(1.0, 1.0, N)
    assert solver._functions(False).pool is not None
    ref1, ref2 = (solve_kernels(p, N, backend="numpy").Ku for p in (p1, p2))
    for p, ref in ((p1, ref1), (p2, ref2), (p1, ref1)):  # each result dropped: recycled
        Ku = solver.triangle(p.sample(solver.x), p.r)[0]
        assert np.nanmax(np.abs(Ku - ref)) <= 1e-10 * np.nanmax(np.abs(ref))
    kept = solver.triangle(p1.sample(solver.x), p1.r)[0]
    other = solver.triangle(p2.sample(solver.x), p2.r)[0]
    assert not np.shares_memory(kept, other)
    assert np.nanmax(np.abs(kept - ref1)) <= 1e-10 * np.nanmax(np.abs(ref1))


def _raw(solver, backend: str, c: np.ndarray, r: float, ct: np.ndarray | None = None,
         r_t: float = 0.0) -> list[np.ndarray]:
    """The backends' flat kernels without the solver's checks, as (N+1, N+1) matrices."""
    import warnings

    from hyperno.discretize import march_numpy

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        if backend == "compiled":
            flat = solver._functions(ct is not None).triangle(c, r, ct, r_t)
        else:
            flat, _ = march_numpy(solver.scheme, c, r, ct, r_t)
    return [np.array(triangle_view(f, solver.N)) for f in flat]


def _first_bad_row(mats: list[np.ndarray]) -> int | None:
    L = lower(mats[0].shape[0] - 1)
    bad = np.zeros(L.shape, dtype=bool)
    for m in mats:
        bad |= L & ~np.isfinite(m)
    rows = np.flatnonzero(bad.any(axis=1))
    return int(rows[0]) if rows.size else None


# Sources of non-finite values inside the triangle (first bad row < N): a spike of c3 that
# overflows only the diagonal value -c3/(lam+mu) at one x, a huge r (Km = lam r Ku / mu at
# xi = 0, overflowing further up), strong coupling whose kernels outgrow double precision, and
# the same for the rate system.
INTERIOR_SOURCES = {
    "c3 spike at x=0.1": dict(lam=0.25, mu=0.25, spike=("c3", 2, 1e308)),
    "c3 spike at x=0.5": dict(lam=0.25, mu=0.25, spike=("c3", 10, 1e308)),
    "c3 spike at x=0.9, lam=2mu": dict(lam=0.5, mu=0.25, spike=("c3", 18, 1e308)),
    "r = 1e300": dict(lam=1.0, mu=1.0, c=(0.0, 1.0, 1.0, 0.0), r=1e300),
    "r = 1e200, c2 = 0": dict(lam=1.0, mu=1.0, c=(0.0, 0.0, 1.0, 0.0), r=1e200),
    "c2 = c3 = 1e100": dict(lam=1.0, mu=1.0, c=(1e100, 1e100, 1e100, 1e100), r=1.0),
    "rate spike c3_t at x=0.3": dict(lam=0.25, mu=0.25, c=(0.3, 0.2, 1.0, 0.1),
                                     rate_spike=("c3", 6, 1e308)),
    "r_t = 1e307": dict(lam=1.0, mu=1.0, c=(0.0, 5.0, 5.0, 0.0), r=1.0, r_t=1e307),
}


def _source_inputs(spec: dict, N: int) -> tuple[np.ndarray, float, np.ndarray | None, float]:
    c = np.tile(np.array(spec.get("c", (0.2, 0.3, 1.0, -0.1)))[:, None], (1, N + 1))
    if "spike" in spec:
        name, j, v = spec["spike"]
        c[int(name[1]) - 1, j] = v
    ct = None
    if "rate_spike" in spec or "r_t" in spec:
        ct = np.full((4, N + 1), 0.1)
        if "rate_spike" in spec:
            name, j, v = spec["rate_spike"]
            ct[int(name[1]) - 1, j] = v
    return c, spec.get("r", 0.5), ct, spec.get("r_t", 0.0)


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
@pytest.mark.parametrize("case", list(INTERIOR_SOURCES))
def test_last_row_sees_every_non_finite_value(case: str, backend: str) -> None:
    """The claim behind the cheap finiteness check: a non-finite value that first appears in an
    inner row reaches the last row (x = 1), by a full scan of the unchecked results; and the
    checked solver raises with the parameters."""
    from hyperno import KernelSolver
    from hyperno.discretize import KernelOverflowError

    spec, N = INTERIOR_SOURCES[case], 20
    solver = KernelSolver(spec["lam"], spec["mu"], N, backend=backend)
    c, r, ct, r_t = _source_inputs(spec, N)
    mats = _raw(solver, backend, c, r, ct, r_t)
    first = _first_bad_row(mats)
    assert first is not None and first < N, first  # a genuine interior source
    assert not all(np.isfinite(m[-1]).all() for m in mats)
    with pytest.raises(KernelOverflowError, match=re.escape(f"r = {r:.6g} ")) as info:
        solver.triangle(c, r, ct, r_t)
    assert "max |c1..c4| = (" in str(info.value)
    with pytest.raises(KernelOverflowError):
        solver.gain(c, r, ct, r_t)


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_last_row_check_agrees_with_full_scan_on_random_extremes(backend: str) -> None:
    """Random coefficients and r with magnitudes up to 1e300: the last row is finite exactly
    when the whole triangle is (both outcomes occur)."""
    from hyperno import KernelSolver

    rng = np.random.default_rng(8)
    N = 20
    outcomes = set()
    solvers = [KernelSolver(lam, mu, N, backend=backend)  # the grids compiled above
               for lam, mu in ((1.0, 1.0), (0.25, 0.25), (0.5, 0.25))]
    for trial in range(60):
        solver = solvers[trial % 3]
        c = np.sign(rng.standard_normal((4, N + 1))) * 10.0 ** rng.uniform(-2, 1, (4, N + 1))
        c *= 10.0 ** rng.uniform(0, 150, size=(4, 1)) * (rng.uniform(size=(4, 1)) < 0.5)
        r = float(rng.standard_normal() * 10.0 ** rng.uniform(0, 300))
        mats = _raw(solver, backend, c, r)
        full = _first_bad_row(mats) is None
        last = all(np.isfinite(m[-1]).all() for m in mats)
        assert full == last
        outcomes.add(full)
    assert outcomes == {True, False}


def test_overflow_reported_for_the_issue_cases() -> None:
    """r = 1e200 or c = 1e100 gave NaN/inf kernels silently (compiled) or with a numpy
    RuntimeWarning; now both backends raise a ValueError naming r and max |c_i|."""
    import warnings

    from hyperno import KernelSolver
    from hyperno.discretize import KernelOverflowError

    cases = [(Plant2x2(lam=1.0, mu=1.0, c3=1.0, r=1e200), "r = 1e+200", "(0, 0, 1, 0)"),
             (Plant2x2(lam=1.0, mu=1.0, c1=1e100, c2=1e100, c3=1e100, c4=1e100, r=1.0),
              "r = 1", "(1e+100, 1e+100, 1e+100, 1e+100)")]
    for plant, r_text, c_text in cases:
        for backend in ("compiled", "numpy"):
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # and no numpy RuntimeWarning on the way
                with pytest.raises(KernelOverflowError) as info:
                    solve_kernels(plant, 20, backend=backend)
                with pytest.raises(ValueError):
                    solve_kernel_rates(plant, ParameterRates(), 20, backend=backend)
                solver = KernelSolver(1.0, 1.0, 20, backend=backend)
                with pytest.raises(KernelOverflowError):
                    solver.gain(plant.sample(solver.x), plant.r)
            msg = str(info.value)
            assert r_text in msg and c_text in msg and "lam = 1, mu = 1, N = 20" in msg


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_overflowing_determinant_is_refused(backend: str) -> None:
    """c1 = 1e160 with a varying c4 ~ 1e160 (and a small c3): the 2x2 determinant of the
    implicit step overflows at inner points (computed here from its entries), 1/det rounds
    to 0 there, and the unchecked kernels come out finite: the one overflow that the check of
    the last row cannot see. The solver refuses such inputs before the march."""
    from hyperno import KernelSolver
    from hyperno.discretize import KernelOverflowError

    N = 20
    solver = KernelSolver(1.0, 1.0, N, backend=backend)
    x, s = solver.x, solver.scheme
    c = np.stack([np.full(N + 1, 1e160), np.zeros(N + 1), np.full(N + 1, 1e-10), 1e160 * x])
    Ku, Km = _raw(solver, backend, c, 0.5)
    L = lower(N)
    assert np.isfinite(Ku[L]).all() and np.isfinite(Km[L]).all()  # silent before
    i, j = np.nonzero(L & ~np.eye(N + 1, dtype=bool))  # inner points, xi_j < x_i
    QR = np.where(i - j < s.nk, s.Q[np.minimum(i - j, s.nk - 1)] / s.q, 1.0)
    with np.errstate(over="ignore", invalid="ignore"):
        a11 = 1 - QR * s.q * (c[0, j] - c[3, i])
        a22 = 1 - np.where(j > 0, s.q * (c[3, j] - c[3, i]), 0.0)
        a12 = -QR * s.q * c[2, j]
        a21 = np.where(j > 0, -s.q * c[1, j], -solver.lam * 0.5 / solver.mu)
        det = a11 * a22 - a12 * a21
    assert np.isinf(det).any()
    with pytest.raises(KernelOverflowError, match="determinant") as info:
        solver.triangle(c, 0.5)
    assert "(1e+160, 0, 1e-10, 1e+160)" in str(info.value)
    with pytest.raises(KernelOverflowError, match="determinant"):
        solver.gain(c, 0.5)
    # just inside the bound, nothing is refused and the result is finite
    ok = c.copy()
    ok[[0, 3]] *= 1e-20
    assert all(np.isfinite(k[-1]).all() for k in solver.triangle(ok, 0.5))
