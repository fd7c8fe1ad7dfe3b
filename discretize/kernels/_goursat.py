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
* The first ``nk = floor(theta) + 3`` positions next to the diagonal (``theta + 1`` when
  ``theta`` is an integer: the foot is then a node and needs no stencil) are integrated directly
  from the diagonal, where :math:`K^u` is given and :math:`K^m` follows from a quadrature along
  it.
* :math:`K^m(x, 0)` is imposed at position ``k = i``.

Both kernels use the trapezoidal rule along their characteristics, implicit in the new point (a
2x2 solve per point), so the scheme is second order. The time-differentiated system (corrected
eq. B2a) has the same operator with source terms and is marched in the same pass.

Everything a row needs besides the previous row is a *window* of a few per-call vectors: the
coefficients reversed, ``Q[t] = q c(xi_{N-t})``, read from ``t = N - i`` on, give
:math:`q c(\xi_{i-k})` at position ``k``, and the boundary :math:`\xi = 0` always sits at
``t = N``, so the boundary condition, the near-diagonal data and the NaN padding are windows too
(:func:`call_data`, :func:`row_constants`, :func:`row_offsets`). The update of one grid point,
:func:`point_update`, is written once over an "ops" adapter and runs elementwise on numpy arrays
(a whole row at a time, :func:`march_numpy`) or on CasADi ``SX`` symbols, as the fused point
Function that ``discretize/kernels/_compiled.py`` maps over each row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_int
from hyperno.symbolic import KernelForm, check_kernel_form, kernel_rate_rhs, kernel_rhs


class GridError(ParameterError):
    """Bad grid size."""


def check_grid_size(N: object) -> int:
    """Return ``N`` (the number of grid intervals) as int if it is an integer >= 2, else raise
    :class:`GridError`."""
    return check_int("N", N, low=2, error=GridError)


def characteristic_classes(lam: float, mu: float) -> int:
    r"""Number of classes ``k mod M`` of grid points whose :math:`K^u` characteristics the scheme
    keeps apart: ``M = lam/mu + 1`` when ``lam/mu`` is an integer, else 1.

    With an integer ratio :math:`\theta = \lambda/\mu` the :math:`K^u` foot of position ``k``
    is the node ``k - theta - 1`` of the previous row, so a characteristic visits one class
    ``k mod (theta + 1)`` only and starts from the diagonal with the same partial step
    ``(k mod (theta + 1)) / (theta + 1)`` of a full one. The scheme's error is then, in each
    class, :math:`a h^2 + e_c h^3 + O(h^4)` with smooth ``a``, ``e_c`` and ``e_0 = 0``, which
    :mod:`._richardson` uses. With a fractional ratio the foot is interpolated and there are no
    classes (the interpolation itself adds a smooth :math:`h^3` term).
    """
    theta = lam / mu
    return int(theta) + 1 if theta == math.floor(theta) else 1


def lagrange_weights(nodes: NDArray[np.float64], t: float | NDArray[np.float64]
                     ) -> NDArray[np.float64]:
    """Weights of the Lagrange interpolant on ``nodes`` evaluated at ``t``.

    ``nodes`` has shape ``(..., k)`` and ``t`` the leading shape ``(...)`` (a scalar for one
    set of ``k`` nodes); the weights have the shape of ``nodes``.
    """
    nodes = np.asarray(nodes, dtype=float)
    t = np.asarray(t, dtype=float)
    k = nodes.shape[-1]
    w = np.ones(nodes.shape)
    for a in range(k):
        for b in range(k):
            if a != b:
                w[..., a] *= (t - nodes[..., b]) / (nodes[..., a] - nodes[..., b])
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
        # Integer ratio: the K^u foot is the node k - m - 1 (weights 1, 0, 0), so only positions
        # k <= m start from the diagonal, and every start of a characteristic in a class
        # k mod (m + 1) is the same partial step (see characteristic_classes).
        nk = min(m + 1 if c == 0 else m + 3, n)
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


class _NumpyOps:
    """Array operations of the scheme on numpy arrays."""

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
    def interp(scheme: GoursatScheme, k: int, v: NDArray[np.float64]) -> NDArray[np.float64]:
        return (scheme.diag_wts[k] * v[scheme.diag_idx[k]]).sum(axis=-1)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return np.where(np.asarray(cond) != 0, a, b)

    @staticmethod
    def interleave(parts: list[NDArray[np.float64]]) -> NDArray[np.float64]:
        return np.stack(parts, axis=1).ravel()


class _CasadiOps:
    """Array operations of the scheme on CasADi column vectors (SX or MX)."""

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
    def interp(scheme: GoursatScheme, k: int, v: Any) -> Any:
        n, npts = scheme.n, scheme.diag_idx.shape[-1]
        rows = np.repeat(np.arange(n), npts)
        P = ca.DM.triplet(rows.tolist(), scheme.diag_idx[k].ravel().tolist(),
                          ca.DM(scheme.diag_wts[k].ravel()), n, n)
        return ca.mtimes(P, v)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return ca.if_else(cond, a, b)

    @staticmethod
    def interleave(parts: list[Any]) -> Any:
        return ca.vec(ca.horzcat(*parts).T)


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


def _padded(ops: Any, v: Any, pad: int) -> Any:
    """``v`` followed by ``pad`` zeros."""
    return ops.cat(v, ops.const(np.zeros(pad))) if pad else v


def call_data(ops: Any, scheme: GoursatScheme, c: tuple[Any, Any, Any, Any], r: Any,
              ct: tuple[Any, Any, Any, Any] | None = None, r_t: Any = None) -> dict[str, Any]:
    """Per-call vectors the row march reads through windows (see :func:`row_offsets`).

    ``Q1 .. Q4`` hold the coefficients times ``q = h/(2 mu)``, reversed: ``Q[t] = q c(xi_{N-t})``,
    then zeros, so that the window ``Q[N - i : N - i + L]`` is ``q c(xi_{i-k})`` at position
    ``k`` of row ``i`` (position ``k = i`` is ``xi = 0``, always at ``t = N``). ``A21`` is the
    lower-left entry of the implicit 2x2 system, ``-Q2`` except ``-lam r/mu`` at ``t = N`` (the
    boundary condition ``Km = (lam r/mu) Ku``). ``Z`` holds the near-diagonal foot data row after
    row, ``Z[nk i + k] = A_k(i)``, then zeros. With rates, ``Qt1 .. Qt4`` and ``Zt`` are the same
    for the time-differentiated system and ``RT`` is ``lam r_t/mu`` at ``t = N``, zero elsewhere.
    """
    lam, mu, n, N, q = scheme.lam, scheme.mu, scheme.n, scheme.N, scheme.q
    c1, c2, c3, c4 = c
    d = -c3 / (lam + mu)
    rho = lam * r / mu
    Kmd, A = _diagonal_data(ops, scheme, c, d, rho * d[0], c2 * d, 0.0)

    def interleave(parts: list[Any]) -> Any:
        return _padded(ops, ops.interleave(parts), n)

    def windows(cs: tuple[Any, Any, Any, Any]) -> list[Any]:
        return [_padded(ops, (q * cj)[::-1], n) for cj in cs]

    Q = windows(c)
    out = {f"Q{j + 1}": Qj for j, Qj in enumerate(Q)}
    out["A21"] = _padded(ops, ops.cat(-Q[1][0:N], -rho), n)
    out["Z"] = interleave(A)
    if ct is not None:
        c1t, c2t, c3t, c4t = ct
        dt = -c3t / (lam + mu)
        rho_t = lam * r_t / mu
        f_extra = (c1t - c4t) * d + c3t * Kmd
        _, At = _diagonal_data(ops, scheme, c, dt, rho * dt[0] + rho_t * d[0],
                               c2 * dt + c2t * d, f_extra)
        out.update({f"Qt{j + 1}": Qj for j, Qj in enumerate(windows(ct))})
        out["RT"] = _padded(ops, ops.cat(ops.const(np.zeros(N)), rho_t), n)
        out["Zt"] = interleave(At)
    return out


def row_constants(scheme: GoursatScheme) -> dict[str, NDArray[np.float64]]:
    """Constant vectors the row march reads through windows (see :func:`row_offsets`).

    ``NB`` is zero at ``t = N`` and one elsewhere (its window is zero at the boundary
    ``xi = 0``), ``PN`` is NaN past ``t = N`` (its window is NaN past the end of the row),
    ``QR`` is the implicit trapezoid weight of each position relative to ``q`` (``Q_k / q`` near
    the diagonal, one after) and ``NEAR`` is one at the ``nk`` positions integrated from the
    diagonal.
    """
    N, n, nk = scheme.N, scheme.n, scheme.nk
    NB = np.ones(N + 1 + n)
    NB[N] = 0.0
    PN = np.zeros(N + 1 + n)
    PN[N + 1:] = np.nan
    QR = np.ones(n)
    QR[:nk] = scheme.Q[:nk] / scheme.q
    NEAR = np.zeros(n)
    NEAR[:nk] = 1.0
    return {"NB": NB, "PN": PN, "QR": QR, "NEAR": NEAR}


_BY_XI = ("Q1", "Q2", "Q3", "Q4", "A21", "Qt1", "Qt2", "Qt3", "Qt4", "RT", "NB", "PN")


def row_offsets(scheme: GoursatScheme, i: int) -> dict[str, int]:
    """Where the window of row ``i`` starts in each vector of :func:`call_data` and
    :func:`row_constants` (a window of length ``L`` covers positions ``k = 0 .. L-1``)."""
    off = dict.fromkeys(_BY_XI, scheme.N - i)
    off.update(Z=scheme.nk * i, Zt=scheme.nk * i, QR=0, NEAR=0)
    return off


# Names of the per-point inputs of point_update, in order, and of its outputs.
POINT_INPUTS = ("G0", "G1", "G2", "Z", "NEAR", "QR", "B", "Q1", "Q2", "Q3", "Q4", "A21", "NB",
                "PN")
POINT_INPUTS_RATES = ("Gt0", "Gt1", "Gt2", "Zt", "Bt", "Qt1", "Qt2", "Qt3", "Qt4", "RT")
POINT_OUTPUTS = ("Ku", "Km", "G", "B")
POINT_OUTPUTS_RATES = ("Kut", "Kmt", "Gt", "Bt")


def kernel_names(with_rates: bool) -> tuple[str, ...]:
    """The stored kernels among the outputs of :func:`point_update`, in order."""
    return ("Ku", "Km") + (("Kut", "Kmt") if with_rates else ())


def state_names(with_rates: bool) -> tuple[str, ...]:
    """The state a row hands to the next, among the outputs of :func:`point_update`."""
    return ("G", "B") + (("Gt", "Bt") if with_rates else ())


def g_pad(scheme: GoursatScheme) -> int:
    """Zeros in front of the ``G`` state, so that every K^u foot has a non-negative index."""
    return scheme.m + 3


def next_state(ops: Any, scheme: GoursatScheme, out: dict[str, Any],
               with_rates: bool) -> list[Any]:
    """The state for the next row from the outputs of :func:`point_update`, ``G`` (and ``Gt``)
    left-padded by :func:`g_pad` zeros."""
    pad = ops.const(np.zeros(g_pad(scheme)))
    return [ops.cat(pad, out[name]) if name.startswith("G") else out[name]
            for name in state_names(with_rates)]


def point_update(ops: Any, scheme: GoursatScheme, p: dict[str, Any], qc4x: Any,
                 qc4tx: Any = None) -> dict[str, Any]:
    """The scheme at new grid points of one row, elementwise over equal-length vectors.

    Parameters
    ----------
    ops : adapter
        :data:`NUMPY_OPS` (numpy arrays) or :data:`CASADI_OPS` (CasADi ``SX``/``MX``).
    scheme : GoursatScheme
    p : dict
        Per-point values named by :data:`POINT_INPUTS` (and :data:`POINT_INPUTS_RATES`):
        ``G0, G1, G2`` the previous row's half-step values ``Ku + q F_u`` at the three upwind
        nodes of the K^u foot; ``Z`` the foot value from the diagonal where ``NEAR`` is one;
        ``QR`` the trapezoid weight over ``q``; ``B`` the previous row's ``Km + q F_m`` at the
        K^m foot; ``Q1 .. Q4`` the coefficients ``q c(xi)``; ``A21`` the lower-left entry of the
        2x2 system; ``NB`` zero at ``xi = 0``; ``PN`` NaN at padding positions (added to the
        stored kernels only); with rates the same for the rate system and ``RT``.
    qc4x : scalar
        ``q c4(x_i)``; ``qc4tx`` its rate (with rates only).

    Returns
    -------
    dict
        ``Ku, Km`` (NaN at padding), ``G, B`` (this row's half-step values for the next row),
        and with rates ``Kut, Kmt, Gt, Bt``.
    """
    w0, w1, w2 = scheme.bw
    form = scheme.form
    corrected = form == "corrected"
    Qw = (p["Q1"], p["Q2"], p["Q3"], p["Q4"])
    QR, NB, NEAR, PN = p["QR"], p["NB"], p["NEAR"], p["PN"]

    def foot(G0: Any, G1: Any, G2: Any, Z: Any) -> Any:
        up = w0 * G0 + w1 * G1 + w2 * G2
        return up + NEAR * (Z - up)

    A = foot(p["G0"], p["G1"], p["G2"], p["Z"])
    # Implicit trapezoid at the new point: [a11 a12; a21 a22] [Ku; Km] = [A; rhs2]; at xi = 0
    # the second row is the boundary condition Km = rho Ku.
    a11 = 1 - QR * (Qw[0] - (qc4x if corrected else Qw[3]))
    a12 = -QR * Qw[2]
    a21 = p["A21"]
    a22 = 1 - NB * (Qw[3] - qc4x) if corrected else 1.0
    rhs2 = ops.where(NB, p["B"], 0.0)
    idet = 1 / (a11 * a22 - a12 * a21)
    Ku = (A * a22 - a12 * rhs2) * idet
    Km = (a11 * rhs2 - a21 * A) * idet
    qFu, qFm = kernel_rhs(Ku, Km, Qw, qc4x, form=form)
    out = {"Ku": Ku + PN, "Km": Km + PN, "G": Ku + qFu, "B": Km + qFm}
    if qc4tx is not None:
        Qt = (p["Qt1"], p["Qt2"], p["Qt3"], p["Qt4"])
        # Sources at the new point: the part of the rate right-hand side that involves K.
        qSu, qSm = kernel_rhs(Ku, Km, Qt, qc4tx, form=form)
        r1 = foot(p["Gt0"], p["Gt1"], p["Gt2"], p["Zt"]) + QR * qSu
        r2 = ops.where(NB, p["Bt"] + qSm, 0.0) + p["RT"] * Ku
        Kut = (r1 * a22 - a12 * r2) * idet
        Kmt = (a11 * r2 - a21 * r1) * idet
        qFut, qFmt = kernel_rate_rhs((Kut, Kmt), (Ku, Km), Qw, qc4x, Qt, qc4tx, form=form)
        out.update(Kut=Kut + PN, Kmt=Kmt + PN, Gt=Kut + qFut, Bt=Kmt + qFmt)
    return out


def point_inputs(scheme: GoursatScheme, L: int, state: list[Any], windows: dict[str, Any],
                 offsets: dict[str, int], with_rates: bool) -> dict[str, Any]:
    """The per-point inputs of :func:`point_update` for positions ``0 .. L-1`` of a row.

    ``state`` is the previous row's state, named by :func:`state_names` (from
    :func:`next_state`: ``G`` left-padded by :func:`g_pad` zeros); ``windows`` maps the names of
    :func:`call_data` and :func:`row_constants` to vectors whose window for this row starts at
    ``offsets[name]`` (see :func:`row_offsets`).
    """
    # G[j + g_pad] is position j of the previous row; the K^u foot nodes of position k are
    # k - m - 1, k - m - 2, k - m - 3, i.e. G[k + o], G[k + o - 1], G[k + o - 2].
    o = g_pad(scheme) - scheme.m - 1
    p: dict[str, Any] = {}
    for tag, G, B in [("", *state[:2])] + ([("t", *state[2:4])] if with_rates else []):
        p.update({f"G{tag}0": G[o:o + L], f"G{tag}1": G[o - 1:o - 1 + L],
                  f"G{tag}2": G[o - 2:o - 2 + L], f"B{tag}": B[0:L]})
    names = POINT_INPUTS + (POINT_INPUTS_RATES if with_rates else ())
    for name in names:
        if name not in p:
            p[name] = windows[name][offsets[name]:offsets[name] + L]
    return p


def window_sizes(scheme: GoursatScheme, with_rates: bool) -> dict[str, int]:
    """Lengths of the vectors of :func:`call_data` and :func:`row_constants` that rows read."""
    N, n, nk = scheme.N, scheme.n, scheme.nk
    sizes = dict.fromkeys(_BY_XI, N + 1 + n)
    sizes.update(Z=nk * n + n, Zt=nk * n + n, QR=n, NEAR=n)
    return sizes


def flat_buffers(N: int, count: int) -> list[NDArray[np.float64]]:
    """``count`` output buffers for the triangle Function: ``(N + (N+1)^2,)``, NaN-led."""
    outs = [np.empty(N + (N + 1) ** 2) for _ in range(count)]
    for o in outs:
        o[:N] = np.nan
    return outs


def check_flat_buffers(out: object, N: int, count: int) -> None:
    """Raise :class:`~hyperno._validation.ParameterError` unless ``out`` is a list of
    ``count`` buffers from :func:`flat_buffers` for this ``N``."""
    size = N + (N + 1) ** 2
    ok = (isinstance(out, (list, tuple)) and len(out) == count
          and all(isinstance(o, np.ndarray) and o.dtype == np.float64 and o.shape == (size,)
                  and o.flags.c_contiguous and o.flags.writeable for o in out))
    if not ok:
        raise ParameterError(f"out must be a list of {count} writable contiguous float64 arrays "
                             f"of shape ({size},), as made by flat_buffers({N}, {count}).",
                             name="out", value=out, allowed=f"flat_buffers({N}, {count})")
    if not all(np.isnan(o[:N]).all() for o in out):
        raise ParameterError("out buffers must start with N NaN (use flat_buffers).",
                             name="out", value=out, allowed=f"flat_buffers({N}, {count})")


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
    (flat, last)
        ``flat`` holds one array of shape ``(N + n * n,)`` per kernel: ``N`` NaN, then the rows in
        storage order (position ``k = i - j`` of row ``i``, NaN past ``k = i``; see
        ``triangle_view``); ``last`` holds the last row of each kernel in that order.
    """
    with_rates = ct is not None
    data = call_data(NUMPY_OPS, scheme, tuple(c), r, tuple(ct) if with_rates else None, r_t)
    windows = {**data, **row_constants(scheme)}
    n, N = scheme.n, scheme.N
    state = next_state(NUMPY_OPS, scheme, {name: np.zeros(n) for name in state_names(with_rates)},
                       with_rates)
    names = kernel_names(with_rates)
    flat = flat_buffers(N, len(names))
    out: dict[str, Any] = {}
    for i in range(n):
        p = point_inputs(scheme, n, state, windows, row_offsets(scheme, i), with_rates)
        qc4tx = p["Qt4"][0] if with_rates else None
        out = point_update(NUMPY_OPS, scheme, p, p["Q4"][0], qc4tx)
        state = next_state(NUMPY_OPS, scheme, out, with_rates)
        for buf, name in zip(flat, names, strict=True):
            buf[N + i * n:N + (i + 1) * n] = out[name]
    return flat, [out[name] for name in names]
