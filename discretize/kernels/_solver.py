"""Public kernel solvers: backstepping kernels, their time derivative and the inverse kernels."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_choice, check_finite
from hyperno.symbolic import (
    KernelForm,
    ParameterRates,
    Plant2x2,
    check_kernel_form,
)

from ._compiled import CompiledKernelFunctions, shared_pool
from ._goursat import (
    GoursatScheme,
    check_flat_buffers,
    check_grid_size,
    flat_buffers,
    march_numpy,
)
from ._march import march_c

Backend = Literal["compiled", "numpy"]
BACKENDS: tuple[str, ...] = ("compiled", "numpy")


class KernelOverflowError(ParameterError):
    """The kernels cannot be computed in double precision for these coefficients and ``r``
    (they overflow, or the implicit step is singular); the message names ``r``, the largest
    ``|c_i|`` (and the rates) and the remedy."""


DET_LIMIT = 1e300
"""Largest allowed bound on the determinant of the scheme's 2x2 implicit solve (see
:meth:`KernelSolver._check_scale`); beyond it ``1 / det`` could round to zero and hide an
overflow."""


def check_backend(backend: str) -> Backend:
    """Return ``backend`` if known, else raise a
    :class:`~hyperno._validation.ParameterError` naming the choices."""
    return check_choice("backend", backend, BACKENDS)  # type: ignore[return-value]


def triangle_view(flat: NDArray[np.float64], N: int) -> NDArray[np.float64]:
    """Zero-copy read-only view ``K[i, j]``, shape (N+1, N+1), of rows in storage order.

    ``flat`` holds ``N`` NaN followed by the rows, row ``i`` holding ``K(x_i, xi_{i-k})`` at
    position ``k`` and NaN past its end. So ``K[i, j] = flat[N + i (N + 2) - j]``, a view with
    strides ``(N + 2, -1)``; above the diagonal it reads the NaN padding of the previous row
    (or, in row 0, the leading NaN).
    """
    n = N + 1
    if flat.shape != (N + n * n,):
        raise ParameterError(f"flat must be a flat array of {N + n * n} values for N = {N}; got "
                             f"shape {flat.shape}.", name="flat", value=flat.shape,
                             allowed=f"shape ({N + n * n},)")
    s = flat.strides[0]
    return as_strided(flat[N:], shape=(n, n), strides=((n + 1) * s, -s), writeable=False)


@functools.lru_cache(maxsize=16)
def _compiled(lam: float, mu: float, N: int, form: str, with_rates: bool,
              cache_dir: str | None) -> CompiledKernelFunctions:
    scheme = GoursatScheme(lam, mu, N, form)  # type: ignore[arg-type]
    return CompiledKernelFunctions(scheme, with_rates, Path(cache_dir) if cache_dir else None)


def _march_triangle(scheme: GoursatScheme, c: NDArray[np.float64], r: float,
                    out: list[NDArray[np.float64]] | None) -> list[NDArray[np.float64]] | None:
    """The plain triangle by the C march (:mod:`._march`) into ``out`` (checked) or pooled
    buffers (:func:`._compiled.shared_pool`; padding written only where not already there);
    None if the C march is not available."""
    N = scheme.N
    pool = shared_pool(N) if out is None else None
    if out is None:
        bufs = pool.take(2) if pool is not None else flat_buffers(N, 2)
    else:
        check_flat_buffers(out, N, 2)
        bufs = out
    pad = pool is None or not all(pool.padded(b) for b in bufs)
    if march_c(scheme, c, r, bufs, pad=pad) is None:
        return None
    if pool is not None:
        for b in bufs:
            pool.mark_padded(b)
    return bufs


@functools.lru_cache(maxsize=16)
def _zeros(n: int) -> NDArray[np.float64]:
    z = np.zeros(n)
    z.setflags(write=False)
    return z


@functools.lru_cache(maxsize=16)
def _scheme(lam: float, mu: float, N: int, form: str) -> GoursatScheme:
    return GoursatScheme(lam, mu, N, form)  # type: ignore[arg-type]


@dataclass(frozen=True)
class KernelSolver:
    """Exact kernel solver for fixed ``(lam, mu, N)``; the coefficients and ``r`` vary per call.

    Compiled Functions are built once per solver (and cached on disk across processes).

    Parameters
    ----------
    lam, mu : float
        Transport speeds (> 0).
    N : int
        Number of grid intervals (>= 2).
    kernel_form : {"corrected", "as_printed"}
    backend : {"compiled", "numpy"}
    cache_dir : path, optional
        Directory of compiled libraries.
    """

    lam: float
    mu: float
    N: int
    kernel_form: KernelForm = "corrected"
    backend: Backend = "compiled"
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        Plant2x2(lam=self.lam, mu=self.mu)  # validates lam, mu
        object.__setattr__(self, "N", check_grid_size(self.N))
        check_kernel_form(self.kernel_form)
        check_backend(self.backend)
        if self.cache_dir is not None:
            object.__setattr__(self, "cache_dir", str(self.cache_dir))

    @property
    def x(self) -> NDArray[np.float64]:
        """Grid ``x_i = i / N``, shape (N+1,)."""
        return np.arange(self.N + 1) / self.N

    @property
    def scheme(self) -> GoursatScheme:
        return _scheme(float(self.lam), float(self.mu), self.N, self.kernel_form)

    def _functions(self, with_rates: bool) -> CompiledKernelFunctions:
        return _compiled(float(self.lam), float(self.mu), self.N, self.kernel_form, with_rates,
                         self.cache_dir)

    def triangle(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None = None,
                 r_t: float = 0.0, out: list[NDArray[np.float64]] | None = None
                 ) -> list[NDArray[np.float64]]:
        """Kernel matrices ``K[i, j]`` (views, NaN above the diagonal) from sampled coefficients.

        Parameters
        ----------
        c : ndarray, shape (4, N+1)
            ``c1 .. c4`` on the grid (1/s).
        r : float
        ct : ndarray, shape (4, N+1), optional
            Coefficient rates; adds the time-differentiated kernels to the result.
        r_t : float
        out : list of ndarray, optional
            Buffers from :meth:`output_buffers` to write into (compiled backend); the returned
            views then alias ``out``. Without it, large results go into pooled arrays that are
            recycled once the previous result is dropped, which saves the first touch of new
            pages (16 MB per solve at N = 1000) in a loop too.

        Returns
        -------
        list of ndarray, each (N+1, N+1)
            ``[Ku, Km]`` or ``[Ku, Km, Ku_t, Km_t]``.
        """
        with_rates = ct is not None
        c, ct = self._check_inputs(c, r, ct, r_t)
        if self.backend == "compiled":
            flat = None if with_rates else _march_triangle(self.scheme, c, r, out)
            if flat is None:
                flat = self._functions(with_rates).triangle(c, r, ct, r_t, out)
        else:
            if out is not None:
                raise ParameterError("out is supported by the compiled backend only; leave it "
                                     "out with backend = 'numpy'.", name="out", value=out,
                                     allowed="None with backend = 'numpy'")
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                flat, _ = march_numpy(self.scheme, c, r, ct, r_t)
        n = self.N + 1
        # The last row is non-finite whenever any entry is (see _check_finite): n, not n^2, reads.
        self._check_finite([f[-n:] for f in flat], c, r, ct, r_t)
        return [triangle_view(f, self.N) for f in flat]

    def output_buffers(self, with_rates: bool = False) -> list[NDArray[np.float64]]:
        """Reusable output buffers for :meth:`triangle` (``out=``)."""
        return flat_buffers(self.N, 4 if with_rates else 2)

    def _check_inputs(self, c: object, r: float, ct: object, r_t: float
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Coefficient samples as float arrays of shape (4, N+1); raise on bad shapes or values."""
        out = []
        c_sq = 0.0
        for name, v in (("c", c), ("ct", ct)):
            if v is None:
                out.append(None)
                continue
            arr = np.asarray(v, dtype=np.float64)
            if arr.shape != (4, self.N + 1):
                raise ParameterError(f"{name} must have shape (4, {self.N + 1}) (c1..c4 on the "
                                     f"grid); got {arr.shape}.", name=name, value=arr.shape,
                                     allowed=f"shape (4, {self.N + 1})")
            flat = arr.ravel()
            # one pass (vdot: BLAS, no overflow warning): finite iff all entries are finite and
            # below ~1e154
            sq = float(np.vdot(flat, flat))
            if not math.isfinite(sq) and not np.isfinite(arr).all():
                bad = arr.flat[int(np.flatnonzero(~np.isfinite(arr))[0])]
                raise ParameterError(f"{name} must be finite; it holds {bad!r}.", name=name,
                                     value=bad, allowed="finite entries")
            if name == "c":
                c_sq = sq
            out.append(arr)
        if not np.isfinite(r) or not np.isfinite(r_t):
            check_finite("r", r)
            check_finite("r_t", r_t)
        self._check_scale(c_sq, r, out[0], out[1], r_t)
        return out[0], out[1]

    def _det_bound(self, M: tuple[float, float, float, float], r: float) -> float:
        """Bound on ``|det|`` of the implicit step from bounds ``M`` on ``|c1| .. |c4|``."""
        M1, M2, M3, M4 = M
        q = 0.5 / (self.N * self.mu)
        return ((1 + 2 * q * (M1 + M4)) * (1 + 2 * q * M4)
                + 2 * q * M3 * max(q * M2, self.lam * abs(r) / self.mu))

    def _check_scale(self, c_sq: float, r: float, c: NDArray[np.float64],
                     ct: NDArray[np.float64] | None, r_t: float) -> None:
        r"""Raise :class:`KernelOverflowError` if the scheme's 2x2 implicit solve could overflow.

        Each grid point solves :math:`[a_{11}\ a_{12}; a_{21}\ a_{22}]` with
        :math:`|a_{11}| \le 1 + 2q(M_1 + M_4)`, :math:`|a_{22}| \le 1 + 2 q M_4`,
        :math:`|a_{12}| \le 2 q M_3`, :math:`|a_{21}| \le \max(q M_2, \lambda |r| / \mu)`
        (:math:`q = h / (2\mu)`, :math:`M_i = \max |c_i|`, trapezoid weights at most 2). An
        overflowing determinant would make ``1 / det`` zero and the kernels finite but wrong:
        the one way a non-finite intermediate could vanish from the result, so it is excluded
        here, from the inputs. ``c_sq`` is :math:`\sum c^2`, whose root bounds every
        :math:`M_i`, so the common case costs no pass over ``c``; only if that crude bound is
        too large are the :math:`M_i` computed.
        """
        if math.isfinite(c_sq):
            M = math.sqrt(c_sq)
            if self._det_bound((M, M, M, M), r) <= DET_LIMIT:
                return
        c_max = np.abs(c).max(axis=1)
        bound = self._det_bound(tuple(float(v) for v in c_max), r)  # type: ignore[arg-type]
        if not bound <= DET_LIMIT:
            raise KernelOverflowError(self._overflow_message(
                c, r, ct, r_t, f"the implicit step's 2x2 determinant can reach {bound:.3g}, "
                f"beyond {DET_LIMIT:.0e}, so its inverse would underflow to zero"))

    def _overflow_message(self, c: NDArray[np.float64], r: float,
                          ct: NDArray[np.float64] | None, r_t: float, why: str) -> str:
        c_max = np.abs(c).max(axis=1)
        text = (f"kernels cannot be computed for r = {r:.6g} and max |c1..c4| = "
                f"({', '.join(f'{v:.3g}' for v in c_max)}) (lam = {self.lam:.6g}, "
                f"mu = {self.mu:.6g}, N = {self.N})")
        if ct is not None:
            ct_max = np.abs(ct).max(axis=1)
            text += (f" with rates r_t = {r_t:.6g}, max |c1_t..c4_t| = "
                     f"({', '.join(f'{v:.3g}' for v in ct_max)})")
        step = float(c_max.max()) / (self.N * self.mu)
        if step >= 1:
            fix = (f"h max|c| / mu = {step:.3g} >= 1 (too coarse a grid for such "
                   f"coefficients): use a finer grid (larger N) or smaller coefficients")
        else:
            fix = ("the kernels grow roughly like exp(max|c| / min(lam, mu)) and with "
                   "|r| lam / mu: use smaller coefficients or a smaller |r|")
        return f"{text}: {why}; {fix}."

    def _check_finite(self, rows: list[NDArray[np.float64]], c: NDArray[np.float64], r: float,
                      ct: NDArray[np.float64] | None, r_t: float) -> None:
        """Raise :class:`KernelOverflowError` unless every entry of ``rows`` is finite.

        ``rows`` are the last rows (x = 1) of the kernels. That suffices for the whole
        triangle: in the scheme's storage order (position ``k = i - j`` of row ``i``), ``Ku``
        and ``Km`` at position ``k <= i`` of row ``i < N`` enter ``Km`` at position ``k`` of row
        ``i + 1`` through ``B = Km + q F_m`` (``point_update``), which every position but the
        new row's boundary ``k = i + 1`` uses; a non-finite value stays non-finite under
        ``+``, ``-`` and ``*`` (``0 * inf`` is NaN), and the only division, ``1 / det``,
        depends on the coefficients alone and is guarded by :meth:`_check_scale`. So by
        induction a non-finite value anywhere reaches the last row (tests/test_kernels.py
        checks this against a full scan, for both backends).
        """
        z = _zeros(rows[0].size)
        total = 0.0
        for row in rows:
            total += np.vdot(row, z)  # 0 * inf and 0 * NaN are NaN: NaN iff an entry is
        if not math.isfinite(total):
            raise KernelOverflowError(self._overflow_message(
                c, r, ct, r_t, "they overflow double precision (inf or NaN)"))

    def gain(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None = None,
             r_t: float = 0.0) -> list[NDArray[np.float64]]:
        """Control gains ``K(1, xi_j)``: ``[Ku(1, .), Km(1, .)]`` (and rates), each (N+1,)."""
        with_rates = ct is not None
        c, ct = self._check_inputs(c, r, ct, r_t)
        if self.backend == "compiled":
            gains = self._functions(with_rates).gain(c, r, ct, r_t)
        else:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                _, last = march_numpy(self.scheme, c, r, ct, r_t)
            gains = [row[::-1].copy() for row in last]
        self._check_finite(gains, c, r, ct, r_t)
        return gains


@dataclass(frozen=True, eq=False)
class KernelSolution:
    """Backstepping kernels on the triangle grid.

    Attributes
    ----------
    x : ndarray, shape (N+1,)
        Grid ``x_i = i/N`` of the unit interval.
    Ku, Km : ndarray, shape (N+1, N+1)
        ``K[i, j] = K(x_i, xi_j)`` for ``j <= i``, NaN above the diagonal (read-only views).
    plant : Plant2x2
    kernel_form : str
    backend : str
    """

    x: NDArray[np.float64]
    Ku: NDArray[np.float64]
    Km: NDArray[np.float64]
    plant: Plant2x2
    kernel_form: str
    backend: str

    @property
    def N(self) -> int:
        return self.x.size - 1

    @property
    def gains(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Ku(1, xi), Km(1, xi))``, each shape (N+1,)."""
        return self.Ku[-1].copy(), self.Km[-1].copy()


@dataclass(frozen=True, eq=False)
class KernelRateSolution(KernelSolution):
    """Kernels and their time derivative in the direction of given parameter rates.

    Attributes
    ----------
    Ku_t, Km_t : ndarray, shape (N+1, N+1)
        Time derivatives (1/s times the kernels' unit), NaN above the diagonal.
    rates : ParameterRates
    """

    Ku_t: NDArray[np.float64] = None  # type: ignore[assignment]
    Km_t: NDArray[np.float64] = None  # type: ignore[assignment]
    rates: ParameterRates | None = None


def _solver(plant: Plant2x2, N: int, kernel_form: str, backend: str,
            cache_dir: str | Path | None) -> KernelSolver:
    if not isinstance(plant, Plant2x2):
        raise TypeError(f"plant must be a Plant2x2; got {type(plant).__name__}.")
    key = (plant.lam, plant.mu, check_grid_size(N), kernel_form, backend,
           None if cache_dir is None else str(cache_dir))
    try:
        return _cached_solver(*key)
    except TypeError:  # an unhashable argument: KernelSolver names it
        return KernelSolver(*key)  # type: ignore[arg-type]


@functools.lru_cache(maxsize=64)
def _cached_solver(lam: float, mu: float, N: int, kernel_form: str, backend: str,
                   cache_dir: str | None) -> KernelSolver:
    """A :class:`KernelSolver` (frozen: one per arguments saves its validation, ~20 us, on
    every solve; a bad argument raises here, and nothing is cached)."""
    return KernelSolver(lam, mu, N, kernel_form, backend, cache_dir)  # type: ignore[arg-type]


def solve_plain(plant: Plant2x2, N: int, *, kernel_form: KernelForm = "corrected",
                backend: Backend = "compiled", cache_dir: str | Path | None = None
                ) -> KernelSolution:
    """The kernels of ``plant`` on the grid ``x_i = i / N`` by one run of the scheme: what
    :func:`~hyperno.discretize.solve_kernels` returns without ``extrapolate`` or
    ``error_estimate`` (the Richardson layer calls it on each of its grids)."""
    solver = _solver(plant, N, kernel_form, backend, cache_dir)
    x = solver.x
    Ku, Km = solver.triangle(plant.sample(x), plant.r)
    return KernelSolution(x=x, Ku=Ku, Km=Km, plant=plant, kernel_form=kernel_form, backend=backend)


def solve_kernel_rates(plant: Plant2x2, rates: ParameterRates, N: int, *,
                       kernel_form: KernelForm = "corrected", backend: Backend = "compiled",
                       cache_dir: str | Path | None = None) -> KernelRateSolution:
    r"""Kernels and their time derivatives, solving the corrected eq. (B2a) directly.

    .. math::

        \mu K^u_{tx} - \lambda K^u_{t\xi} = (c_1(\xi) - c_4(x)) K^u_t + c_3(\xi) K^m_t
            + (c_{1t}(\xi) - c_{4t}(x)) K^u + c_{3t}(\xi) K^m,

        \mu K^m_{tx} + \mu K^m_{t\xi} = c_2(\xi) K^u_t + (c_4(\xi) - c_4(x)) K^m_t
            + c_{2t}(\xi) K^u + (c_{4t}(\xi) - c_{4t}(x)) K^m,

        K^u_t(x, x) = -\frac{c_{3t}(x)}{\lambda + \mu}, \qquad
        K^m_t(x, 0) = \frac{\lambda r}{\mu} K^u_t(x, 0) + \frac{\lambda \dot r}{\mu} K^u(x, 0).

    Parameters are those of :func:`solve_kernels` plus ``rates``; returns a
    :class:`KernelRateSolution`.
    """
    if not isinstance(rates, ParameterRates):
        raise TypeError(f"rates must be a ParameterRates; got {type(rates).__name__}.")
    solver = _solver(plant, N, kernel_form, backend, cache_dir)
    x = solver.x
    Ku, Km, Kut, Kmt = solver.triangle(plant.sample(x), plant.r, rates.sample(x), rates.r_t)
    return KernelRateSolution(x=x, Ku=Ku, Km=Km, plant=plant, kernel_form=kernel_form,
                              backend=backend, Ku_t=Kut, Km_t=Kmt, rates=rates)


def apply_volterra(K: NDArray[np.float64], f: NDArray[np.float64]) -> NDArray[np.float64]:
    r"""Trapezoidal :math:`\int_0^{x_i} K(x_i, \xi) f(\xi) d\xi` for every grid point.

    Parameters
    ----------
    K : ndarray, shape (N+1, N+1)
        Kernel ``K[i, j]``, used for ``j <= i`` only.
    f : ndarray, shape (N+1,) or (N+1, m)
        Function values on the grid.

    Returns
    -------
    ndarray, shape of ``f``
    """
    N = K.shape[0] - 1
    h = 1.0 / N
    W = np.where(np.tri(N + 1, dtype=bool), K, 0.0) * h
    W[:, 0] *= 0.5
    W[np.diag_indices(N + 1)] *= 0.5
    W[0, 0] = 0.0
    return W @ f


def inverse_kernels(sol: KernelSolution) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Kernels of the inverse backstepping transformation.

    With :math:`z = \hat m - \int_0^x K^u \hat u - \int_0^x K^m \hat m`, the inverse
    :math:`\hat m = z + \int_0^x L^u w + \int_0^x L^m z` has the resolvent kernels

    .. math::

        L^u(x, \xi) = K^u(x, \xi) + \int_\xi^x K^m(x, s) L^u(s, \xi) ds, \qquad
        L^m(x, \xi) = K^m(x, \xi) + \int_\xi^x K^m(x, s) L^m(s, \xi) ds,

    solved column by column with the trapezoidal rule (second order), all columns at once as one
    lower-triangular system.

    Returns
    -------
    (Lu, Lm) : ndarrays, shape (N+1, N+1)
        NaN above the diagonal.
    """
    N = sol.N
    h = 1.0 / N
    lower = np.tri(N + 1, dtype=bool)
    Ku = np.where(lower, sol.Ku, 0.0)
    Km = np.where(lower, sol.Km, 0.0)
    W = h * Km
    W[np.diag_indices(N + 1)] *= 0.5  # trapezoid end weight at s = x
    A = np.eye(N + 1) - W
    out = []
    for K in (Ku, Km):
        # Lower end s = xi has weight h/2 and L(xi, xi) = K(xi, xi): move it to the right side.
        rhs = K - 0.5 * h * Km * np.diag(K)[None, :]
        from scipy.linalg import solve_triangular  # not at import: scipy.linalg takes ~0.5 s

        L = solve_triangular(A, rhs, lower=True, check_finite=False)
        out.append(np.where(lower, L, np.nan))
    return out[0], out[1]
