r"""Richardson error estimates and extrapolation of the kernel solver (issue 11, section 3).

The kernel scheme (:mod:`._goursat`) is second order: on the grid ``h = 1/N`` its kernels are
:math:`K_N = K + a\,h^2 + O(h^3)` (the :math:`h^3` term is the subject of the section on
classes below). Solving again on ``N/2`` (a quarter of the cost, the scheme
being :math:`O(N^2)`) gives, at the points the two grids share,

.. math::

    K_N - K \approx \frac{K_{N/2} - K_N}{3}, \qquad
    K \approx E_N = \frac{4 K_N - K_{N/2}}{3},

the Richardson estimate of the solver's own error and the extrapolated kernels.

**Where the scheme's error is not a series in** :math:`h^2` **(measured, issue 11).** The
extrapolation ``(4 K_N - K_{N/2})/3`` of the scheme as it was (every position ``k < theta + 3``
started from the diagonal) was third order only: 2.9-3.1 on ``paper-2x2``, 1.3e-5 relative at
``N = 400``. The error field of the extrapolated kernels against the closed form (lam = mu)
divided by :math:`h^3` was an O(1) pattern of period 4 in ``k = i - j`` over the whole triangle,
the same at N = 128 and 256 (0.29 at ``k = 2 mod 4``, 0.04 at odd ``k``, ~1e-5 at
``k = 0 mod 4``), plus a layer at ``k = 1, 3, 5`` after a first fix. The cause is the start of
the :math:`K^u` characteristics at the diagonal. With an integer ratio
:math:`\theta = \lambda/\mu` the foot of position ``k`` is the node ``k - theta - 1``, so a
characteristic stays in its class ``k mod (theta + 1)`` and starts at the diagonal with a
partial trapezoid step of ``alpha = (k mod (theta + 1))/(theta + 1)`` of a full one. A composite
trapezoid rule that starts with a partial step has the error
:math:`a h^2 + \alpha (1 - \alpha^2) h^3 F''/12 + \dots`: an :math:`h^3` term that is smooth
within a class but differs between classes, and a point shared by the grids has class
``c'`` on grid ``N/2`` (``k' = k/2``) but ``2c' mod (theta + 1)`` on grid ``N``, so the plain
two-grid formula cannot cancel it. Two changes remove it:

* the scheme (:mod:`._goursat`) starts only positions ``k <= theta`` from the diagonal when
  ``theta`` is an integer (before: ``k <= theta + 2``, which mixed two start-up steps in one
  class: the layer). Then every class has a single start-up, and the error is, in class ``c``,
  :math:`a h^2 + e_c h^3 + O(h^4)` with ``a``, ``e_c`` smooth and ``e_0 = 0`` (class 0 starts
  on a node with a full step). The plain kernels stay second order (their error changes by
  O(h^3); second order measured 2.00);
* the extrapolation (:func:`extrapolate_kernel`) uses the classes. At a coarse point of class
  ``c'`` the grid difference is :math:`D = K_{N/2} - K_N = 3 a h^2 + 8 e_{c'} h^3 -
  e_{2c' \bmod M} h^3`; interpolating ``D`` of each class linearly in ``k`` to every point
  gives the ``M - 1`` fields :math:`e_c h^3` (:func:`class_errors`), then ``a h^2`` pointwise,
  and each fine point is corrected by :math:`-(a h^2 + e_c h^3)` of its own class,
  interpolated from the ``N/2`` points (in ``(i, k)`` storage: along ``k`` in even rows, the
  mean of the rows above and below in odd rows). The interpolations add :math:`O(h^4)`.

Measured (``tests/test_richardson.py``, ``benchmarks/richardson.py``): order 3.8-4.0 against
the closed form for lam = mu and lam = 2 mu, 3.6-3.9 by self-convergence on ``paper-2x2``
(c4 = cos(10.1 x)), and at ``N = 400`` on ``paper-2x2`` 7.1e-7 / 4.7e-7 relative sup error for
``Ku`` / ``Km`` against a fine reference (plain 1.5e-4 / 1.8e-4). For a fractional ratio there
are no classes (``M = 1``, the plain two-grid formula); the Beam-Warming interpolation of the
foot then adds a smooth :math:`h^3` term and the extrapolation is third order (3.0 measured for
lam/mu = 2/3).

**Cost.** The ``N/2`` solve is 1/4 of the work, on the coefficients sampled once on grid
``N``. For at most two classes (``lam = mu``, or a fractional ratio) with the compiled backend,
``extrapolate=True`` is one C pass (:func:`._march.march_extrapolated`): the marches of both
grids in lockstep and the class-wise correction (:mod:`._fused_extrapolation`) of each pair of
fine rows while they are in cache; with ``error_estimate`` too, or the numpy backend, the two
triangles are solved and the same correction runs as one pass over them. For more classes it
is a handful of numpy passes over the coarse and the fine arrays. :func:`extrapolated_gains`
extrapolates the last row alone (``x = 1``: the control gains): its class terms come from the
last coarse row alone, so it marches both grids storing only their last rows. Measured figures:
``benchmarks/RESULTS.md``.

**Error estimate of the extrapolated kernels.** With ``error_estimate=True`` and
``extrapolate=True`` a third grid ``N/4`` (1/16 of the cost) gives :math:`E_{N/2}` at the points
of ``N/2``, and :math:`|E_N - E_{N/2}|/(2^p - 1)` at the points of ``N/4`` estimates the error
of :math:`E_N`, assuming the measured order ``p`` (4 with classes, 3 without:
:func:`extrapolated_order`). For the plain kernels the estimate assumes order 2, and with
``N/4`` available (``N`` divisible by 4) the observed order
:math:`\log_2(|K_{N/2} - K_{N/4}|/|K_N - K_{N/2}|)` is reported too, so that a user sees whether
the grid is in the asymptotic range.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_int
from hyperno.symbolic import Plant2x2

from ._compiled import OutputPool, shared_pool
from ._fused_extrapolation import fused_extrapolation
from ._goursat import GridError, characteristic_classes, flat_buffers
from ._march import extrapolate_last_row, march_c, march_extrapolated
from ._solver import Backend, KernelSolution, KernelSolver, _cached_solver, _solver, triangle_view


def extrapolated_order(M: int) -> int:
    """Order assumed for the extrapolated kernels in their error estimate: 4 with characteristic
    classes (integer ``lam/mu``, ``M > 1``), 3 without (see the module docstring)."""
    return 4 if M > 1 else 3

KERNELS = ("Ku", "Km")


def interpolate_correction(C: NDArray[np.float64], N: int,
                           base: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    r"""Linear interpolation of a field on the ``N/2`` triangle grid to the ``N`` grid.

    Parameters
    ----------
    C : ndarray, shape (N/2 + 1, N/2 + 1)
        Values at ``(x_{2a}, xi_{2b})``, ``b <= a`` (NaN above the diagonal).
    N : int
        Fine grid intervals (even).
    base : ndarray, shape (N + 1, N + 1), optional
        A field on the fine grid to add the interpolant to (in one pass).

    Returns
    -------
    ndarray, shape (N + 1, N + 1)
        ``C`` at even-even points, the mean of the two neighbours along ``j`` (even ``i``) or
        along ``i`` (odd ``i``, even ``j``), the mean of the four diagonal neighbours at
        odd-odd points below the diagonal and of the two along the diagonal on it; plus
        ``base``. Every stencil of a point with ``j <= i`` lies in ``j <= i``, so NaN stays
        above the diagonal only.
    """
    m = N // 2 + 1
    if C.shape != (m, m):
        raise ParameterError(f"C must have shape ({m}, {m}) for N = {N}; got {C.shape}.",
                             name="C", value=C.shape, allowed=f"shape ({m}, {m})")
    F = _pooled(N)
    ee, eo, oe, oo = F[::2, ::2], F[::2, 1::2], F[1::2, ::2], F[1::2, 1::2]
    ee[...] = C
    np.add(C[:, :-1], C[:, 1:], out=eo)
    np.add(C[:-1, :], C[1:, :], out=oe)
    np.add(C[:-1, :-1], C[1:, 1:], out=oo)
    d = np.arange(m - 1)
    diag = oo[d, d].copy()  # on the diagonal: along (1, 1); below it: the four corners
    oo += C[:-1, 1:]
    oo += C[1:, :-1]
    oo[d, d] = 2.0 * diag
    eo *= 0.5
    oe *= 0.5
    oo *= 0.25
    if base is not None:
        F += base
    return F


def rows_by_k(K: NDArray[np.float64]) -> NDArray[np.float64]:
    """The triangle ``K[i, j]`` by distance from the diagonal: ``out[i, k] = K[i, i - k]``.

    Parameters
    ----------
    K : ndarray, shape (n, n)
        NaN above the diagonal.

    Returns
    -------
    ndarray, shape (n, n)
        NaN for ``k > i``. For a solver result (:func:`._kernels.triangle_view`, strides
        ``(n + 1, -1)`` elements) a read-only zero-copy view of its storage, else a copy.
    """
    n = K.shape[0]
    s = K.itemsize
    if K.strides == ((n + 1) * s, -s):
        return as_strided(K, shape=(n, n), strides=(n * s, s), writeable=False)
    i = np.arange(n)[:, None]
    k = np.arange(n)[None, :]
    return np.where(k <= i, K[i, np.clip(i - k, 0, None)], np.nan)


@functools.lru_cache(maxsize=64)
def _class_stencil(m: int, M: int, c: int) -> tuple[NDArray[np.int64], ...]:
    """Columns ``L, R = L + M, L - M`` (clipped) and masks for :func:`_class_fields`."""
    t = np.arange(m)
    L = c + M * np.clip((t - c) // M, 0, None)
    w = (t - L) / M
    R = L + M
    return (L, np.minimum(R, m - 1), np.maximum(L - M, 0), w[None, :], (R > m - 1)[None, :],
            (L - M < 0)[None, :])


def _class_fields(D: NDArray[np.float64], M: int) -> list[NDArray[np.float64]]:
    """``D`` (by ``k``) of each class ``c``, linear in ``k`` between the columns ``k = c mod M``
    of each row, extrapolated from the last two at the row's end."""
    out = []
    for c in range(M):
        L, R, Lm, w, no_r, no_l = _class_stencil(D.shape[1], M, c)
        DL = D[:, L]
        inner = DL + w * (D[:, R] - DL)
        outer = DL + w * (DL - D[:, Lm])
        inner = np.where(no_r | np.isnan(inner), np.where(no_l, np.nan, outer), inner)
        out.append(inner)
    return out


@functools.lru_cache(maxsize=16)
def _class_system(M: int) -> tuple[NDArray[np.float64], tuple[int, ...]]:
    """Inverse of ``8 E_c - E_{2c mod M} = D_c - D_0`` (``c = 1 .. M-1``, ``E_0 = 0``) and the
    map ``c -> 2c mod M``."""
    sig = tuple((2 * c) % M for c in range(M))
    A = 8.0 * np.eye(M - 1)
    for c in range(1, M):
        if sig[c]:
            A[c - 1, sig[c] - 1] -= 1.0
    return np.linalg.inv(A), sig


def class_errors(D: NDArray[np.float64], M: int,
                 general: bool = False) -> list[NDArray[np.float64]]:
    r"""The class terms :math:`e_c h^3` (``c = 0 .. M-1``, ``e_0 = 0``) from the grid difference.

    Parameters
    ----------
    D : ndarray, shape (m, m)
        ``K_{N/2} - K_N`` at the points of ``N/2``, by distance from the diagonal
        (:func:`rows_by_k`), NaN past each row. At coarse class ``c'`` it is
        :math:`3 a h^2 + 8 e_{c'} h^3 - e_{2c' \bmod M} h^3`.
    M : int
        Number of classes (>= 2, ``m >= 3 M``).
    general : bool
        Use the general path for ``M = 2`` too (the test compares the two).

    Returns
    -------
    list of ndarray, shape (m, m)
        ``E[0]`` zero; ``E[c]`` from :math:`D_c - D_0 = 8 E_c - E_{2c \bmod M}`, where
        :math:`D_c` is ``D`` of class ``c`` interpolated linearly in ``k`` to every point. Rows
        before ``2M - 1`` (too short for two lines of each class) take the values of that row.
    """
    m = D.shape[0]
    if M == 2 and not general:
        # D_1 - D_0 = (-1)^(k+1) (D - (D[k-1] + D[k+1]) / 2), the neighbours' mean replaced by
        # the extrapolation 1.5 D[k-1] - 0.5 D[k-3] at the row's end and 1.5 D[1] - 0.5 D[3]
        # at the diagonal.
        E1 = np.empty_like(D)
        np.add(D[:, :-2], D[:, 2:], out=E1[:, 1:-1])
        E1[:, 1:-1] *= -0.5
        E1[:, 1:-1] += D[:, 1:-1]
        E1[:, 0] = D[:, 0] - 1.5 * D[:, 1] + 0.5 * D[:, 3]
        E1[:, -1] = np.nan
        r = np.arange(3, m)
        E1[r, r] = D[r, r] - 1.5 * D[r, r - 1] + 0.5 * D[r, r - 3]
        E1[:, 0::2] *= -1.0 / 8.0
        E1[:, 1::2] *= 1.0 / 8.0
        E = [np.zeros_like(D), E1]
    else:
        Dc = _class_fields(D, M)
        inv = _class_system(M)[0]
        rhs = [Dc[c] - Dc[0] for c in range(1, M)]
        E = [np.zeros_like(D)] + [sum(inv[c - 1, b] * rhs[b] for b in range(M - 1))
                                  for c in range(1, M)]
    r0 = 2 * M - 1
    for Ec in E[1:]:
        for r in range(r0):
            Ec[r, :r + 1] = Ec[r0, :r + 1]
    return E


def extrapolate_kernel(K_fine: NDArray[np.float64], K_half: NDArray[np.float64],
                       M: int = 1, *, fused: bool = True) -> NDArray[np.float64]:
    r"""Richardson extrapolation of one kernel from grids ``N`` and ``N/2`` on the whole ``N``
    grid, with ``M`` characteristic classes (see the module docstring).

    Parameters
    ----------
    K_fine : ndarray, shape (N + 1, N + 1)
        ``K[i, j] = K(x_i, xi_j)`` on grid ``N`` (even), NaN above the diagonal.
    K_half : ndarray, shape (N/2 + 1, N/2 + 1)
        The same on grid ``N/2``.
    M : int
        :func:`._goursat.characteristic_classes` of the plant (1: error
        :math:`a h^2 + b h^3`, no classes).
    fused : bool
        For ``M <= 2``, one pass of compiled C (:mod:`._fused_extrapolation`, the same
        operations) instead of the numpy passes below, if a compiler is available.

    Returns
    -------
    ndarray, shape (N + 1, N + 1)
        Read-only, NaN above the diagonal.
    """
    N = K_fine.shape[0] - 1
    m = N // 2 + 1
    if N % 2 or K_fine.shape != (N + 1, N + 1) or K_half.shape != (m, m):
        raise ParameterError(f"K_fine must be (N+1, N+1) with N even and K_half (N/2+1, N/2+1); "
                             f"got {K_fine.shape} and {K_half.shape}.", name="K_half",
                             value=K_half.shape, allowed=f"shape ({m}, {m})")
    M = _classes_used(N, check_int("M", M, low=1))
    F = rows_by_k(K_fine)
    if fused and M <= 2:
        raw = _pooled_flat(N)
        if fused_extrapolation(F, rows_by_k(K_half), M, raw[N:].reshape(N + 1, N + 1)):
            return triangle_view(raw, N)
    D = rows_by_k(K_half) - F[::2, ::2]  # 3 a h^2 + 8 e_c' h^3 - e_c h^3 at coarse class c'
    if M == 1:
        D *= -1.0 / 3.0
        corr = [D]
    else:
        E = class_errors(D, M)
        sig = _class_system(M)[1]
        A = D  # 3 a h^2 = D - 8 E_c' + E_{2c' mod M} at coarse class c'
        for c in range(1, M):
            A[:, c::M] -= (8.0 * E[c][:, c::M] - E[sig[c]][:, c::M]) if sig[c] else (
                8.0 * E[c][:, c::M])
        A *= -1.0 / 3.0
        corr = [A] + [np.subtract(A, Ec, out=Ec) for Ec in E[1:]]  # -(a h^2 + e_c h^3)
    # Correction of fine column k (class k mod M) in even rows: coarse column k/2 (even k), the
    # mean of (k-1)/2 and (k+1)/2 (odd k); odd rows: the mean of the rows above and below,
    # except at xi = 0 of odd rows (k = i), where it is taken along (1, 1) in (i, k).
    Ge, Co = corr[0], corr[-1]  # M <= 2: even k class 0, odd k class M - 1
    GoL, GoR = Co[:, :-1], Co[:, 1:]
    if M > 2:
        ke, ko = np.arange(m), np.arange(m - 1)
        Ge, GoL, GoR = Ge.copy(), corr[0][:, :-1].copy(), corr[0][:, 1:].copy()
        for c in range(1, M):
            se, so = (2 * ke) % M == c, (2 * ko + 1) % M == c
            Ge[:, se] = corr[c][:, ke[se]]
            GoL[:, so] = corr[c][:, ko[so]]
            GoR[:, so] = corr[c][:, ko[so] + 1]
    R = np.empty((m, N + 1))
    R[:, 0::2] = Ge
    Ro = R[:, 1::2]
    np.add(GoL, GoR, out=Ro)
    Ro *= 0.5
    raw = _pooled_flat(N)
    out = raw[N:].reshape(N + 1, N + 1)
    np.add(F[0::2], R, out=out[0::2])
    odd = out[1::2]
    np.add(R[:-1], R[1:], out=odd)
    odd *= 0.5
    odd += F[1::2]
    r = np.arange(m - 1)
    out[2 * r + 1, 2 * r + 1] = F[2 * r + 1, 2 * r + 1] + 0.5 * (GoL[r, r] + GoR[r + 1, r])
    return triangle_view(raw, N)


def _classes_used(N: int, M: int) -> int:
    """``M``, or 1 where the rows of ``N/2`` are too short for two lines of each class."""
    return 1 if N // 2 + 1 < 3 * M else M


_POOLS: dict[int, OutputPool] = {}


def _pooled_flat(N: int) -> NDArray[np.float64]:
    """A flat ``(N + (N+1)^2,)`` buffer (solver layout, ``N`` NaN first) from a per-``N``
    :class:`OutputPool` (recycled once dropped, so a loop of solves does not touch new
    pages)."""
    pool = _POOLS.get(N)
    if pool is None:
        pool = _POOLS.setdefault(N, OutputPool(N))
    return pool.take(1)[0]


def _pooled(N: int) -> NDArray[np.float64]:
    """An ``(N+1, N+1)`` array from :func:`_pooled_flat`."""
    return _pooled_flat(N)[N:].reshape(N + 1, N + 1)


@dataclass(frozen=True, eq=False)
class KernelErrorEstimate:
    """A posteriori estimate of the kernel solver's discretization error.

    Attributes
    ----------
    Ku, Km : float
        Estimated sup-norm error of the returned kernels (their unit): of the maximum of
        ``|K - K_exact|`` over the grid points ``(x_i, xi_j)``, ``j <= i``, estimated from the
        differences at the points of grid ``grids[1]`` (plain kernels) or ``grids[2]``
        (extrapolated ones). On the closed-form case it is within 20% (plain) and a factor
        1.1 (extrapolated) of the true sup error over the whole grid.
    Ku_rel, Km_rel : float
        The same relative to ``max |K|`` on the returned grid.
    order : int
        Convergence order assumed by the estimate (2 plain; extrapolated: 4 for integer
        ``lam/mu``, 3 otherwise; see the module docstring).
    observed_order : float or None
        Order measured from the three grids, for plain kernels only (``N`` divisible by 4);
        ``None`` (printed "n/a") for extrapolated kernels, whose third grid is used for their
        estimate, or without a third grid.
    grids : tuple of int
        The grid sizes solved.
    field_Ku, field_Km : ndarray, shape (N+1, N+1), or None
        Pointwise signed estimate ``K_N - K`` of the plain kernels (linearly interpolated from
        the ``N/2`` points); ``None`` for extrapolated kernels.
    norm : str
        The norm in words.
    """

    Ku: float
    Km: float
    Ku_rel: float
    Km_rel: float
    order: int
    observed_order: float | None
    grids: tuple[int, ...]
    field_Ku: NDArray[np.float64] | None
    field_Km: NDArray[np.float64] | None
    norm: str

    def __str__(self) -> str:
        obs = "n/a" if self.observed_order is None else f"{self.observed_order:.2f}"
        return (f"kernel error estimate (grids {self.grids}, order {self.order} assumed, "
                f"observed {obs}): |Ku - Ku_exact| <= ~{self.Ku:.2e} ({self.Ku_rel:.1e} rel), "
                f"|Km - Km_exact| <= ~{self.Km:.2e} ({self.Km_rel:.1e} rel), {self.norm}")


@dataclass(frozen=True, eq=False)
class RichardsonKernelSolution(KernelSolution):
    """A :class:`KernelSolution` from :func:`solve_kernels` with ``extrapolate`` or
    ``error_estimate``.

    Attributes
    ----------
    extrapolated : bool
        Whether ``Ku, Km`` are the Richardson-extrapolated kernels (else those of grid ``N``).
    error_estimate : KernelErrorEstimate or None
    """

    extrapolated: bool = False
    error_estimate: KernelErrorEstimate | None = None


def check_richardson_grid(N: int, extrapolate: bool, error_estimate: bool) -> None:
    """Raise :class:`GridError` unless ``N`` allows the requested coarser grids."""
    need4 = extrapolate and error_estimate
    step = 4 if need4 else 2
    what = ("extrapolate=True with error_estimate=True solves on N/2 and N/4" if need4
            else "extrapolate=True or error_estimate=True solves on N/2 too")
    if N % step or N // step < 2:
        fix = max(2 * step, step * round(N / step))
        raise GridError(f"N = {N} is not allowed here: {what}, so N must be a multiple of "
                        f"{step} and >= {2 * step}; use N = {fix}.", name="N", value=N,
                        allowed=f"a multiple of {step}, >= {2 * step}")


def _sup(A: NDArray[np.float64]) -> float:
    return float(np.nanmax(np.abs(A)))


def richardson_solution(plant: Plant2x2, N: int, *, kernel_form: str, backend: Backend,
                        cache_dir: str | Path | None, extrapolate: bool,
                        error_estimate: bool) -> RichardsonKernelSolution:
    """Solve on ``N`` and ``N/2`` (and ``N/4``) and combine; see the module docstring and
    :func:`solve_kernels`."""
    check_richardson_grid(N, extrapolate, error_estimate)
    if extrapolate and not error_estimate and backend == "compiled":
        sol = _one_pass(plant, N, kernel_form, cache_dir)
        if sol is not None:
            return sol
    grids = [N, N // 2]
    if error_estimate and N % 4 == 0 and N // 4 >= 2:
        grids.append(N // 4)
    M = characteristic_classes(plant.lam, plant.mu)
    # The coefficients are sampled once, on grid N: grids N/2 and N/4 take every second and
    # fourth sample (the same points, x_{2a} = a / (N/2) exactly). The fused pass (M <= 2,
    # compiled backend) overwrites the fine kernels in place: their buffers are this call's
    # own, from the compiled solver's pool (the buffers a plain solve uses too, so that
    # alternating plain and extrapolated solves do not rebind its outputs every call).
    solvers = [_solver(plant, n, kernel_form, backend, cache_dir) for n in grids]
    c = plant.sample(solvers[0].x)
    own: list[NDArray[np.float64]] | None = None
    if extrapolate and backend == "compiled" and _classes_used(N, M) <= 2:
        pool = shared_pool(N)
        own = pool.take(2) if pool is not None else solvers[0].output_buffers()
    sols = []
    for g, solver in enumerate(solvers):
        cg = c if g == 0 else np.ascontiguousarray(c[:, ::2**g])
        Ku, Km = solver.triangle(cg, plant.r, out=own if g == 0 else None)
        sols.append(KernelSolution(x=solver.x, Ku=Ku, Km=Km, plant=plant,
                                   kernel_form=kernel_form, backend=backend))
    fine = sols[0]
    order = extrapolated_order(M)
    out: dict[str, NDArray[np.float64]] = {}
    est: dict[str, float] = {}
    fields: dict[str, NDArray[np.float64] | None] = {}
    observed: list[float] = []
    for idx, name in enumerate(KERNELS):
        K = [getattr(s, name) for s in sols]
        if extrapolate:
            full = None
            if own is not None:
                raw = own[idx]
                if fused_extrapolation(rows_by_k(K[0]), rows_by_k(K[1]), _classes_used(N, M),
                                       raw[N:].reshape(N + 1, N + 1)):
                    full = triangle_view(raw, N)
            if full is None:
                full = extrapolate_kernel(K[0], K[1], M)
            out[name] = full
            if error_estimate:
                E_half = extrapolate_kernel(K[1], K[2], M)
                est[name] = _sup(full[::4, ::4] - E_half[::2, ::2]) / (2**order - 1)
            fields[name] = None
        else:
            corr = (K[0][::2, ::2] - K[1]) / 3.0  # estimate of K - K_N at the N/2 points
            out[name] = K[0]
            if error_estimate:
                est[name] = _sup(corr)
                f = interpolate_correction(-corr, N)
                f.setflags(write=False)
                fields[name] = f
                if len(K) == 3:
                    d1 = _sup(K[0][::4, ::4] - K[1][::2, ::2])
                    d2 = _sup(K[1][::2, ::2] - K[2])
                    observed.append(math.log2(d2 / d1) if d1 > 0 and d2 > 0 else math.nan)
    estimate = None
    if error_estimate:
        pts = grids[2] if extrapolate else grids[1]
        scale = {nm: _sup(out[nm]) for nm in KERNELS}
        estimate = KernelErrorEstimate(
            Ku=est["Ku"], Km=est["Km"],
            Ku_rel=est["Ku"] / scale["Ku"] if scale["Ku"] > 0 else math.inf,
            Km_rel=est["Km"] / scale["Km"] if scale["Km"] > 0 else math.inf,
            order=order if extrapolate else 2,
            observed_order=min(observed) if observed else None,
            grids=tuple(grids), field_Ku=fields["Ku"], field_Km=fields["Km"],
            norm=f"sup over the grid points with xi <= x, from differences at the N = {pts} "
                 "points")
    return RichardsonKernelSolution(x=fine.x, Ku=out["Ku"], Km=out["Km"], plant=plant,
                                    kernel_form=kernel_form, backend=backend,
                                    extrapolated=extrapolate, error_estimate=estimate)


def _checked_pair(fine: KernelSolver, half: KernelSolver, c: NDArray[np.float64], r: float,
                  *, copy: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``c`` checked for grid ``N`` (shapes, finiteness, the overflow bound) and its every
    second sample for grid ``N/2``, whose overflow bound (a larger step) is checked with the
    fine grid's sum of squares (the coarse samples are a subset of them). ``copy=False``: the
    coarse samples as a strided view (for the checks and messages only; the one-pass C takes
    them from ``c`` itself)."""
    c, _ = fine._check_inputs(c, r, None, 0.0)
    ch = c[:, ::2]
    if copy:
        ch = np.ascontiguousarray(ch)
    flat = c.ravel()
    half._check_scale(float(np.vdot(flat, flat)), r, ch, None, 0.0)
    return c, ch


def _one_pass(plant: Plant2x2, N: int, kernel_form: str, cache_dir: str | Path | None
              ) -> RichardsonKernelSolution | None:
    """``extrapolate=True`` (compiled backend, at most two classes) by
    :func:`._march.march_extrapolated`: both marches and the correction in one C pass into
    pooled buffers; None where that does not apply (more classes, no C compiler)."""
    M = _classes_used(N, characteristic_classes(plant.lam, plant.mu))
    if M > 2:
        return None
    fine = _solver(plant, N, kernel_form, "compiled", cache_dir)
    half = _solver(plant, N // 2, kernel_form, "compiled", cache_dir)
    x = fine.x
    c, ch = _checked_pair(fine, half, plant.sample(x), plant.r, copy=False)
    pool = shared_pool(N)
    out = pool.take(2) if pool is not None else flat_buffers(N, 2)
    pad = pool is None or not all(pool.padded(o) for o in out)
    res = march_extrapolated(fine.scheme, half.scheme, c, plant.r, M, out, pad=pad)
    if res is None:
        return None
    if pool is not None:
        for o in out:
            pool.mark_padded(o)
    last, hlast = res
    fine._check_finite(last, c, plant.r, None, 0.0)  # the unextrapolated rows, as the solves
    half._check_finite(hlast, ch, plant.r, None, 0.0)
    return RichardsonKernelSolution(x=x, Ku=triangle_view(out[0], N),
                                    Km=triangle_view(out[1], N), plant=plant,
                                    kernel_form=kernel_form, backend="compiled",
                                    extrapolated=True, error_estimate=None)


def extrapolated_gains(solver: KernelSolver, c: NDArray[np.float64], r: float
                       ) -> list[NDArray[np.float64]]:
    r"""Richardson-extrapolated control gains ``K(1, xi_j)`` from grids ``N`` and ``N/2``: the
    last row of ``solve_kernels(..., extrapolate=True)`` (equal to it bit for bit) without the
    triangles.

    For at most two characteristic classes (``lam = mu`` or a fractional ``lam/mu``) with the
    compiled backend, the extrapolation at ``x = 1`` needs only the last rows of the two grids
    (the class terms of the last coarse row come from that row alone), so this marches both
    grids storing only their last rows (:func:`._march.march_c`) and corrects the last row
    (:func:`._march.extrapolate_last_row`): about 1.25 gain solves. Otherwise (more classes,
    the numpy backend, no C compiler) it extrapolates the full triangles and returns their
    last rows.

    Parameters
    ----------
    solver : KernelSolver
        Grid ``N`` (even, >= 4), backend and kernel form.
    c : ndarray, shape (4, N+1)
        ``c1 .. c4`` on the grid (1/s); grid ``N/2`` takes every second sample.
    r : float

    Returns
    -------
    list of ndarray, each (N+1,)
        ``[Ku(1, xi_j), Km(1, xi_j)]``, extrapolated (fourth order for integer ``lam/mu``,
        third otherwise; see the module docstring).
    """
    N = solver.N
    check_richardson_grid(N, True, False)
    half = _cached_solver(solver.lam, solver.mu, N // 2, solver.kernel_form, solver.backend,
                          solver.cache_dir)
    M = _classes_used(N, characteristic_classes(solver.lam, solver.mu))
    c, ch = _checked_pair(solver, half, c, r)
    if solver.backend == "compiled" and M <= 2:
        last, hlast = march_c(solver.scheme, c, r, None), march_c(half.scheme, ch, r, None)
        if last is not None and hlast is not None:
            solver._check_finite(last, c, r, None, 0.0)
            half._check_finite(hlast, ch, r, None, 0.0)
            rows = [extrapolate_last_row(N, M, f, h) for f, h in zip(last, hlast, strict=True)]
            return [row[::-1].copy() for row in rows if row is not None]
    F, H = solver.triangle(c, r), half.triangle(ch, r)
    return [extrapolate_kernel(K, Kh, M)[-1].copy() for K, Kh in zip(F, H, strict=True)]
