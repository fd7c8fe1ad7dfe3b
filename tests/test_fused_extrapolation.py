"""The fused C extrapolation (issue 21, section 2) against the numpy passes it replaces."""

import numpy as np
import pytest

from hyperno import Plant2x2, paper_2x2_plant, solve_kernels
from hyperno.discretize.kernels._goursat import characteristic_classes
from hyperno.discretize.kernels._richardson import extrapolate_kernel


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
