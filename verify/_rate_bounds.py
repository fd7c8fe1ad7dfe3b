r"""M_1..M_10: the operator norms of the kernel rate map (the time-differentiated kernel system,
corrected eq. B2a) over a parameter set, from below (sampled rate directions at the K-bar
maximizer and the other sampled plants) and from above (the majorant march of the rate system).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
from numpy.typing import NDArray

from hyperno._executor import run_tasks
from hyperno._validation import ParameterError
from hyperno.discretize import (
    KernelSolver,
    lagrange_weights,
)

from ._bounds import BoundEstimate, KernelBounds, LowerSearchOptions, RunOptions
from ._majorants import (
    weighted_majorant_plant,
)
from ._parameter_set import ParameterSet

log = logging.getLogger(__name__)


def _l2_weights(N: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Quadrature weights on [0, 1] (trapezoid, shape (N+1,)) and on the triangle (shape
    (N+1, N+1): h^2, halved on the diagonal and on xi = 0, zero above the diagonal)."""
    h = 1.0 / N
    wx = np.full(N + 1, h)
    wx[[0, -1]] *= 0.5
    wT = np.tri(N + 1) * h * h
    wT[np.diag_indices(N + 1)] *= 0.5
    wT[:, 0] *= 0.5
    return wx, wT


def sensitivity_norms(pset: ParameterSet, z: NDArray[np.float64], N: int = 24,
                      backend: str = "numpy") -> NDArray[np.float64]:
    r"""``M_1 .. M_10`` at one plant of the set: operator norms of the kernels' time derivative.

    By linearity of the time-differentiated kernel system (corrected eq. B2a,
    :meth:`KernelSolver.triangle` with rates), :math:`K_t = \sum_j J_j c_{j,t} + J_r \dot r`.
    ``M_j`` (``K^u``, j = 1..4), ``M_{5+j}`` (``K^m``) is the norm of :math:`J_j` from
    :math:`L^2(0, 1)` to :math:`L^2(\mathcal T)`, ``M_5``, ``M_10`` the :math:`L^2(\mathcal T)`
    norm of :math:`J_r` (per unit :math:`|\dot r|`); the norms by the quadrature of
    :func:`_l2_weights` on the ``N`` grid, the operator norm as the largest singular value of
    the weighted Jacobian, built column by column from unit rates.

    Returns
    -------
    ndarray, shape (10,)
    """
    solver = KernelSolver(pset.lam, pset.mu, N, backend=backend)  # type: ignore[arg-type]
    x = solver.x
    c, r = pset.coefficients(z, x), float(z[-1])
    wx, wT = _l2_weights(N)
    lower = np.tri(N + 1, dtype=bool)
    sw = np.sqrt(wT[lower])
    M = np.zeros(10)
    ct = np.zeros((4, N + 1))
    for j in range(4):
        cols_u, cols_m = [], []
        for m in range(N + 1):
            ct[:] = 0.0
            ct[j, m] = 1.0
            _, _, Kut, Kmt = solver.triangle(c, r, ct, 0.0)
            cols_u.append(Kut[lower] * sw / math.sqrt(wx[m]))
            cols_m.append(Kmt[lower] * sw / math.sqrt(wx[m]))
        M[j] = np.linalg.norm(np.array(cols_u).T, 2)
        M[5 + j] = np.linalg.norm(np.array(cols_m).T, 2)
    ct[:] = 0.0
    _, _, Kut, Kmt = solver.triangle(c, r, ct, 1.0)
    M[4] = float(np.sqrt(np.sum(wT[lower] * Kut[lower] ** 2)))
    M[9] = float(np.sqrt(np.sum(wT[lower] * Kmt[lower] ** 2)))
    return M


def sensitivity_bounds(pset: ParameterSet, bounds: KernelBounds, options: LowerSearchOptions
                       | None = None, N: int = 24, extra_samples: int = 4, *,
                       run: RunOptions | None = None) -> list[BoundEstimate]:
    """``M_1 .. M_10`` over the set: lower estimates, the largest :func:`sensitivity_norms` over
    the K-bar maximizer and ``extra_samples`` random samples (one task each on the executor
    ``run``); upper estimates from :func:`sensitivity_upper`."""
    opts = options or LowerSearchOptions()
    run = run or RunOptions()
    t0 = time.perf_counter()
    rng = np.random.default_rng(opts.seed + 1)
    Z = [bounds.maximizer, *pset.sample(rng, extra_samples)]
    best = np.zeros(10)
    for _, Mz in run_tasks(sensitivity_norms, [(pset, z, N, "numpy") for z in Z],
                           workers=run.workers, scheduler=run.scheduler,
                           progress="M_j samples" if run.progress else None):
        best = np.maximum(best, Mz)
    up = sensitivity_upper(pset, N)
    secs = time.perf_counter() - t0
    names = [f"M_{k + 1}" for k in range(10)]
    out = []
    for nm, v, u in zip(names, best, up, strict=True):
        have = bool(np.isfinite(u))
        out.append(BoundEstimate(
            name=nm, lower=float(v), upper=float(u) if have else math.inf,
            uppers={"weighted majorant rate map": float(u)} if have else {},
            lower_method=f"max over {len(Z)} plants (K-bar maximizer and samples)",
            upper_method="weighted majorant rate map" if have else "not computed",
            seconds=secs / 10, converged=False,
            notes=f"L2(0,1) -> L2(triangle) operator norm at N = {N} (B2a)",
            failure="lower by sampling only, no maximization"))
    return out


def _lagrange_rows(t: NDArray[np.float64], last: int, npts: int
                   ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Nodes (shape (len(t), k)) among ``0..last`` nearest the fractional indices ``t`` and
    the Lagrange weights there, ``k = min(npts, last + 1)``."""
    k = min(npts, last + 1)
    base = np.clip(np.floor(t).astype(np.int64) - (k - 1) // 2, 0, last + 1 - k)
    nodes = base[:, None] + np.arange(k)[None, :]
    return nodes, lagrange_weights(nodes, t)


def majorant_march(lam: float, mu: float, coef: tuple[float, float, float, float],
                   rho: float, S_u: NDArray[np.float64], S_m: NDArray[np.float64],
                   diag: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Second-order characteristic march of a constant-coefficient Goursat system with given
    sources, batched:

    .. math::

        \mu V_x - \lambda V_\xi = a V + b W + S_u, \qquad
        \mu (W_x + W_\xi) = g V + d W + S_m, \qquad
        V(x, x) = v_d, \quad W(x, 0) = \rho V(x, 0).

    The rate systems of :func:`sensitivity_upper` need sources the kernel scheme cannot form
    (:math:`(|c_{4t}(\xi)| + |c_{4t}(x)|)\bar M`). Each point is reached by the trapezoid rule
    along its characteristics, implicit in the new point (a 2x2 solve), from the previous row
    (``W`` at the node ``(i-1, j-1)``; ``V`` at the foot ``xi_j + h lam/mu``, by three-point
    Lagrange interpolation of ``V + h F_u/(2 mu)``) or, within one step of the diagonal, from
    the diagonal point :math:`p = (\lambda x + \mu\xi)/(\lambda + \mu)` (``W`` on the
    diagonal marched along it first, interpolated at ``p`` by four points). Checked against
    the compiled scheme's rate map where both apply (``tests/test_bounds.py``).

    Parameters
    ----------
    lam, mu : float
        Transport speeds (1/s).
    coef : (a, b, g, d)
        Constant coefficients (1/s).
    rho : float
    S_u, S_m : ndarray, shape (B, N+1, N+1)
        Sources ``S[b, i, j]`` at ``(x_i, xi_j)``, ``j <= i`` (1/s times the unknowns' unit).
    diag : float
        :math:`v_d`.

    Returns
    -------
    (V, W) : ndarrays, shape (B, N+1, N+1)
        NaN above the diagonal.
    """
    S_u = np.asarray(S_u, dtype=np.float64)
    S_m = np.asarray(S_m, dtype=np.float64)
    if S_u.ndim != 3 or S_u.shape[1] != S_u.shape[2] or S_u.shape[1] < 3 \
            or S_m.shape != S_u.shape:
        raise ParameterError(f"S_u and S_m must have one shape (B, N+1, N+1) with N >= 2; got "
                             f"{S_u.shape} and {S_m.shape}.", name="S_u", value=S_u.shape,
                             allowed="shape (B, N+1, N+1), the same for S_m")
    if not (np.isfinite(S_u[:, np.tri(S_u.shape[1], dtype=bool)]).all()
            and np.isfinite(S_m[:, np.tri(S_m.shape[1], dtype=bool)]).all()):
        raise ParameterError("S_u and S_m must be finite on and below the diagonal.",
                             name="S_u", value="non-finite", allowed="finite entries")
    Bn, n, _ = S_u.shape
    N = n - 1
    h, theta = 1.0 / N, lam / mu
    q = h / (2.0 * mu)
    a, b, g, d = coef
    V = np.zeros((Bn, n, n))
    W = np.zeros((Bn, n, n))
    idx = np.arange(n)
    V[:, idx, idx] = diag
    # W along the diagonal (a characteristic of W), implicit trapezoid
    W[:, 0, 0] = rho * diag
    for i in range(1, n):
        Fp = g * diag + d * W[:, i - 1, i - 1] + S_m[:, i - 1, i - 1]
        W[:, i, i] = (W[:, i - 1, i - 1] + q * (Fp + g * diag + S_m[:, i, i])) / (1 - q * d)
    for i in range(1, n):
        j = np.arange(i)
        t = j + theta
        inner = t <= i - 1 + 1e-12
        A = np.empty((Bn, i))
        qv = np.full(i, q)
        if inner.any():
            G = V[:, i - 1, :i] + q * (a * V[:, i - 1, :i] + b * W[:, i - 1, :i]
                                       + S_u[:, i - 1, :i])
            nodes, wts = _lagrange_rows(t[inner], i - 1, 3)
            A[:, inner] = (G[:, nodes] * wts[None]).sum(axis=-1)
        near = ~inner
        if near.any():
            P = (theta * i + j[near]) / (1.0 + theta)  # diagonal point, in grid units
            ell = (i - P) * h  # x-length of the step from the diagonal
            nodes, wts = _lagrange_rows(P, i, 4)
            Wd = (W[:, nodes, nodes] * wts[None]).sum(axis=-1)
            Sd = (S_u[:, nodes, nodes] * wts[None]).sum(axis=-1)
            qq = ell / (2.0 * mu)
            A[:, near] = diag + qq * (a * diag + b * Wd + Sd)
            qv[near] = qq
        # implicit 2x2 at the new points: rows (V eq; W eq or the boundary condition)
        a11, a12 = 1 - qv * a, -qv * b
        r1 = A + qv * S_u[:, i, :i]
        a21 = np.full(i, -q * g)
        a22 = np.full(i, 1 - q * d)
        r2 = np.zeros((Bn, i))
        if i > 1:
            jj = j[1:]
            Vp, Wp = V[:, i - 1, jj - 1], W[:, i - 1, jj - 1]
            r2[:, 1:] = Wp + q * (g * Vp + d * Wp + S_m[:, i - 1, jj - 1]) + q * S_m[:, i, jj]
        a21[0], a22[0] = -rho, 1.0
        det = a11 * a22 - a12 * a21
        V[:, i, :i] = (r1 * a22 - a12 * r2) / det
        W[:, i, :i] = (a11 * r2 - a21 * r1) / det
    upper = ~np.tri(n, dtype=bool)
    V[:, upper] = np.nan
    W[:, upper] = np.nan
    return V, W


def sensitivity_upper(pset: ParameterSet, N: int = 24) -> NDArray[np.float64]:
    r"""Upper estimates of ``M_1 .. M_10``.

    The time-differentiated kernels solve the kernel system with the same coefficients, the
    sources :math:`(c_{1t}(\xi) - c_{4t}(x))K^u + c_{3t}(\xi)K^m`,
    :math:`c_{2t}(\xi)K^u + (c_{4t}(\xi) - c_{4t}(x))K^m`, the diagonal data
    :math:`-c_{3t}/(\lambda+\mu)` and the boundary term :math:`(\lambda\dot r/\mu)K^u(x, 0)`.
    Bounding :math:`|K|` by the exponentially weighted majorant (upper estimate 3) and every
    coefficient by its majorant, :math:`|K_t| \le e^{\kappa x/\mu} G_j |c_{j,t}|` point by
    point, where :math:`G_j` is the (entrywise non-negative) rate map of the plant
    :math:`\tilde P` of :func:`weighted_majorant_plant` in the direction
    :math:`c_{1t} = |c_{1t}|`, :math:`c_{2t} = -|c_{2t}|`, :math:`c_{3t} = -|c_{3t}|`,
    :math:`\dot r = -|\dot r|` (the signs that make every source and datum of
    :math:`(K^u_t, -K^m_t)` non-negative). So :math:`\|K_t\| \le \|e^{\kappa x/\mu}G_j\|\,
    \|c_{j,t}\|`, the operator norm computed as in :func:`sensitivity_norms` (from the discrete
    rate map, whose near-diagonal interpolation has small negative weights, so it approximates
    the non-negative continuous map to the grid's accuracy). For ``c4`` the rate enters the
    :math:`K^u` equation as :math:`-c_{4t}(x) K^u` and the :math:`K^m` equation as
    :math:`(c_{4t}(\xi) - c_{4t}(x)) K^m`, which no signed direction of :math:`\tilde P`
    majorizes; after the weight the sources are bounded by :math:`|c_{4t}(x)|\tilde U` and
    :math:`(|c_{4t}(\xi)| + |c_{4t}(x)|)\tilde M`, and the (linear, non-negative) map from
    :math:`|c_{4t}|` to the solution of :math:`\tilde P`'s rate system with those sources is
    computed by :func:`majorant_march`, one unit rate per grid point; the weighted operator
    norm of its absolute values bounds ``M_4`` (``K^u``) and ``M_9`` (``K^m``).

    All of these are computed on the ``N`` grid and are not grid-converged for large sets
    (for ``paper-2x2`` the rate kernels fall by ~1.8x from N = 24 to 96; coarse grids
    overestimate them there).
    """
    P = weighted_majorant_plant(pset)
    solver = KernelSolver(pset.lam, pset.mu, N, backend="numpy")
    x = solver.x
    c = P.sample(x)
    w = np.exp(2.0 * pset.c_bounds[3] * x / pset.mu)[:, None]
    wx, wT = _l2_weights(N)
    lower = np.tri(N + 1, dtype=bool)
    sw = np.sqrt(wT[lower])
    M = np.full(10, np.nan)
    signs = {0: 1.0, 1: -1.0, 2: -1.0}
    ct = np.zeros((4, N + 1))
    for j, sg in signs.items():  # the sign convention: a constant rate gives one-signed K_t
        ct[:] = 0.0
        ct[j] = sg
        _, _, Vu, Vm = solver.triangle(c, P.r, ct, 0.0)
        if np.nanmin(Vu) < 0 or np.nanmax(Vm) > 0:
            raise RuntimeError("the rate majorant is not of one sign; the majorant is wrong.")
    for j, sg in signs.items():
        cols_u, cols_m = [], []
        for m in range(N + 1):
            ct[:] = 0.0
            ct[j, m] = sg
            _, _, Vu, Vm = solver.triangle(c, P.r, ct, 0.0)
            cols_u.append((w * Vu)[lower] * sw / math.sqrt(wx[m]))
            cols_m.append((-w * Vm)[lower] * sw / math.sqrt(wx[m]))
        M[j] = np.linalg.norm(np.array(cols_u).T, 2)
        M[5 + j] = np.linalg.norm(np.array(cols_m).T, 2)
    ct[:] = 0.0
    Ut, Mt, Vu, Vm = solver.triangle(c, P.r, ct, -1.0)
    M[4] = float(np.sqrt(np.sum(wT[lower] * (w * Vu)[lower] ** 2)))
    M[9] = float(np.sqrt(np.sum(wT[lower] * (w * Vm)[lower] ** 2)))
    # c4: the majorant sources |c4t(x)| U and (|c4t(xi)| + |c4t(x)|) M, one unit rate per grid
    # point, by the majorant march (the rate map cannot form them)
    U, Mm = np.where(lower, Ut, 0.0), np.where(lower, -Mt, 0.0)
    E = np.eye(N + 1)  # E[b] = unit rate at x_b
    S_u = E[:, :, None] * U[None]
    S_m = (E[:, None, :] + E[:, :, None]) * Mm[None]
    c1b, c2b, c3b, c4b = pset.c_bounds
    Vu4, Vm4 = majorant_march(pset.lam, pset.mu, (c1b - c4b, c3b, c2b, 0.0),
                              pset.lam * pset.r_bound / pset.mu, S_u, S_m)
    # the sign convention: a constant rate gives a non-negative majorant. A unit rate at one
    # grid point can give small negative values next to it (the three-point interpolation of
    # the K^u feet has a negative weight), which the continuous map does not have; the norm is
    # taken of |V|, which can only raise it (||A|| <= || |A| ||)
    tol = 1e-9 * max(float(np.nanmax(Vu4.sum(axis=0))), float(np.nanmax(Vm4.sum(axis=0))), 1.0)
    if np.nanmin(Vu4.sum(axis=0)) < -tol or np.nanmin(Vm4.sum(axis=0)) < -tol:
        raise RuntimeError("the c4 rate majorant is not non-negative; the majorant is wrong.")
    cols_u = [np.abs(w * Vu4[m])[lower] * sw / math.sqrt(wx[m]) for m in range(N + 1)]
    cols_m = [np.abs(w * Vm4[m])[lower] * sw / math.sqrt(wx[m]) for m in range(N + 1)]
    M[3] = np.linalg.norm(np.array(cols_u).T, 2)
    M[8] = np.linalg.norm(np.array(cols_m).T, 2)
    return M
