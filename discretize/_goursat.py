r"""A second-order characteristic scheme for the coupled Goursat kernel system.

The triangle :math:`0 \le \xi \le x \le 1` is marched row by row in :math:`x` on the grid
:math:`x_i = i h`, :math:`h = 1/N`. A row is stored by the distance from the diagonal,
:math:`k = i - j` (so :math:`K[i, j] = K(x_i, \xi_j)` sits at position ``k`` of row ``i``), padded
to ``N + 1`` entries. In these coordinates every stencil has the same offsets in every row:

* :math:`K^m` travels along :math:`(1, 1)`: the foot of a point in row ``i - 1`` has the same ``k``.
* :math:`K^u` travels along :math:`(\mu, -\lambda)`: its foot in row ``i - 1`` lies at
  :math:`k - 1 - \theta`, :math:`\theta = \lambda/\mu`, between nodes. It is interpolated with the
  fully upwind three-point (Beam-Warming) stencil, which is stable for any fractional shift in
  [0, 2), so the scheme is stable for every ratio :math:`\lambda/\mu`, including
  :math:`\lambda = \mu` where the feet fall exactly on nodes.
* Rows are stored in this ``k`` order, NaN past their end; a strided view with a negative
  stride in ``j`` turns the stacked rows into ``K[i, j]`` without a copy.
* The first ``nk = floor(theta) + 3`` positions next to the diagonal are integrated directly from
  the diagonal, where :math:`K^u` is given and :math:`K^m` follows from a quadrature along it.
* :math:`K^m(x, 0)` is imposed at position ``k = i``, found with a one-hot mask that moves with
  the row.

Both kernels use the trapezoidal rule along their characteristics, implicit in the new point (a
2x2 solve per point), so the scheme is second order. The time-differentiated system (corrected
eq. B2a) has the same operator with source terms and is marched in the same pass.

The row step is written once, as arithmetic over an "ops" adapter, and runs either on numpy
arrays (:data:`NUMPY_OPS`) or on CasADi ``MX`` vectors folded into one ``Function``
(see ``discretize/_compiled.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import KernelForm, check_kernel_form, kernel_rate_rhs, kernel_rhs

# Names of the per-row inputs and the state vectors, in order.
ROW_INPUTS_BASE = ("c1", "c2", "c3", "c4", "first", "rho")
ROW_INPUTS_RATES = ("c1_t", "c2_t", "c3_t", "c4_t", "rho_t")
STATE_BASE = ("Ku", "Km", "W1", "W2", "W3", "W4", "M", "P")
STATE_RATES = ("Kut", "Kmt", "Wt1", "Wt2", "Wt3", "Wt4")


class GridError(ValueError):
    """Bad grid size."""


def check_grid_size(N: object) -> int:
    """Return ``N`` as int if it is an integer >= 2, else raise :class:`GridError`."""
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)):
        raise GridError(f"N must be an integer >= 2 (number of grid intervals); got {N!r}.")
    if N < 2:
        raise GridError(f"N = {N} is out of range; it must be >= 2.")
    return int(N)


def lagrange_weights(nodes: NDArray[np.float64], t: float) -> NDArray[np.float64]:
    """Weights of the Lagrange interpolant on ``nodes`` evaluated at ``t``; shape (len(nodes),)."""
    w = np.ones(len(nodes))
    for a in range(len(nodes)):
        for b in range(len(nodes)):
            if a != b:
                w[a] *= (t - nodes[b]) / (nodes[a] - nodes[b])
    return w


@dataclass(frozen=True)
class GoursatScheme:
    """Constants of the scheme for one ``(lam, mu, N, form)``; see the module docstring.

    Attributes are derived in ``__post_init__``; only the four fields are given.
    """

    lam: float
    mu: float
    N: int
    form: KernelForm = "corrected"
    h: float = field(init=False)
    q: float = field(init=False)
    m: int = field(init=False)
    bw: tuple[float, float, float] = field(init=False)
    nk: int = field(init=False)
    Q: NDArray[np.float64] = field(init=False, repr=False)
    diag_idx: NDArray[np.int64] = field(init=False, repr=False)
    diag_wts: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        N = check_grid_size(self.N)
        check_kernel_form(self.form)
        n = N + 1
        h = 1.0 / N
        theta = self.lam / self.mu
        m = int(math.floor(theta))
        c = theta - m
        nk = min(m + 3, n)
        Q = np.full(n, h / (2 * self.mu))
        ks = np.arange(nk)
        Q[:nk] = ks * h / (2 * (self.lam + self.mu))
        # Cubic interpolation of diagonal data at p = (i - k phi) h, phi = mu/(lam+mu).
        phi = self.mu / (self.lam + self.mu)
        npts = min(4, n)
        idx = np.zeros((nk, n, npts), dtype=np.int64)
        wts = np.zeros((nk, n, npts))
        for k in range(nk):
            for i in range(n):
                t = i - k * phi
                base = int(math.floor(t)) - 1
                base = min(max(base, 0), n - npts)
                nodes = np.arange(base, base + npts)
                idx[k, i] = nodes
                wts[k, i] = lagrange_weights(nodes.astype(float), t)
        s = object.__setattr__
        s(self, "N", N)
        s(self, "h", h)
        s(self, "q", h / (2 * self.mu))
        s(self, "m", m)
        s(self, "bw", ((1 - c) * (2 - c) / 2, c * (2 - c), -c * (1 - c) / 2))
        s(self, "nk", nk)
        s(self, "Q", Q)
        s(self, "diag_idx", idx)
        s(self, "diag_wts", wts)

    @property
    def n(self) -> int:
        """Number of grid points, ``N + 1``."""
        return self.N + 1

    def row_input_names(self, with_rates: bool) -> list[str]:
        """Names of the per-row inputs of :func:`row_step`, in order."""
        names = list(ROW_INPUTS_BASE) + [f"A{k}" for k in range(self.nk)]
        if with_rates:
            names += list(ROW_INPUTS_RATES) + [f"At{k}" for k in range(self.nk)]
        return names

    def state_names(self, with_rates: bool) -> list[str]:
        """Names of the state vectors of :func:`row_step`, in order."""
        return list(STATE_BASE) + (list(STATE_RATES) if with_rates else [])


class _NumpyOps:
    """Array operations of the row step on numpy arrays."""

    @staticmethod
    def cat(*parts: Any) -> NDArray[np.float64]:
        return np.concatenate([np.atleast_1d(np.asarray(p, dtype=np.float64)) for p in parts])

    @staticmethod
    def cumsum(v: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.cumsum(v)

    @staticmethod
    def const(v: NDArray[np.float64]) -> NDArray[np.float64]:
        return v

    @staticmethod
    def nan(size: int) -> NDArray[np.float64]:
        return np.full(size, np.nan)

    @staticmethod
    def interp(scheme: GoursatScheme, k: int, v: NDArray[np.float64]) -> NDArray[np.float64]:
        return (scheme.diag_wts[k] * v[scheme.diag_idx[k]]).sum(axis=-1)


class _CasadiOps:
    """Array operations of the row step on CasADi column vectors."""

    @staticmethod
    def cat(*parts: Any) -> Any:
        return ca.vertcat(*parts)

    @staticmethod
    def cumsum(v: Any) -> Any:
        return ca.cumsum(v)

    @staticmethod
    def const(v: NDArray[np.float64]) -> Any:
        return ca.DM(v)

    @staticmethod
    def nan(size: int) -> Any:
        return ca.MX(ca.DM.nan(size, 1))  # a uniform constant: generated as one fill

    @staticmethod
    def interp(scheme: GoursatScheme, k: int, v: Any) -> Any:
        n, npts = scheme.n, scheme.diag_idx.shape[-1]
        rows = np.repeat(np.arange(n), npts)
        P = ca.DM.triplet(rows.tolist(), scheme.diag_idx[k].ravel().tolist(),
                          ca.DM(scheme.diag_wts[k].ravel()), n, n)
        return ca.mtimes(P, v)


NUMPY_OPS = _NumpyOps()
CASADI_OPS = _CasadiOps()


def _diagonal_data(ops: Any, scheme: GoursatScheme, c: tuple[Any, Any, Any, Any], d: Any,
                   Km0: Any, dKm: Any, f_extra: Any) -> tuple[Any, list[Any]]:
    """Diagonal values and the near-diagonal foot data for one kernel system.

    ``d`` is Ku on the diagonal, ``Km0`` the value Km(0, 0) and ``dKm`` the integrand of
    ``mu dKm/dx`` along the diagonal. Returns Km on the diagonal and, for ``k < nk``, the
    characteristic foot data ``A_k(i) = Ku(p, p) + Q_k F_u(p, p)`` interpolated at
    ``p = x_i - k h mu/(lam+mu)``.
    """
    q = scheme.q
    incr = q * (dKm[0:scheme.N] + dKm[1:scheme.n])
    Kmd = Km0 + ops.cat(0.0, ops.cumsum(incr))
    c1, _, c3, c4 = c
    fd = (c1 - c4) * d + c3 * Kmd + f_extra
    A = [ops.interp(scheme, k, d + scheme.Q[k] * fd) for k in range(scheme.nk)]
    return Kmd, A


def row_inputs(ops: Any, scheme: GoursatScheme, c: tuple[Any, Any, Any, Any], r: Any,
               ct: tuple[Any, Any, Any, Any] | None = None, r_t: Any = None) -> list[Any]:
    """Per-row inputs of :func:`row_step` as a list of length-``n`` vectors (see
    :meth:`GoursatScheme.row_input_names`)."""
    lam, mu, n = scheme.lam, scheme.mu, scheme.n
    ones = np.ones(n)
    first = np.zeros(n)
    first[0] = 1.0
    c1, c2, c3, c4 = c
    d = -c3 / (lam + mu)
    rho = lam * r / mu
    Kmd, A = _diagonal_data(ops, scheme, c, d, rho * d[0], c2 * d, 0.0)
    out = [c1, c2, c3, c4, first, rho * ones, *A]
    if ct is not None:
        c1t, c2t, c3t, c4t = ct
        dt = -c3t / (lam + mu)
        rho_t = lam * r_t / mu
        f_extra = (c1t - c4t) * d + c3t * Kmd
        _, At = _diagonal_data(ops, scheme, c, dt, rho * dt[0] + rho_t * d[0],
                               c2 * dt + c2t * d, f_extra)
        out += [c1t, c2t, c3t, c4t, rho_t * ones, *At]
    return out


def initial_state(scheme: GoursatScheme, with_rates: bool) -> list[NDArray[np.float64]]:
    """State before row 0: zeros, except the padding marker ``P`` which is NaN everywhere."""
    names = scheme.state_names(with_rates)
    state = [np.zeros(scheme.n) for _ in names]
    state[names.index("P")][:] = np.nan
    return state


def _shift_in(ops: Any, new: Any, old: Any, n: int) -> Any:
    """``out[0] = new``, ``out[k] = old[k - 1]``: a window moved one row down the triangle."""
    return ops.cat(new, old[0:n - 1])


def _upwind(scheme: GoursatScheme, G: Any, n: int) -> Any:
    """Beam-Warming interpolation of ``G`` (previous row, length ``n``) at the K^u feet of the
    positions k >= nk."""
    m = scheme.m
    w0, w1, w2 = scheme.bw
    return (w0 * G[2:n - 1 - m] + w1 * G[1:n - 2 - m] + w2 * G[0:n - 3 - m])


def row_step(ops: Any, scheme: GoursatScheme, state: list[Any], u: list[Any],
             with_rates: bool, length: int | None = None) -> tuple[list[Any], list[Any]]:
    """Advance the kernel rows by one grid row.

    Parameters
    ----------
    ops : adapter
        :data:`NUMPY_OPS` or :data:`CASADI_OPS`.
    scheme : GoursatScheme
    state : list of vectors, each of length ``n``
        The previous row, as named by :meth:`GoursatScheme.state_names`.
    u : list of scalars
        This row's inputs, as named by :meth:`GoursatScheme.row_input_names`.
    with_rates : bool
        Also march the time-differentiated system.
    length : int, optional
        Length of the state vectors (default ``n``). Rows ``i < length`` only touch positions
        ``k <= i``, so early rows can be marched on shorter vectors; the outputs are still of
        length ``n``, NaN-filled at the end.

    Returns
    -------
    (new_state, outputs)
        ``outputs`` are the new rows of Ku, Km (and Ku_t, Km_t) in storage order: position
        ``k = i - j``, NaN at the padding ``k > i``, so that a strided view of the stacked rows is
        the kernel matrix ``K[i, j]`` (see ``triangle_view``).
    """
    n = scheme.n if length is None else int(length)
    q, nk = scheme.q, min(scheme.nk, n)
    corrected = scheme.form == "corrected"
    nb = len(ROW_INPUTS_BASE) + scheme.nk
    c1x, c2x, c3x, c4x, first, rho = u[:6]
    Adiag = u[6:6 + nk]
    Kuo, Kmo, W1o, W2o, W3o, W4o, Mo, Po = state[:8]

    # Previous row: trapezoid half-steps at the feet.
    Fuo, Fmo = kernel_rhs(Kuo, Kmo, (W1o, W2o, W3o, W4o), W4o[0], form=scheme.form)
    G = Kuo + q * Fuo
    B = Kmo + q * Fmo

    # This row's windows c(xi_{i-k}), boundary mask and padding marker.
    W1, W2, W3, W4 = (_shift_in(ops, cx, wo, n) for cx, wo in
                      ((c1x, W1o), (c2x, W2o), (c3x, W3o), (c4x, W4o)))
    M = _shift_in(ops, first, Mo, n)
    P = _shift_in(ops, 0.0, Po, n)
    notM = 1 - M

    def foot(Adiag_: list[Any], G_: Any) -> Any:
        parts = list(Adiag_)
        if n > nk:
            parts.append(_upwind(scheme, G_, n))
        return ops.cat(*parts)

    A = foot(Adiag, G)
    # Implicit trapezoid at the new point: [a11 a12; a21 a22] [Ku; Km] = [A; rhs2].
    Qv = ops.const(scheme.Q[:n])
    c4_here = W4[0] if corrected else W4
    a11 = 1 - Qv * (W1 - c4_here)
    a12 = -Qv * W3
    beta = (W4 - W4[0]) if corrected else 0.0
    a21 = -(notM * (q * W2) + M * rho)
    a22 = 1 - notM * (q * beta)
    idet = 1 / (a11 * a22 - a12 * a21)
    rhs2 = notM * B
    Ku = (A * a22 - a12 * rhs2) * idet
    Km = (a11 * rhs2 - a21 * A) * idet
    new_state = [Ku, Km, W1, W2, W3, W4, M, P]
    nan_tail = [ops.nan(scheme.n - n)] if n < scheme.n else []

    def stored(K: Any) -> Any:
        return ops.cat(K + P, *nan_tail) if nan_tail else K + P

    outputs = [stored(Ku), stored(Km)]

    if with_rates:
        c1t, c2t, c3t, c4t, rho_t = u[nb:nb + 5]
        Atdiag = u[nb + 5:nb + 5 + nk]
        Kuto, Kmto, Wt1o, Wt2o, Wt3o, Wt4o = state[8:14]
        Fuo_t, Fmo_t = _rate_rhs((Kuto, Kmto), (Kuo, Kmo), (W1o, W2o, W3o, W4o),
                                 (Wt1o, Wt2o, Wt3o, Wt4o), scheme.form)
        Gt = Kuto + q * Fuo_t
        Bt = Kmto + q * Fmo_t
        Wt1, Wt2, Wt3, Wt4 = (_shift_in(ops, cx, wo, n) for cx, wo in
                              ((c1t, Wt1o), (c2t, Wt2o), (c3t, Wt3o), (c4t, Wt4o)))
        # Sources at the new point: the part of the rate right-hand side that involves K, not K_t.
        Su, Sm = kernel_rhs(Ku, Km, (Wt1, Wt2, Wt3, Wt4), Wt4[0], form=scheme.form)
        r1 = foot(Atdiag, Gt) + Qv * Su
        r2 = notM * (Bt + q * Sm) + M * (rho_t * Ku)
        Kut = (r1 * a22 - a12 * r2) * idet
        Kmt = (a11 * r2 - a21 * r1) * idet
        new_state += [Kut, Kmt, Wt1, Wt2, Wt3, Wt4]
        outputs += [stored(Kut), stored(Kmt)]
    return new_state, outputs


def _rate_rhs(Kt: tuple[Any, Any], K: tuple[Any, Any], W: tuple[Any, Any, Any, Any],
              Wt: tuple[Any, Any, Any, Any], form: KernelForm) -> tuple[Any, Any]:
    return kernel_rate_rhs(Kt, K, W, W[3][0], Wt, Wt[3][0], form=form)


def flat_buffers(N: int, count: int) -> list[NDArray[np.float64]]:
    """``count`` output buffers for the triangle Function: ``(N + (N+1)^2,)``, NaN-led."""
    outs = [np.empty(N + (N + 1) ** 2) for _ in range(count)]
    for o in outs:
        o[:N] = np.nan
    return outs


def check_flat_buffers(out: object, N: int, count: int) -> None:
    """Raise ``ValueError`` unless ``out`` is a list of ``count`` buffers from
    :func:`flat_buffers` for this ``N``."""
    size = N + (N + 1) ** 2
    ok = (isinstance(out, (list, tuple)) and len(out) == count
          and all(isinstance(o, np.ndarray) and o.dtype == np.float64 and o.shape == (size,)
                  and o.flags.c_contiguous and o.flags.writeable for o in out))
    if not ok:
        raise ValueError(f"out must be a list of {count} writable contiguous float64 arrays of "
                         f"shape ({size},), as made by flat_buffers({N}, {count}).")
    if not all(np.isnan(o[:N]).all() for o in out):
        raise ValueError("out buffers must start with N NaN (use flat_buffers).")


def march_numpy(scheme: GoursatScheme, c: NDArray[np.float64], r: float,
                ct: NDArray[np.float64] | None = None,
                r_t: float = 0.0) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Run the scheme with numpy.

    Parameters
    ----------
    scheme : GoursatScheme
    c : ndarray, shape (4, n)
        Coefficients on the grid.
    r : float
    ct : ndarray, shape (4, n), optional
        Coefficient rates; if given, the time-differentiated kernels are computed too.
    r_t : float

    Returns
    -------
    (flat, final_state)
        ``flat`` holds one array of shape ``(N + n * n,)`` per kernel: ``N`` NaN, then the rows in
        storage order (see :func:`row_step` and ``triangle_view``); ``final_state`` is the state
        after the last row.
    """
    with_rates = ct is not None
    U = np.stack(row_inputs(NUMPY_OPS, scheme, tuple(c), r,
                            tuple(ct) if with_rates else None, r_t))
    state = initial_state(scheme, with_rates)
    n = scheme.n
    N = scheme.N
    flat = flat_buffers(N, 4 if with_rates else 2)
    for i in range(n):
        state, outs = row_step(NUMPY_OPS, scheme, state, list(U[:, i]), with_rates)
        for buf, o in zip(flat, outs, strict=True):
            buf[N + i * n:N + (i + 1) * n] = o
    return flat, state
