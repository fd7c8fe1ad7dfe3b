"""The plain kernel triangle as one C march, extrapolate=True as one lockstep C pass, and the
extrapolated gains alone (issue 21)."""

import gc

import numpy as np
import pytest

from hyperno import KernelSolver, Plant2x2, paper_2x2_plant, solve_kernels
from hyperno.discretize import ExtrapolatedKernels, extrapolated_gains, march_numpy
from hyperno.discretize.kernels._goursat import flat_buffers
from hyperno.discretize.kernels._march import march_c
from hyperno.discretize.kernels._richardson import extrapolate_kernel
from hyperno.discretize.kernels._solver import triangle_view
from hyperno.verify import arz_type_kernels

TAU, V_STAR, R0 = 0.5, 0.8, 0.6
C, B = -1.0 / TAU, 1.0 / (TAU * V_STAR)


def lower(N: int) -> np.ndarray:
    return np.tri(N + 1, dtype=bool)


def smooth_plant(lam: float, mu: float) -> Plant2x2:
    return Plant2x2(lam=lam, mu=mu, c1=lambda x: 0.3 * np.cos(2 * x), c2=lambda x: -0.4 + x,
                    c3=lambda x: 0.5 * np.exp(-x), c4=lambda x: np.sin(3 * x), r=0.7)


def arz_plant(lam: float, mu: float) -> Plant2x2:
    return Plant2x2(lam=lam, mu=mu, c3=lambda x: C * np.exp(-B * x), r=R0)


@pytest.mark.parametrize("lam,mu,form", [(1.0, 1.0, "corrected"), (2.5, 1.0, "corrected"),
                                         (2.0, 1.0, "corrected"), (0.8, 1.2, "as_printed"),
                                         (0.3, 1.0, "corrected")])
@pytest.mark.parametrize("N", [2, 37, 64])
def test_c_march_is_the_numpy_march_bit_for_bit(lam: float, mu: float, form: str,
                                                N: int) -> None:
    """The compiled plain triangle (the C march) equals the numpy march exactly (same
    operations, same order, no FMA), NaN exactly above the diagonal; the gains-only march
    gives its last row bit for bit."""
    plant = smooth_plant(lam, mu)
    solver = KernelSolver(lam, mu, N, form)
    c = plant.sample(solver.x)
    got = solver.triangle(c, plant.r)
    flat, last = march_numpy(solver.scheme, c, plant.r)
    for K, f in zip(got, flat, strict=True):
        ref = triangle_view(f, N)
        assert np.array_equal(np.isnan(K), ~lower(N))
        assert np.array_equal(K, ref, equal_nan=True)
    rows = march_c(solver.scheme, np.ascontiguousarray(c), plant.r, None)
    for row, K in zip(rows, got, strict=True):
        assert np.array_equal(row[::-1], K[-1])


@pytest.mark.parametrize("lam,mu", [(1.0, 1.0), (0.7, 1.0), (2.0, 1.0)])
@pytest.mark.parametrize("N", [10, 12, 64])
def test_one_pass_extrapolation_is_the_two_solves_and_the_pass(lam: float, mu: float,
                                                              N: int) -> None:
    """extrapolate=True (compiled) equals a fine solve, a coarse solve and the extrapolation
    of the numpy backend bit for bit (lam = mu: two classes; 0.7: none; 2: three classes,
    the numpy class passes)."""
    plant = smooth_plant(lam, mu)
    got = solve_kernels(plant, N, extrapolate=True)
    fine = solve_kernels(plant, N, backend="numpy")
    half = solve_kernels(plant, N // 2, backend="numpy")
    from hyperno.discretize.kernels._goursat import characteristic_classes
    from hyperno.discretize.kernels._richardson import _classes_used

    M = _classes_used(N, characteristic_classes(lam, mu))
    for name in ("Ku", "Km"):
        ref = extrapolate_kernel(getattr(fine, name), getattr(half, name), M)
        assert np.array_equal(getattr(got, name), ref, equal_nan=True), name


@pytest.mark.parametrize("lam,mu", [(1.0, 1.0), (0.8, 1.2), (2.0, 1.0)])
@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_extrapolated_gains_are_the_last_row_of_the_full_solve(lam: float, mu: float,
                                                              backend: str) -> None:
    plant = smooth_plant(lam, mu)
    N = 40
    full = solve_kernels(plant, N, extrapolate=True, backend=backend)
    solver = KernelSolver(lam, mu, N, backend=backend)
    gains = extrapolated_gains(solver, plant.sample(solver.x), plant.r)
    assert np.array_equal(gains[0], full.Ku[-1]) and np.array_equal(gains[1], full.Km[-1])
    provider = ExtrapolatedKernels.for_grid(lam, mu, N, backend=backend)
    Ku, Km = provider.gains(plant.sample(solver.x), plant.r)
    assert np.array_equal(Ku, full.Ku[-1]) and np.array_equal(Km, full.Km[-1])


@pytest.mark.parametrize("lam,mu,low", [(1.0, 1.0, 3.5), (0.8, 1.2, 2.8)])
def test_extrapolated_gains_converge_to_the_closed_form(lam: float, mu: float,
                                                       low: float) -> None:
    """Against the closed-form kernels at x = 1: the extrapolated gains converge at order
    >= 3.5 (lam = mu; >= 2.8 for lam/mu = 2/3), the plain gains at order 2, and beat them
    by >= 4x at N = 256."""
    plant = arz_plant(lam, mu)
    errs, plain = [], []
    for N in (64, 128, 256):
        solver = KernelSolver(lam, mu, N)
        c = plant.sample(solver.x)
        x = solver.x
        ref = arz_type_kernels(np.ones_like(x), x, lam=lam, mu=mu, r=R0, C=C, b=B)
        ext = extrapolated_gains(solver, c, plant.r)
        raw = [K[-1] for K in solver.triangle(c, plant.r)]  # the C march: nothing to build
        errs.append(max(np.max(np.abs(g - k)) for g, k in zip(ext, ref, strict=True)))
        plain.append(max(np.max(np.abs(g - k)) for g, k in zip(raw, ref, strict=True)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    plain_orders = np.log2(np.array(plain[:-1]) / np.array(plain[1:]))
    assert orders.min() >= low, (errs, orders)
    assert 1.8 < plain_orders.min() and plain_orders.max() < 2.2, plain_orders
    assert plain[-1] >= 4 * errs[-1], (plain, errs)


def test_extrapolated_gains_bad_grid() -> None:
    with pytest.raises(ValueError, match="N = 11 is not allowed here"):
        extrapolated_gains(KernelSolver(1.0, 1.0, 11), np.zeros((4, 12)), 0.5)


def test_pooled_buffers_keep_nan_above_the_diagonal() -> None:
    """Pooled outputs are padded once and then left alone (half of the stores); whatever
    wrote them last (the C march, the one-pass extrapolation), a new result has NaN exactly
    above the diagonal and the right values; a caller's buffer with garbage past each row's
    end is padded."""
    N = 400  # pooled
    p1, p2 = smooth_plant(1.0, 1.0), paper_2x2_plant()
    ref = {id(p): (solve_kernels(p, N, backend="numpy").Ku,
                   solve_kernels(p, N, backend="numpy", extrapolate=True).Ku) for p in (p1, p2)}
    for p, ext in ((p1, False), (p2, True), (p1, True), (p2, False), (p1, False)):
        sol = solve_kernels(p, N, extrapolate=ext)
        assert np.array_equal(np.isnan(sol.Ku), ~lower(N))
        assert np.array_equal(sol.Ku, ref[id(p)][int(ext)], equal_nan=True)
        del sol
        gc.collect()
    solver = KernelSolver(1.0, 1.0, 30)
    out = flat_buffers(30, 2)
    for o in out:
        o[30:] = 7.0
    Ku, _ = solver.triangle(p1.sample(solver.x), p1.r, out=out)
    assert np.array_equal(np.isnan(Ku), ~lower(30))
