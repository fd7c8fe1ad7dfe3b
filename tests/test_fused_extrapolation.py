"""The fused C extrapolation (issue 21, section 2) against the numpy passes it replaces."""

import numpy as np
import pytest

from hyperno import Plant2x2, paper_2x2_plant, solve_kernels
from hyperno.discretize.kernels._fused_extrapolation import fused_extrapolation
from hyperno.discretize.kernels._goursat import characteristic_classes
from hyperno.discretize.kernels._richardson import extrapolate_kernel, rows_by_k


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit, NaN in the same places."""
    nan = np.isnan(a)
    return bool(np.array_equal(nan, np.isnan(b)) and (a[~nan] == b[~nan]).all())


PLANTS = {"lam = mu (two classes)": paper_2x2_plant(),
          "lam/mu = 2/3 (no classes)": Plant2x2(lam=2.0, mu=3.0, c1=1.0, c2=lambda x: 2 + x,
                                                c3=0.5, c4=lambda x: np.cos(3 * x), r=1.5)}


@pytest.mark.parametrize("name", list(PLANTS))
@pytest.mark.parametrize("N", [8, 12, 202])
def test_fused_pass_equals_the_numpy_passes(name: str, N: int) -> None:
    """Same operations in the same order: equal bit for bit, also at the smallest grids (where
    rows 0-2 borrow row 3's class term, and where too few lines force one class)."""
    plant = PLANTS[name]
    M = characteristic_classes(plant.lam, plant.mu)
    fine = solve_kernels(plant, N, backend="numpy")
    half = solve_kernels(plant, N // 2, backend="numpy")
    for k in ("Ku", "Km"):
        a = extrapolate_kernel(getattr(fine, k), getattr(half, k), M)
        b = extrapolate_kernel(getattr(fine, k), getattr(half, k), M, fused=False)
        assert _same(a, b)
    # arbitrary (not solver-storage) arrays with a class-dependent pattern
    rng = np.random.default_rng(N)
    n, m = N + 1, N // 2 + 1
    F = np.where(np.tri(n, dtype=bool), rng.normal(size=(n, n)), np.nan)
    H = np.where(np.tri(m, dtype=bool), rng.normal(size=(m, m)), np.nan)
    for M_ in (1, 2):
        assert _same(extrapolate_kernel(F, H, M_), extrapolate_kernel(F, H, M_, fused=False))


@pytest.mark.parametrize("name", list(PLANTS))
def test_solve_kernels_in_place_extrapolation_equals_the_numpy_path(name: str) -> None:
    """solve_kernels(extrapolate=True) (fine kernels overwritten in place, coefficients sampled
    once) equals the numpy extrapolation of separately solved kernels, and leaves no trace in
    a later plain solve."""
    plant = PLANTS[name]
    M = characteristic_classes(plant.lam, plant.mu)
    N = 16
    ext = solve_kernels(plant, N, extrapolate=True, error_estimate=True)
    fine, half = solve_kernels(plant, N), solve_kernels(plant, N // 2)
    for k in ("Ku", "Km"):
        ref = extrapolate_kernel(getattr(fine, k), getattr(half, k), M, fused=False)
        assert _same(getattr(ext, k), ref)
        assert not _same(getattr(fine, k), ref)  # the plain kernels are not the extrapolated
    again = solve_kernels(plant, N)
    assert _same(again.Ku, fine.Ku) and _same(again.Km, fine.Km)


@pytest.mark.parametrize("M", [1, 2])
def test_fused_pass_at_every_block_alignment_in_place_and_not(M: int) -> None:
    """The C pass works on four coarse (eight fine) positions at a time and runs whole blocks
    past each row's end, inside the row's storage. For every N from the smallest allowed to 48
    (every row length mod 4, every storage length mod 8) and near 400, out of place and in
    place, it equals the numpy passes bit for bit (NaN exactly past each row's end) and writes
    nothing past the array (sentinels after it stay)."""
    rng = np.random.default_rng(11 + M)
    for N in [*range(2 if M == 1 else 10, 50, 2), 398, 400]:
        n, m = N + 1, N // 2 + 1
        K = np.where(np.tri(n, dtype=bool), rng.normal(size=(n, n)), np.nan)
        Kh = np.where(np.tri(m, dtype=bool), rng.normal(size=(m, m)), np.nan)
        ref = extrapolate_kernel(K, Kh, M, fused=False)
        assert _same(extrapolate_kernel(K, Kh, M), ref), N
        buf = np.full(n * n + 16, 7.0)
        F = buf[:n * n].reshape(n, n)
        F[...] = rows_by_k(K)
        assert fused_extrapolation(F, np.ascontiguousarray(rows_by_k(Kh)), M, F)
        assert _same(F, rows_by_k(ref)), N
        assert (buf[n * n:] == 7.0).all(), N


@pytest.mark.parametrize("lam,mu", [(1.0, 1.0), (0.7, 1.0)])
def test_one_pass_at_every_block_alignment(lam: float, mu: float) -> None:
    """extrapolate=True as one lockstep C pass (the correction of each pair of fine rows right
    after the march made them) equals a fine solve, a coarse solve and the numpy passes bit for
    bit for every N from 10 to 48 and at 400, also on a second call (into pooled buffers that
    already hold their NaN, which the pass then does not write)."""
    plant = Plant2x2(lam=lam, mu=mu, c1=lambda x: 0.3 * np.cos(2 * x), c2=lambda x: -0.4 + x,
                     c3=lambda x: 0.5 * np.exp(-x), c4=lambda x: np.sin(3 * x), r=0.7)
    M = characteristic_classes(lam, mu)
    for N in [*range(10, 50, 2), 400]:
        fine = solve_kernels(plant, N, backend="numpy")
        half = solve_kernels(plant, N // 2, backend="numpy")
        refs = [extrapolate_kernel(getattr(fine, k), getattr(half, k), M, fused=False)
                for k in ("Ku", "Km")]
        for _ in range(2):
            got = solve_kernels(plant, N, extrapolate=True)
            assert _same(got.Ku, refs[0]) and _same(got.Km, refs[1]), N
            del got
