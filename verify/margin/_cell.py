r"""A sound stability certificate for every frozen loop of a cell of the paper's box.

On a cell with centre :math:`c` the loop at a point :math:`p` of the cell, with the network's
gains :math:`g(p)`, is written as the loop at the centre with the *exact* gains :math:`k(c)`
(one solve), closed by structured perturbations, each with a sound norm bound over the cell:

* the reaction coefficients, :math:`\dot q = R_s(c) z + w_c`, :math:`w_c = \Delta_c z`,
  :math:`\Delta_c = R_s(p) - R_s(c)` (node-diagonal; one block per coefficient
  :math:`c_1..c_4`, since :math:`\sigma_i` moves :math:`c_i` only, or one block for all four);
  bound: the exact ranges of the coefficients over the cell
  (:func:`~hyperno.verify.margin._certify.paper_coefficient_ranges`);
* the boundary coefficient, :math:`u_0 = r_c m_0 + w_r`, :math:`w_r = (r - r_c) m_0`; bound:
  the cell's half-width in :math:`r`;
* the gains, :math:`m_N = k(c)^T W z + v`, :math:`v = d^T W z = d'^T y` with
  :math:`d = g(p) - k(c)` (the margin's channel, :math:`\|d'\| = \|d\|`); bound:
  :math:`\delta \ge \sup_{cell} \|g(p) - k(c)\|` from the network's sound output range.

With :math:`M(s)` the centre loop's transfer from the perturbation inputs to their outputs
(blocks :math:`M_{ij}`, Hurwitz :math:`A`), :math:`\gamma_{ij} \ge \|M_{ij}\|_\infty` certified
by the Hamiltonian test, and :math:`a_i` the blocks' norm bounds, let
:math:`N_{ij} = a_i \gamma_{ij}` (nonnegative). **If** :math:`\rho(N) < 1` **every frozen loop
of the cell is stable**: an eigenvalue :math:`s` with :math:`\mathrm{Re}\,s \ge 0` of a perturbed
loop needs :math:`w \ne 0` with :math:`w = \Delta M(s) w`; blockwise
:math:`|w_i| \le a_i \sum_j \|M_{ij}(s)\| |w_j| \le \sum_j N_{ij} |w_j|` (maximum modulus: the
sup over the right half-plane is the sup over the axis), so :math:`N |w| \ge |w|` for a
nonnegative :math:`|w| \ne 0`, which forces :math:`\rho(N) \ge 1` (Collatz-Wielandt). The same
argument at :math:`s = \infty` gives well-posedness (the implicit boundary law has a solution).
Splitting :math:`N` into the plant blocks :math:`P` and the gain block,
:math:`\rho(N) < 1` iff :math:`\rho(P) < 1` and
:math:`\delta < \delta_{allowed} = 1 / (\gamma_{gg} + \gamma_{g\cdot}^T (I - P)^{-1} q)`
(:math:`q_i = a_i \gamma_{ig}`; M-matrix Schur complement), for one plant block
:math:`\delta < (1 - a\gamma_{11}) / (\gamma_{22}(1 - a\gamma_{11}) + a\gamma_{12}\gamma_{21})`.

This is a proof for the semi-discrete loop with frozen parameters in floating point (the
eigenvalues of the centre loop and the Hamiltonian tests are floating-point computations). No
derivative bound of the kernel map is needed: the exact gains enter at the centre only, and any
gains there would do (the solver's own error does not enter).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import (
    ParameterError,
    ParameterTypeError,
    check_choice,
    check_real,
)
from hyperno.symbolic import Plant2x2

from ._hinf import hinf_norm, seed_grid
from ._margin import _node_map, _weights, gain_norm, output_scale, state_rows

logger = logging.getLogger(__name__)

__all__ = ["CellCertificate", "SoundCells", "allowed_gain_deviation", "cell_certificate",
           "centre_channels", "channel_norms", "coefficient_deviation", "directional_channels",
           "gain_deviation", "refine_cells", "spectral_radius"]

#: Block layouts: one block per reaction coefficient, or one for all four.
SPLITS = ("per-coefficient", "combined")


@dataclass(frozen=True, kw_only=True)
class Channels:
    """The centre loop with its perturbation channels: :math:`\\dot q = A q + B w`,
    :math:`o = C q + D w`; block ``i`` has inputs ``B[:, ins[i]]`` and outputs
    ``C[outs[i]]``."""

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: NDArray[np.float64]
    names: tuple[str, ...]
    ins: tuple[slice, ...]
    outs: tuple[slice, ...]


def centre_channels(plant: Plant2x2, N: int, Ku: NDArray, Km: NDArray, *,
                    scheme: str = "upwind2", split: str = "combined") -> Channels:
    r"""The centre loop (``plant`` with gains ``(Ku, Km)``) and the channels of the coefficient,
    boundary and gain perturbations (see the module text).

    Block inputs and outputs (``n = N + 1`` nodes, state ``q = (u_1..u_N, m_0..m_{N-1})``):
    ``c1``: into the u rows, from ``u_1..u_N``; ``c2``: into the u rows, from ``m_1..m_N``;
    ``c3``: into the m rows, from ``u_0..u_{N-1}``; ``c4``: into the m rows, from
    ``m_0..m_{N-1}`` (``combined``: ``coef``, into every row, from every node); ``r``: added to
    ``u_0``, from ``m_0``; ``gain``: added to ``m_N``, from the weighted node values
    :math:`y` of the margin.
    """
    if split not in SPLITS:
        raise ParameterError(name="split", value=split, allowed=f"one of {SPLITS}")
    n = N + 1
    Rs = state_rows(plant, N, scheme)                 # (2N, 2n)
    P, p = _node_map(plant, N, Ku, Km)                 # z = P q + p v
    p2 = np.zeros(2 * n)                               # z's response to w_r (added to u_0)
    p2[0] = 1.0
    p2 += _weights(N)[0] * float(Ku[0]) * p            # u_0 enters the boundary law
    A = Rs @ P
    if split == "combined":
        c_in = [np.eye(2 * N)]
        c_out = [np.arange(2 * n)]
        names = ["coef"]
    else:
        eye = np.eye(2 * N)
        u_rows, m_rows = eye[:, :N], eye[:, N:]
        c_in = [u_rows, u_rows, m_rows, m_rows]
        c_out = [np.arange(1, n), n + np.arange(1, n), np.arange(N), n + np.arange(N)]
        names = ["c1", "c2", "c3", "c4"]
    Bcols = [*c_in, (Rs @ p2)[:, None], (Rs @ p)[:, None]]
    # z-responses of each input block: the coefficient inputs act on q only
    Zcols = [np.zeros((2 * n, b.shape[1])) for b in c_in] + [p2[:, None], p[:, None]]
    scale = output_scale(N)
    Crows = [P[o] for o in c_out] + [P[[n]], scale[:, None] * P]
    Drows = [[Z[o] for Z in Zcols] for o in c_out]
    Drows += [[Z[[n]] for Z in Zcols], [scale[:, None] * Z for Z in Zcols]]
    names += ["r", "gain"]

    def _slices(sizes: list[int]) -> tuple[slice, ...]:
        edges = np.concatenate([[0], np.cumsum(sizes)])
        return tuple(slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True))

    return Channels(A=A, B=np.hstack(Bcols), C=np.vstack(Crows), D=np.block(Drows),
                    names=tuple(names), ins=_slices([b.shape[1] for b in Bcols]),
                    outs=_slices([c.shape[0] for c in Crows]))


def directional_channels(ch: Channels, G: NDArray) -> Channels:
    r"""``ch`` with one scalar block per column of ``G`` (shape (2N+2, m)) before the gain block:
    block ``g_i`` feeds :math:`\varepsilon_i\, G_i'^T y` into the gain input
    (:math:`G' = \sqrt{\Delta x}\, G`), :math:`|\varepsilon_i| \le 1`. With the network's
    affine form :math:`g(p) = z_0 + G \varepsilon \pm \rho` over the cell, the gain deviation is
    :math:`d = G \varepsilon + d_{rem}`, :math:`|d_{rem}| \le |z_0 - k(c)| + \rho`, so the gain
    block keeps only the remainder and the linear part enters by its direction, not its norm."""
    G = np.asarray(G, float)
    n1 = G.shape[0]
    gi, go = ch.ins[-1], ch.outs[-1]
    Gs = G / math.sqrt(n1 // 2 - 1)                         # sqrt(dx) G
    C = np.vstack([ch.C, Gs.T @ ch.C[go]])
    D = np.vstack([ch.D, Gs.T @ ch.D[go]])
    p0 = ch.C.shape[0]
    new_outs = tuple(slice(p0 + i, p0 + i + 1) for i in range(G.shape[1]))
    return Channels(A=ch.A, B=ch.B, C=C, D=D,
                    names=(*ch.names[:-1], *(f"g{i + 1}" for i in range(G.shape[1])), "gain"),
                    ins=(*ch.ins[:-1], *([gi] * G.shape[1]), gi),
                    outs=(*ch.outs[:-1], *new_outs, go))


def channel_norms(ch: Channels, *, tol: float = 1e-3, active: NDArray | None = None,
                  known: NDArray | None = None) -> tuple[NDArray[np.float64], bool]:
    r"""Certified upper bounds :math:`\gamma_{ij} \ge \|M_{ij}\|_\infty` (the Hamiltonian test at
    :math:`\gamma (1 + tol)` of :func:`~hyperno.verify.margin._hinf.hinf_norm`), shape (K, K),
    and whether every one passed. Rows and columns of blocks not ``active`` (zero perturbation)
    are left 0; finite entries of ``known`` (certified bounds already computed for the same
    channels) are taken as they are."""
    K = len(ch.names)
    act = np.ones(K, bool) if active is None else np.asarray(active, bool)
    lam, V = np.linalg.eig(ch.A)
    grid = seed_grid(lam)
    # one modal sweep of the whole transfer; each block's seeds are its largest Frobenius norms
    # (the seeds only start the iteration: the certificate is the Hamiltonian test)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        CV = ch.C @ V
        VB = np.linalg.solve(V, ch.B.astype(complex))
        G = CV @ (VB[None] / (1j * grid[:, None, None] - lam[None, :, None])) + ch.D
    G = np.where(np.isfinite(G), G, 0.0)
    out = np.zeros((K, K))
    ok = True
    done: dict[tuple, float] = {}
    for i in range(K):
        for j in range(K):
            if not (act[i] and act[j]):
                continue
            key = (ch.outs[i].start, ch.outs[i].stop, ch.ins[j].start, ch.ins[j].stop)
            if known is not None and np.isfinite(known[i, j]):
                done[key] = out[i, j] = known[i, j]
            if key in done:  # blocks sharing an input channel share their columns
                out[i, j] = done[key]
                continue
            fro = np.sum(np.abs(G[:, ch.outs[i], ch.ins[j]]) ** 2, axis=(1, 2))
            res = hinf_norm(ch.A, ch.B[:, ch.ins[j]], ch.C[ch.outs[i]],
                            ch.D[ch.outs[i], ch.ins[j]], tol=tol,
                            seed_omegas=grid[np.argsort(-fro)[:4]])
            out[i, j] = done[key] = res.gamma_upper
            ok = ok and res.certified
    return out, ok


def coefficient_deviation(c_lo: NDArray, c_hi: NDArray, c_centre: NDArray, *,
                          split: str = "combined") -> NDArray[np.float64]:
    r"""Sound bounds on the coefficient blocks' norms over a cell: per coefficient
    :math:`\max_j \sup |c_i(p, x_j) - c_i(c, x_j)|` (the blocks are diagonal), or for the
    combined block the largest Frobenius norm of the 2x2 node blocks; from the exact ranges
    ``c_lo, c_hi`` (shape (4, n)) and the centre's values ``c_centre`` (4, n)."""
    dev = np.maximum(c_hi - c_centre, c_centre - c_lo)
    dev = np.maximum(dev, 0.0) * (1 + 1e-12)
    if split == "combined":
        return np.array([float(np.max(np.sqrt(np.sum(dev ** 2, axis=0))))])
    return np.max(dev, axis=1)


def gain_deviation(g_dev: NDArray) -> float:
    r""":math:`\delta`: the weighted norm :math:`\sqrt{\Delta x \sum_j \bar d_j^2}` of
    componentwise bounds :math:`|g_j(p) - k_j(c)| \le \bar d_j` (shape (2N+2,)), rounded up."""
    g_dev = np.asarray(g_dev, float)
    n = g_dev.size // 2
    return gain_norm(g_dev[:n], g_dev[n:]) * (1 + 1e-12)


def spectral_radius(Nmat: NDArray) -> float:
    """:math:`\\rho` of a nonnegative matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(Nmat, float))))) if Nmat.size else 0.0


def allowed_gain_deviation(norms: NDArray, a_plant: NDArray) -> float:
    r"""The largest :math:`\delta` with :math:`\rho(N) < 1` (supremum, not attained), given the
    plant blocks' bounds ``a_plant`` (the gain block last in ``norms``): 0 when the plant
    variation alone already has :math:`\rho(P) \ge 1`."""
    a = np.asarray(a_plant, float)
    K = a.size
    Pm = a[:, None] * norms[:K, :K]
    if spectral_radius(Pm) >= 1.0:
        return 0.0
    q = a * norms[:K, K]
    s = norms[K, K] + float(norms[K, :K] @ np.linalg.solve(np.eye(K) - Pm, q)) if K else \
        norms[K, K]
    return math.inf if s <= 0 else 1.0 / s


@dataclass(frozen=True, kw_only=True)
class CellCertificate:
    r"""The sound small-gain certificate of one cell (see the module text).

    Attributes
    ----------
    lower, upper : ndarray, shape (5,)
        The cell (sigma_1..sigma_4, r).
    blocks : tuple of str
        Perturbation blocks, the gain block last.
    a : ndarray, shape (K - 1,)
        Sound bounds on the plant blocks' norms over the cell (coefficients: 1/s; r: 1).
    delta : float
        Sound bound on :math:`\sup_{cell} \|g(p) - k(c)\|` (the margin's gain-error norm).
    norms : ndarray, shape (K, K)
        Certified upper bounds :math:`\gamma_{ij} \ge \|M_{ij}\|_\infty` of the centre loop
        (0 for blocks with no perturbation).
    rho : float
        :math:`\rho(N)`, :math:`N_{ij} = a_i \gamma_{ij}` (``a`` with :math:`\delta` last).
    delta_allowed : float
        The largest gain deviation the plant variation leaves (:math:`\rho(N) < 1` iff
        :math:`\delta <` this); :math:`1/\gamma_{gg}` would be the centre's own margin.
    centre_abscissa : float
        Spectral abscissa of the centre loop (1/s).
    certified_norms : bool
        Every :math:`\gamma_{ij}` passed its Hamiltonian test.
    proved : bool
        ``rho < 1``, the norms certified and the centre loop stable: every frozen loop of the
        cell, with the network's gains, is stable.
    """

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    blocks: tuple[str, ...]
    a: NDArray[np.float64]
    delta: float
    norms: NDArray[np.float64]
    rho: float
    delta_allowed: float
    centre_abscissa: float
    certified_norms: bool
    proved: bool
    method: str = "norm"
    """``"norm"``: the gain block bounds the whole deviation; ``"directional"``: the network's
    linear part by scalar blocks, ``delta`` its remainder."""

    @property
    def evaluated(self) -> bool:
        """False for the placeholder of a cell never examined (no blocks, every number a
        stand-in: ``delta`` inf, ``delta_allowed`` 0); True for a computed certificate."""
        return len(self.blocks) > 0

    @property
    def ratio(self) -> float:
        """``delta_allowed / delta``: > 1 proves the cell."""
        return math.inf if self.delta <= 0 else self.delta_allowed / self.delta

    def to_dict(self) -> dict:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "blocks": list(self.blocks), "a": self.a.tolist(), "delta": self.delta,
                "norms": self.norms.tolist(), "rho": self.rho,
                "delta_allowed": self.delta_allowed, "centre_abscissa": self.centre_abscissa,
                "certified_norms": self.certified_norms, "proved": self.proved,
                "method": self.method}


def cell_certificate(lo: NDArray, hi: NDArray, *, plant_centre: Plant2x2,
                     gains_centre: tuple[NDArray, NDArray], c_lo: NDArray, c_hi: NDArray,
                     g_dev: NDArray, scheme: str = "upwind2", split: str = "combined",
                     tol: float = 1e-3, g_linear: NDArray | None = None,
                     g_remainder: NDArray | None = None) -> CellCertificate:
    r"""Prove (or not) that every frozen loop of the cell ``[lo, hi]`` is stable.

    Parameters
    ----------
    lo, hi : ndarray, shape (5,)
        The cell in (sigma_1..sigma_4, r).
    plant_centre : Plant2x2
        The plant at the cell's centre (its ``r`` is the centre's).
    gains_centre : (Ku, Km)
        The exact gains at the centre, shape (N+1,) each (any gains of a stable loop would do).
    c_lo, c_hi : ndarray, shape (4, N+1)
        Sound ranges of the coefficients at the nodes over the cell.
    g_dev : ndarray, shape (2N+2,)
        Sound componentwise bounds on :math:`|g(p) - k(c)|` over the cell (the norm route).
    g_linear, g_remainder : ndarrays, shapes (2N+2, 5) and (2N+2,), optional
        The network's affine form over the cell in the normalized parameters
        :math:`\varepsilon \in [-1, 1]^5`: its linear part :math:`G` and sound bounds on the
        remainder :math:`|g(p) - k(c) - G \varepsilon|`. When the norm route does not prove
        the cell, leaves some gain deviation (delta_allowed > 0) and the linear part's bound
        exceeds the remainder's, the directional route is tried
        (:func:`directional_channels`: one scalar block per parameter, ``delta`` bounding the
        remainder only; the plant and gain norms reused); the better certificate is returned
        (``method``).
    scheme, split : str
    tol : float
        Slack of the Hamiltonian certificates (0 < tol < 1).

    Returns
    -------
    CellCertificate

    Raises
    ------
    ParameterError
        Before any work, naming the argument: ``lo``, ``hi`` not finite of shape (5,) or
        ``lo > hi`` somewhere; ``gains_centre`` not two finite arrays of one shape (N+1,),
        N >= 2; ``c_lo``, ``c_hi`` not finite of shape (4, N+1) or ``c_lo > c_hi``;
        ``g_dev`` (and ``g_remainder``) not of shape (2N+2,) with values >= 0 (``inf``: no
        bound); ``g_linear`` not finite of shape (2N+2, m), or given without ``g_remainder``
        (or the reverse); ``scheme``, ``split`` unknown; ``tol`` outside (0, 1).
    ParameterTypeError
        ``plant_centre`` is not a :class:`~hyperno.symbolic.Plant2x2`.
    """
    lo, hi, Ku, Km, c_lo, c_hi, g_dev, g_linear, g_remainder = _check_cell_inputs(
        lo, hi, plant_centre, gains_centre, c_lo, c_hi, g_dev, g_linear, g_remainder)
    scheme = check_choice("scheme", scheme, _schemes())
    split = check_choice("split", split, SPLITS)
    tol = check_real("tol", tol, low=0.0, high=1.0, low_open=True, high_open=True)
    N = Ku.size - 1
    ch = centre_channels(plant_centre, N, Ku, Km, scheme=scheme, split=split)
    x = np.arange(N + 1) / N
    a_coef = coefficient_deviation(c_lo, c_hi, plant_centre.sample(x), split=split)
    r_c = float(plant_centre.r)
    a_r = max(hi[4] - r_c, r_c - lo[4], 0.0) * (1 + 1e-12)
    a = np.concatenate([a_coef, [a_r]])
    delta = gain_deviation(g_dev)
    absc = float(np.max(np.linalg.eigvals(ch.A).real))
    K = len(ch.names)
    if absc >= 0.0:
        return CellCertificate(lower=lo, upper=hi, blocks=ch.names, a=a, delta=delta,
                               norms=np.full((K, K), np.inf), rho=math.inf, delta_allowed=0.0,
                               centre_abscissa=absc, certified_norms=False, proved=False)
    norms, ok = channel_norms(ch, tol=tol, active=np.concatenate([a > 0, [True]]))
    out = _verdict(lo, hi, ch.names, a, delta, norms, ok, absc, "norm")
    if out.proved or g_linear is None or out.delta_allowed == 0.0:
        return out  # (no gain deviation at all is allowed: the plant blocks alone fail)
    G = np.asarray(g_linear, float)
    if gain_deviation(np.abs(G).sum(axis=1)) <= gain_deviation(g_remainder):
        return out  # the remainder dominates the deviation: the direction cannot help enough
    # the directional route: the same plant and gain channels (their norms reused) and one
    # scalar block per parameter for the network's linear part
    chd = directional_channels(ch, G)
    m = G.shape[1]
    idx = [*range(K - 1), *([None] * m), K - 1]        # chd's blocks in ch's numbering
    known = np.full((K + m, K + m), np.nan)
    for i, bi in enumerate(idx):
        for j, bj in enumerate(idx):
            if bi is not None and bj is not None:
                known[i, j] = norms[bi, bj]
    ad = np.concatenate([a, np.ones(m)])
    act = np.concatenate([ad > 0, [True]])
    act[K - 1:K - 1 + m] = np.any(G != 0, axis=0)
    nd, okd = channel_norms(chd, tol=tol, active=act, known=known)
    dirc = _verdict(lo, hi, chd.names, ad, gain_deviation(g_remainder), nd, okd, absc,
                    "directional")
    return dirc if (dirc.proved or dirc.rho < out.rho) else out


def _schemes() -> tuple[str, ...]:
    from hyperno.discretize.plants._transport import SCHEMES as schemes

    return tuple(schemes)


def _array(name: str, value: object, shape: tuple[int | None, ...], what: str, *,
           bound: bool = False) -> NDArray[np.float64]:
    """``value`` as a float array of ``shape`` (None: any length >= 1), finite, or for a
    ``bound`` >= 0 with ``inf`` allowed; else :class:`ParameterError` naming ``name``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a numeric array of shape {what}; got "
                             f"{type(value).__name__}.", name=name, value=value,
                             allowed=f"an array of shape {what}") from None
    if arr.ndim != len(shape) or any(n is not None and m != n for m, n in
                                     zip(arr.shape, shape, strict=True)) or arr.size == 0:
        raise ParameterError(f"{name} must have shape {what}; got shape {arr.shape}.",
                             name=name, value=arr.shape, allowed=f"shape {what}")
    if bound:
        if np.any(np.isnan(arr)) or np.any(arr < 0):
            bad = arr[np.isnan(arr) | (arr < 0)][0]
            raise ParameterError(f"{name} holds {bad!r}; allowed: bounds >= 0 (inf: no bound).",
                                 name=name, value=float(bad), allowed=">= 0 (inf: no bound)")
    elif not np.all(np.isfinite(arr)):
        bad = arr[~np.isfinite(arr)][0]
        raise ParameterError(f"{name} holds {bad!r}; allowed: finite values.", name=name,
                             value=float(bad), allowed="finite values")
    return arr


def _ordered(names: tuple[str, str], low: NDArray, high: NDArray) -> None:
    """``low <= high`` elementwise, else :class:`ParameterError` naming the first index."""
    bad = np.argwhere(low > high)
    if bad.size:
        i = tuple(int(k) for k in bad[0])
        idx = i[0] if len(i) == 1 else i
        raise ParameterError(f"{names[0]}[{idx}] = {low[i]:g} > {names[1]}[{idx}] = "
                             f"{high[i]:g}; allowed: {names[0]} <= {names[1]} elementwise.",
                             name=names[0], value=float(low[i]),
                             allowed=f"<= {names[1]} elementwise")


def _check_cell_inputs(lo: object, hi: object, plant_centre: object, gains_centre: object,
                       c_lo: object, c_hi: object, g_dev: object, g_linear: object,
                       g_remainder: object) -> tuple:
    """The arrays of :func:`cell_certificate`, checked (see its Raises)."""
    lo = _array("lo", lo, (5,), "(5,)")
    hi = _array("hi", hi, (5,), "(5,)")
    _ordered(("lo", "hi"), lo, hi)
    if not isinstance(plant_centre, Plant2x2):
        raise ParameterTypeError(f"plant_centre must be a Plant2x2; got "
                                 f"{type(plant_centre).__name__}.", name="plant_centre",
                                 value=plant_centre, allowed="a Plant2x2")
    try:
        Ku, Km = gains_centre  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ParameterError("gains_centre must be a pair (Ku, Km) of arrays of shape (N+1,).",
                             name="gains_centre", value=gains_centre,
                             allowed="a pair (Ku, Km)") from None
    Ku = _array("gains_centre[0]", Ku, (None,), "(N+1,)")
    if Ku.size < 3:
        raise ParameterError(f"gains_centre has {Ku.size} nodes, so N = {Ku.size - 1}; "
                             "allowed: N >= 2 (arrays of shape (N+1,)).", name="gains_centre",
                             value=Ku.size - 1, allowed="N >= 2")
    N = Ku.size - 1
    Km = _array("gains_centre[1]", Km, (N + 1,), f"({N + 1},) like gains_centre[0]")
    c_lo = _array("c_lo", c_lo, (4, N + 1), f"(4, {N + 1}) (4, N+1)")
    c_hi = _array("c_hi", c_hi, (4, N + 1), f"(4, {N + 1}) (4, N+1)")
    _ordered(("c_lo", "c_hi"), c_lo, c_hi)
    n2 = 2 * N + 2
    g_dev = _array("g_dev", g_dev, (n2,), f"({n2},) (2N+2,)", bound=True)
    if (g_linear is None) != (g_remainder is None):
        given, missing = ("g_linear", "g_remainder") if g_remainder is None else \
            ("g_remainder", "g_linear")
        raise ParameterError(f"{given} was given without {missing}; the directional route "
                             "needs both (or neither).", name=missing, value=None,
                             allowed=f"an array, as {given} is given")
    if g_linear is not None:
        g_linear = _array("g_linear", g_linear, (n2, None), f"({n2}, m) (2N+2, m)")
        g_remainder = _array("g_remainder", g_remainder, (n2,), f"({n2},) (2N+2,)",
                             bound=True)
    return lo, hi, Ku, Km, c_lo, c_hi, g_dev, g_linear, g_remainder


def _verdict(lo: NDArray, hi: NDArray, names: tuple[str, ...], a: NDArray, delta: float,
             norms: NDArray, ok: bool, absc: float, method: str) -> CellCertificate:
    d_allowed = allowed_gain_deviation(norms, a)
    Nm = np.concatenate([a, [delta]])[:, None] * norms
    rho = spectral_radius(Nm) if np.all(np.isfinite(Nm)) else math.inf
    proved = bool(ok and rho < 1.0 and delta < d_allowed)
    logger.debug("cell %s..%s (%s): rho %.4g, delta %.4g, allowed %.4g", lo, hi, method, rho,
                 delta, d_allowed)
    return CellCertificate(lower=lo, upper=hi, blocks=names, a=a, delta=delta, norms=norms,
                           rho=rho, delta_allowed=d_allowed, centre_abscissa=absc,
                           certified_norms=ok, proved=proved, method=method)


@dataclass(frozen=True, kw_only=True)
class SoundCells:
    """The leaves of :func:`refine_cells`: a partition of the box into cells, each with a
    certificate valid on it (its own, or for cells not examined within the budget the one of
    the cell they were split from)."""

    lower: list[NDArray[np.float64]]
    upper: list[NDArray[np.float64]]
    certificates: list[CellCertificate]
    examined: list[bool]
    evaluated: int
    seconds: float

    def proved_fraction(self, span: NDArray) -> float:
        """Volume fraction of the box (side lengths ``span``) whose cells are proved."""
        s = np.where(span > 0, span, 1.0)
        vol = float(np.prod(s))
        return float(sum(np.prod(np.where(span > 0, b - a, 1.0)) / vol
                         for a, b, c in zip(self.lower, self.upper, self.certificates,
                                            strict=True) if c.proved))


def refine_cells(cell_fn, initial: list[tuple[NDArray, NDArray]], *, budget: float,
                 span: NDArray, min_width: float = 1e-3) -> SoundCells:
    r"""Branch and bound over cells: a cell that ``cell_fn`` does not prove is bisected along
    the dimension of the largest score, while ``budget`` seconds last.

    ``cell_fn(lo, hi) -> (CellCertificate, scores)``, ``scores`` (5,) each dimension's
    contribution to the cell's :math:`\rho`. Cells are taken best first: the smallest
    :math:`\rho` of the cell they were split from (the nearest to a proof), then the largest
    volume; dimensions narrower than ``min_width`` of the box are not split.
    """
    import heapq
    import time

    t0 = time.perf_counter()
    span = np.asarray(span, float)
    s = np.where(span > 0, span, 1.0)
    vol0 = float(np.prod(s))
    heap: list = []
    count = 0
    for a, b in initial:
        v = float(np.prod(np.where(span > 0, b - a, 1.0))) / vol0
        heapq.heappush(heap, (0.0, -v, count, a, b, None))
        count += 1
    lows, ups, certs, exam = [], [], [], []
    evaluated = 0
    while heap:
        if time.perf_counter() - t0 > budget:
            break
        _, negv, _, a, b, _ = heapq.heappop(heap)
        cert, scores = cell_fn(a, b)
        evaluated += 1
        widths = (b - a) / s
        splittable = (widths > min_width) & (span > 0)
        if cert.proved or not np.any(splittable):
            lows.append(a)
            ups.append(b)
            certs.append(cert)
            exam.append(True)
            continue
        j = int(np.argmax(np.where(splittable, scores, -np.inf)))
        if not np.isfinite(scores[j]) or scores[j] <= 0:
            j = int(np.argmax(np.where(splittable, widths, -np.inf)))
        mid = 0.5 * (a[j] + b[j])
        a_hi, b_lo = b.copy(), a.copy()
        a_hi[j], b_lo[j] = mid, mid
        key = cert.rho if np.isfinite(cert.rho) else np.inf
        for lo_, hi_ in ((a, a_hi), (b_lo, b)):
            heapq.heappush(heap, (key, 0.5 * negv, count, lo_, hi_, cert))
            count += 1
    for _, _, _, a, b, parent in heap:  # not examined: the enclosing cell's certificate holds
        if parent is None:
            continue
        lows.append(a)
        ups.append(b)
        certs.append(parent)
        exam.append(False)
    unexamined_roots = [h for h in heap if h[5] is None]
    for _, _, _, a, b, _ in unexamined_roots:
        nan = np.full((1, 1), np.nan)
        lows.append(a)
        ups.append(b)
        certs.append(CellCertificate(lower=a, upper=b, blocks=(), a=np.zeros(0),
                                     delta=np.inf, norms=nan, rho=np.inf, delta_allowed=0.0,
                                     centre_abscissa=np.nan, certified_norms=False,
                                     proved=False))
        exam.append(False)
    return SoundCells(lower=lows, upper=ups, certificates=certs, examined=exam,
                      evaluated=evaluated, seconds=time.perf_counter() - t0)
