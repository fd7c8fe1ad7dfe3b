"""Richardson error estimate and extrapolation of the kernel solver (issue 11, section 3)."""

import numpy as np
import pytest

from hyperno import Plant2x2, paper_2x2_plant, solve_kernels
from hyperno.discretize import GridError, RichardsonKernelSolution, interpolate_correction
from hyperno.discretize.kernels._richardson import extrapolate_kernel, rows_by_k
from hyperno.verify import arz_type_kernels

TAU, V_STAR, R0 = 0.5, 0.8, 0.6
C, B = -1.0 / TAU, 1.0 / (TAU * V_STAR)


def arz_plant(lam: float, mu: float) -> Plant2x2:
    return Plant2x2(lam=lam, mu=mu, c3=lambda x: C * np.exp(-B * x), r=R0)


def exact(lam: float, mu: float, N: int) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(N + 1) / N
    X, XI = np.meshgrid(x, x, indexing="ij")
    Ku, Km = arz_type_kernels(X, XI, lam=lam, mu=mu, r=R0, C=C, b=B)
    above = XI > X
    Ku[above] = np.nan
    Km[above] = np.nan
    return Ku, Km


def sup(a: np.ndarray) -> float:
    return float(np.nanmax(np.abs(a)))


@pytest.mark.parametrize("lam,mu,low", [(1.0, 1.0, 3.5), (2.0, 1.0, 3.5), (0.8, 1.2, 2.8)])
def test_extrapolated_order_on_closed_form(lam: float, mu: float, low: float) -> None:
    """The extrapolated kernels on the full grid converge to the closed form at order >= 3.5
    for integer lam/mu (measured 3.8-3.95 at N = 64..256, lam = mu and lam = 2 mu: the class
    extrapolation removes the h^3 term) and >= 2.8 for lam/mu = 2/3 (measured 3.0-3.2: the
    interpolated foot adds a smooth h^3 term); the plain kernels converge at order 2, and the
    gain (>= 4x at N = 256) grows by >= 1.5x per doubling."""
    plant = arz_plant(lam, mu)
    errs, plain = [], []
    for N in (64, 128, 256):
        ext = solve_kernels(plant, N, backend="numpy", extrapolate=True)
        raw = solve_kernels(plant, N, backend="numpy")
        Ku, Km = exact(lam, mu, N)
        assert isinstance(ext, RichardsonKernelSolution) and ext.extrapolated
        assert np.array_equal(np.isnan(ext.Ku), np.isnan(Ku))
        errs.append(max(sup(ext.Ku - Ku), sup(ext.Km - Km)))
        plain.append(max(sup(raw.Ku - Ku), sup(raw.Km - Km)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    plain_orders = np.log2(np.array(plain[:-1]) / np.array(plain[1:]))
    assert orders.min() >= low, (errs, orders)
    assert plain_orders.max() < 2.2, plain_orders  # the plain scheme is second order
    gain = np.array(plain) / np.array(errs)
    assert gain[-1] >= 4 and (gain[1:] / gain[:-1]).min() >= 1.5, (plain, errs)


def test_interpolated_points_are_as_accurate_as_shared_points() -> None:
    """The full-grid result: the error at the interpolated (odd) points is at most twice the
    error at the points shared with the N/2 grid."""
    plant = arz_plant(1.0, 1.0)
    N = 128
    ext = solve_kernels(plant, N, backend="numpy", extrapolate=True)
    Ku, _ = exact(1.0, 1.0, N)
    err = np.abs(ext.Ku - Ku)
    shared = sup(err[::2, ::2])
    assert sup(err) <= 2 * shared, (sup(err), shared)


def test_extrapolated_self_convergence_on_varying_c4_plant() -> None:
    """paper-2x2 (c4 = cos(10.1 x), lam = mu = 1): successive differences of the extrapolated
    kernels shrink at order >= 3.5 (measured 3.64-3.86 here), those of the plain kernels at ~2."""
    plant = paper_2x2_plant()
    Ns = (100, 200, 400, 800)
    sols = {N: solve_kernels(plant, N, backend="numpy", extrapolate=True) for N in Ns}
    raws = {N: solve_kernels(plant, N, backend="numpy") for N in Ns}
    for name in ("Ku", "Km"):
        d = [sup(getattr(sols[a], name) - getattr(sols[b], name)[::2, ::2])
             for a, b in zip(Ns[:-1], Ns[1:], strict=True)]
        p = [sup(getattr(raws[a], name) - getattr(raws[b], name)[::2, ::2])
             for a, b in zip(Ns[:-1], Ns[1:], strict=True)]
        orders = np.log2(np.array(d[:-1]) / np.array(d[1:]))
        plain_orders = np.log2(np.array(p[:-1]) / np.array(p[1:]))
        assert orders.min() >= 3.5, (name, d, orders)
        assert abs(plain_orders[-1] - 2.0) < 0.2, (name, p, plain_orders)


@pytest.fixture(scope="module")
def paper_reference() -> dict:
    """Extrapolated paper-2x2 kernels at N = 3200 (numpy), checked against N = 1600."""
    plant = paper_2x2_plant()
    ref = solve_kernels(plant, 3200, backend="numpy", extrapolate=True)
    half = solve_kernels(plant, 1600, backend="numpy", extrapolate=True)
    out = {}
    for name in ("Ku", "Km"):
        R = getattr(ref, name)
        # The reference's own error (about a fifteenth of this difference at order 4;
        # measured 3.2e-9 / 1.9e-9 relative).
        assert sup(R[::2, ::2] - getattr(half, name)) <= 1e-7 * sup(R)
        out[name] = R
    return out


def _rel_errors(sol, ref: dict) -> dict:
    s = 3200 // sol.N
    return {nm: sup(getattr(sol, nm) - ref[nm][::s, ::s]) / sup(ref[nm]) for nm in ("Ku", "Km")}


def test_extrapolated_n400_against_fine_reference(paper_reference: dict) -> None:
    """N = 400 on paper-2x2 (numpy backend, same numbers as compiled): the issue's target,
    <= 1e-5 relative sup error over the whole grid, met: 7.1e-7 / 4.7e-7 measured for Ku / Km
    (plain 1.5e-4 / 1.8e-4; before the class extrapolation 1.3e-5 / 1.2e-5). Also >= 50x better
    than the plain kernels."""
    plant = paper_2x2_plant()
    plain = _rel_errors(solve_kernels(plant, 400, backend="numpy"), paper_reference)
    ext = _rel_errors(solve_kernels(plant, 400, backend="numpy", extrapolate=True),
                      paper_reference)
    for nm in ("Ku", "Km"):
        assert plain[nm] >= 50 * ext[nm], (nm, plain, ext)
        assert ext[nm] <= 1e-5, (nm, ext)


@pytest.mark.parametrize("lam,mu", [(1.0, 1.0), (2.0, 1.0)])
def test_error_estimate_matches_true_error(lam: float, mu: float) -> None:
    """The plain estimate is within 20% of the true sup error (closed form) and reports an
    observed order in [1.9, 2.6]; the estimate of the extrapolated kernels (order 4 assumed for
    integer lam/mu) is within a factor 3 of their true sup error over the grid."""
    plant = arz_plant(lam, mu)
    N = 128
    Ku, Km = exact(lam, mu, N)
    sol = solve_kernels(plant, N, backend="numpy", error_estimate=True)
    est = sol.error_estimate
    assert not sol.extrapolated and est is not None
    assert est.grids == (128, 64, 32) and est.order == 2
    assert 1.9 <= est.observed_order <= 2.6, est
    for nm, E, e in (("Ku", Ku, est.Ku), ("Km", Km, est.Km)):
        true = sup(getattr(sol, nm) - E)
        assert 0.8 <= e / true <= 1.25, (nm, e, true)
    # The pointwise field estimates K_N - K: subtracting it is the extrapolation.
    assert sup(sol.Ku - est.field_Ku - Ku) < 0.5 * sup(sol.Ku - Ku)  # 2.4-2.8x measured
    assert "grid points" in str(est)

    ext = solve_kernels(plant, N, backend="numpy", extrapolate=True, error_estimate=True)
    xe = ext.error_estimate
    assert ext.extrapolated and xe.order == 4 and xe.field_Ku is None
    for nm, E, e in (("Ku", Ku, xe.Ku), ("Km", Km, xe.Km)):
        true = sup(getattr(ext, nm) - E)
        assert 1 / 3 <= e / true <= 3, (nm, e, true)


def test_compiled_and_numpy_agree_when_extrapolating() -> None:
    plant = paper_2x2_plant()
    a = solve_kernels(plant, 16, extrapolate=True, error_estimate=True)
    b = solve_kernels(plant, 16, backend="numpy", extrapolate=True, error_estimate=True)
    for nm in ("Ku", "Km"):
        assert sup(getattr(a, nm) - getattr(b, nm)) <= 1e-11 * sup(getattr(b, nm))
    assert abs(a.error_estimate.Ku - b.error_estimate.Ku) <= 1e-9 * b.error_estimate.Ku


def test_interpolation_is_exact_for_bilinear_fields_and_keeps_the_triangle() -> None:
    N = 12
    xc = np.arange(N // 2 + 1) / (N // 2)
    X, XI = np.meshgrid(xc, xc, indexing="ij")
    f = lambda x, xi: 1.0 + 2.0 * x - 3.0 * xi + 0.5 * x * xi  # noqa: E731
    Cc = np.where(XI <= X, f(X, XI), np.nan)
    F = interpolate_correction(Cc, N)
    x = np.arange(N + 1) / N
    Xf, XIf = np.meshgrid(x, x, indexing="ij")
    lower = XIf <= Xf
    assert np.array_equal(np.isnan(F), ~lower)
    # bilinear interpolation reproduces x * xi except along the diagonal stencil
    expect = f(Xf, XIf)
    odd_diag = np.eye(N + 1, dtype=bool) & (np.arange(N + 1) % 2 == 1)[:, None]
    assert np.allclose(F[lower & ~odd_diag], expect[lower & ~odd_diag], atol=1e-14)
    with pytest.raises(ValueError, match="shape"):
        interpolate_correction(Cc, N + 2)


@pytest.mark.parametrize("N,kw,fragment", [
    (41, {"extrapolate": True}, "multiple of 2"),
    (2, {"error_estimate": True}, "multiple of 2"),
    (42, {"extrapolate": True, "error_estimate": True}, "multiple of 4"),
])
def test_bad_grid_for_richardson(N: int, kw: dict, fragment: str) -> None:
    with pytest.raises(GridError, match=fragment) as info:
        solve_kernels(paper_2x2_plant(), N, backend="numpy", **kw)
    assert f"N = {N}" in str(info.value)


def _synthetic(N: int, M: int, e: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """K = 1 + x - 2 xi and K plus an error a h^2 + e_{k mod M} h^3 (a linear, one e per class,
    k = i - j), NaN above the diagonal."""
    h = 1.0 / N
    x = np.arange(N + 1) * h
    X, XI = np.meshgrid(x, x, indexing="ij")
    k = np.subtract.outer(np.arange(N + 1), np.arange(N + 1)) % M
    K = np.where(XI <= X, 1.0 + X - 2.0 * XI, np.nan)
    return K, K + (0.3 + 2.0 * X + XI) * h**2 + np.asarray(e)[k] * h**3


@pytest.mark.parametrize("M", [2, 3, 4])
def test_class_extrapolation_removes_a_class_dependent_h3_term(M: int) -> None:
    """An error a h^2 + e_c h^3 whose h^3 part depends on the class k mod M (as the scheme's,
    for integer lam/mu) is removed exactly (a linear, e_c constant, e_0 = 0); the plain two-grid
    Richardson (M = 1) leaves an h^3 error."""
    N = 48
    e = (0.0,) + tuple(1.0 + c for c in range(1, M))
    exact_K, fine = _synthetic(N, M, e)
    half = _synthetic(N // 2, M, e)[1]
    got = extrapolate_kernel(fine, half, M)
    assert np.array_equal(np.isnan(got), np.isnan(exact_K))
    assert sup(got - exact_K) <= 1e-13, sup(got - exact_K)
    assert sup(extrapolate_kernel(fine, half, 1) - exact_K) >= 0.1 / N**3
    with pytest.raises(ValueError, match="K_half"):
        extrapolate_kernel(fine, half[:-1, :-1], M)


def test_rows_by_k_views_the_solver_storage() -> None:
    sol = solve_kernels(paper_2x2_plant(), 20, backend="numpy")
    by_k = rows_by_k(sol.Ku)
    copy = rows_by_k(np.array(sol.Ku))  # not a solver view: the gathered copy
    assert np.shares_memory(by_k, sol.Ku) and not np.shares_memory(copy, sol.Ku)
    i = np.arange(21)
    for k in (0, 3, 20):
        rows = i[i >= k]
        assert np.array_equal(by_k[rows, k], sol.Ku[rows, rows - k])
    assert np.array_equal(by_k, copy, equal_nan=True)


def test_two_class_fast_path_equals_the_general_one() -> None:
    from hyperno.discretize.kernels._richardson import class_errors

    sol, half = (solve_kernels(paper_2x2_plant(), N, backend="numpy") for N in (64, 32))
    D = rows_by_k(half.Km) - rows_by_k(sol.Km)[::2, ::2]
    fast, general = class_errors(D, 2), class_errors(D, 2, general=True)
    assert np.isfinite(fast[1][np.tril_indices(33)]).all()
    assert np.allclose(fast[1], general[1], rtol=0, atol=1e-15 * sup(D), equal_nan=True)
