r"""The upper estimates of K-bar and L-bar that need no search: the Gronwall bound along the
characteristics (upper estimate 1), the majorant kernel (2), the exponentially weighted majorant
(3) and the inverse kernels' majorant. The derivations are in the docstring of
:mod:`hyperno.verify._bounds`, which combines them with the lower estimates."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from hyperno._validation import check_int
from hyperno.discretize import (
    KernelSolution,
    inverse_kernels,
    solve_kernels,
)
from hyperno.symbolic import Plant2x2

from ._parameter_set import ParameterSet, ParameterSetError

log = logging.getLogger(__name__)


def gronwall_kernel_bound(pset: ParameterSet) -> tuple[float, float]:
    r"""Upper estimate 1 (module docstring): ``(sup |Ku|, sup |Km|)`` bounds from
    :math:`\bar c_i, \bar r, \lambda, \mu` alone, :math:`z(1) = e^{P} (a, 0)`."""
    lam, mu = pset.lam, pset.mu
    c1, c2, c3, c4 = pset.c_bounds
    a = c3 / (lam + mu)
    rho = lam * pset.r_bound / mu
    P = np.array([[c1 + c4 + c3 * rho, c3], [c2 + 2 * c4 * rho, 2 * c4]]) / mu
    y, i_psi = expm(P) @ np.array([a, 0.0])
    return float(y), float(rho * y + i_psi)


def majorant_plant(pset: ParameterSet) -> Plant2x2:
    """The plant whose kernels are ``(U-bar, -M-bar)`` of upper estimate 2."""
    c1, c2, c3, c4 = pset.c_bounds
    beta = pset.slope_bounds[3] if c4 > 0 else 0.0
    return Plant2x2(lam=pset.lam, mu=pset.mu, c1=lambda s: c1 + c4 - beta * np.asarray(s),
                    c2=-c2, c3=-c3, c4=lambda s: -beta * np.asarray(s), r=-pset.r_bound)


def _sup_with_error(sol: KernelSolution) -> tuple[float, float, float, float]:
    """``(sup|Ku|, sup|Km|, err_u, err_m)`` of a Richardson solution."""
    est = sol.error_estimate  # type: ignore[attr-defined]
    return (float(np.nanmax(np.abs(sol.Ku))), float(np.nanmax(np.abs(sol.Km))),
            est.Ku, est.Km)


def weighted_majorant_plant(pset: ParameterSet) -> Plant2x2:
    """The plant of upper estimate 3, whose kernels times ``exp(2 c4-bar x / mu)`` majorize."""
    c1, c2, c3, c4 = pset.c_bounds
    return Plant2x2(lam=pset.lam, mu=pset.mu, c1=c1 - c4, c2=-c2, c3=-c3, c4=0.0,
                    r=-pset.r_bound)


def inverse_majorant_plant(pset: ParameterSet) -> Plant2x2:
    """The constant plant whose inverse kernels ``(L^u, L^m)`` majorize ``(|L^u|,
    e^{-2 c4-bar x / mu} |L^m|)`` over the set (module docstring, L-bar upper estimate)."""
    c1, c2, c3, c4 = pset.c_bounds
    return Plant2x2(lam=pset.lam, mu=pset.mu, c1=c1 + c4, c2=c2, c3=-c3, c4=0.0,
                    r=pset.r_bound)


@dataclass(frozen=True, kw_only=True, eq=False)
class InverseMajorant:
    """Pointwise majorants ``|L^u| <= U``, ``|L^m| <= M`` of the inverse kernels over a set.

    Attributes
    ----------
    x : ndarray, shape (N+1,)
    U, M : ndarray, shape (N+1, N+1)
        The majorant on the ``N`` grid (NaN above the diagonal), without the error estimate.
    error : float
        Richardson estimate ``max |L_N - L_{N/2}| / 3`` of the grid error (weighted as ``M``).
    order : float
        Measured order ``log2`` of the ratio of the ``N/4 -> N/2`` and ``N/2 -> N`` changes.
    """

    x: NDArray[np.float64]
    U: NDArray[np.float64]
    M: NDArray[np.float64]
    error: float
    order: float

    @property
    def sup(self) -> float:
        """``max(U, M)`` plus the error estimate: the upper L-bar."""
        return float(max(np.nanmax(self.U), np.nanmax(self.M))) + self.error


def inverse_majorant(pset: ParameterSet, N: int = 200, backend: str = "compiled"
                     ) -> InverseMajorant:
    """The L-bar majorant of the module docstring: inverse kernels of
    :func:`inverse_majorant_plant` on ``N``, ``N/2`` and ``N/4`` (``N`` divisible by 4), the
    ``L^m`` one weighted by ``exp(2 c4-bar x / mu)``.

    Raises
    ------
    RuntimeError
        If the majorant's kernels are not non-negative (the majorant would be wrong) or not
        grid-converged at second order (measured order below 1.5).
    """
    N = check_int("N", N, low=8)
    if N % 4:
        raise ParameterSetError(f"N = {N} must be divisible by 4 (N/2 and N/4 grids).",
                                name="N", value=N, allowed="a multiple of 4, >= 8")
    plant = inverse_majorant_plant(pset)
    kappa = 2.0 * pset.c_bounds[3] / pset.mu
    levels = []
    for n in (N, N // 2, N // 4):
        sol = solve_kernels(plant, n, backend=backend)  # type: ignore[arg-type]
        Lu, Lm = inverse_kernels(sol)
        tol = 1e-9 * max(1.0, float(np.nanmax(np.abs(Lu))), float(np.nanmax(np.abs(Lm))))
        if np.nanmin(Lu) < -tol or np.nanmin(Lm) < -tol:
            raise RuntimeError("the inverse-kernel majorant is not non-negative; the majorant "
                               "is wrong.")
        levels.append((sol.x, Lu, np.exp(kappa * sol.x)[:, None] * Lm))
    (x, U, M), (_, U2, M2), (_, U4, M4) = levels
    d1 = max(np.nanmax(np.abs(U[::2, ::2] - U2)), np.nanmax(np.abs(M[::2, ::2] - M2)))
    d2 = max(np.nanmax(np.abs(U2[::2, ::2] - U4)), np.nanmax(np.abs(M2[::2, ::2] - M4)))
    order = math.log2(d2 / d1) if d1 > 0 and d2 > 0 else math.inf
    if not order >= 1.5:
        raise RuntimeError(f"the inverse-kernel majorant is not grid-converged at N = {N} "
                           f"(measured order {order:.2f} < 1.5); use a larger N.")
    return InverseMajorant(x=x, U=U, M=M, error=float(d1) / 3.0, order=order)


@dataclass(frozen=True, kw_only=True, eq=False)
class Majorant:
    """Pointwise majorants ``|Ku| <= U``, ``|Km| <= M`` on the grid ``x`` (NaN above the
    diagonal), with the solver's error estimate already added, and each method's sup."""

    x: NDArray[np.float64]
    U: NDArray[np.float64]
    M: NDArray[np.float64]
    sups: dict[str, float]

    @property
    def sup(self) -> float:
        return float(max(np.nanmax(self.U), np.nanmax(self.M)))


def _one_signed(sol: KernelSolution) -> None:
    tol = 1e-9 * max(1.0, float(np.nanmax(np.abs(sol.Ku))))
    if np.nanmin(sol.Ku) < -tol or np.nanmax(sol.Km) > tol:
        raise RuntimeError("the majorant kernels are not of one sign; the majorant is wrong.")


def majorant_kernels(pset: ParameterSet, N: int = 200, backend: str = "compiled") -> Majorant:
    """Upper estimates 2 and 3 (module docstring), point by point, and their minimum: each
    solved with ``extrapolate=True`` and raised by its Richardson error estimate."""
    opts = {"backend": backend, "extrapolate": True, "error_estimate": True}
    a = solve_kernels(majorant_plant(pset), N, **opts)  # type: ignore[arg-type]
    b = solve_kernels(weighted_majorant_plant(pset), N, **opts)  # type: ignore[arg-type]
    _one_signed(a)
    _one_signed(b)
    ea, eb = a.error_estimate, b.error_estimate  # type: ignore[attr-defined]
    w = np.exp(2.0 * pset.c_bounds[3] * a.x / pset.mu)[:, None]
    wmax = float(w[-1, 0])
    Ua, Ma = a.Ku + ea.Ku, -a.Km + ea.Km
    Ub, Mb = w * b.Ku + wmax * eb.Ku, -w * b.Km + wmax * eb.Km
    U, M = np.fmin(Ua, Ub), np.fmin(Ma, Mb)
    U[np.isnan(a.Ku)] = np.nan
    M[np.isnan(a.Km)] = np.nan
    sups = {"majorant (c4 slope)": float(max(np.nanmax(Ua), np.nanmax(Ma))),
            "majorant (exp weight)": float(max(np.nanmax(Ub), np.nanmax(Mb))),
            "majorant (pointwise min)": float(max(np.nanmax(U), np.nanmax(M)))}
    return Majorant(x=a.x, U=U, M=M, sups=sups)


