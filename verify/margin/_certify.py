r"""A verdict for a trained gain network over the paper's (sigma, r) box: its gain error against
the loop's stability margin.

At a parameter point :math:`p` the network's gains :math:`\hat k(p)` differ from the exact
:math:`k(p)` by :math:`e(p)`; the loop with the network's gains is stable (semi-discrete, frozen
:math:`p`) whenever :math:`\|e(p)\| < \delta_c(p)` (:func:`~hyperno.verify.stability_margin`).
The error is compared with the margin three ways, each labelled:

* **sampled**: held-out Latin-hypercube points; at each one both numbers are computed, so the
  comparison is a proof *for that point* (floating point, certified Hamiltonian test);
* **adversarial**: bounded Nelder-Mead ascent of :math:`\|e\| / \delta_c` from several starts,
  then projected gradient ascent (:mod:`._adversarial`: the network by torch autograd, the
  exact gains and the margin by central differences) from the worst samples and the
  Nelder-Mead winner; the larger ratio found is a *lower bound* on the sup; a ratio >= 1
  refutes the certificate (the point is saved);
* **over cells, sound** (the verdict): branch and bound over cells of the box
  (:func:`~hyperno.verify.margin._cell.refine_cells`); on each cell the small-gain certificate
  of :mod:`._cell` (the loop at the centre with its exact gains, closed by the coefficient,
  boundary and gain perturbations with sound bounds over the cell; the network's range from
  interval bound propagation, :func:`network_interval`, and affine arithmetic in the 5
  parameters, :func:`network_affine`, float32 rounding included) proves every frozen loop of
  the cell stable, or not; unproved cells are bisected along the dimension of the largest
  contribution while the budget lasts;
* **over cells, estimated** (beside it, labelled): the exact gains' linearization (central
  differences) and variation over the cell and the margin's minimum over the cell taken from
  the cell's corners, centre and random points (an **ESTIMATE**, not a bound).

Verdict: *certified* when every sound cell is proved, *refuted* by an adversarial
counterexample, else *undecided* with the proved fraction of the box.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import HypernoError, ParameterError, check_int

from ._adversarial import gradient_ascent, network_jacobian
from ._box import PAPER_BOX
from ._cell import (
    SPLITS,
    CellCertificate,
    SoundCells,
    cell_certificate,
    coefficient_deviation,
    refine_cells,
)
from ._margin import UnstableLoopError, complex_radius, gain_norm, stability_margin

logger = logging.getLogger(__name__)

VERDICTS = ("certified", "refuted", "undecided")
U32 = 2.0 ** -24  # unit roundoff of float32


class CertifyError(HypernoError, ValueError):
    """A model or scenario that cannot be certified (wrong grid, family or architecture)."""


# -- sound input ranges of the paper family ----------------------------------------------------
def _cos_range(a: NDArray, b: NDArray) -> tuple[NDArray, NDArray]:
    """Exact range of :math:`\\cos t` over :math:`t \\in [a, b]` (elementwise)."""
    ca, cb = np.cos(a), np.cos(b)
    lo, hi = np.minimum(ca, cb), np.maximum(ca, cb)
    k_max = np.ceil(a / (2 * np.pi))          # a multiple of 2 pi in [a, b] -> max 1
    hi = np.where(2 * np.pi * k_max <= b, 1.0, hi)
    k_min = np.ceil((a - np.pi) / (2 * np.pi))  # pi + 2 pi k in [a, b] -> min -1
    lo = np.where(np.pi + 2 * np.pi * k_min <= b, -1.0, lo)
    return lo, hi


def paper_coefficient_ranges(lo: NDArray, hi: NDArray, x: NDArray
                             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""The exact range of :func:`hyperno.paper_2x2_plant`'s :math:`c_1..c_4` at the nodes ``x``
    over :math:`\sigma \in [lo_{0:4}, hi_{0:4}]`, shape (4, n) each, widened by 1e-12 for the
    rounding of ``cos``.

    :math:`c_1 = \cos(\sigma_1 \theta)`, :math:`\theta = \arccos x \ge 0`;
    :math:`c_2` alike; :math:`c_3 = \sin(1 - \sigma_3 x) + 1`; :math:`c_4 = \cos(\sigma_4 x)`:
    each the cosine of an argument monotone in its sigma, whose range is exact.
    """
    x = np.asarray(x, float)
    th = np.arccos(np.clip(x, -1.0, 1.0))
    out_lo, out_hi = np.empty((4, x.size)), np.empty((4, x.size))
    for i in (0, 1):
        out_lo[i], out_hi[i] = _cos_range(lo[i] * th, hi[i] * th)
    # sin(t) = cos(t - pi/2), t = 1 - sigma3 x in [1 - hi x, 1 - lo x]
    s_lo, s_hi = _cos_range(1.0 - hi[2] * x - np.pi / 2, 1.0 - lo[2] * x - np.pi / 2)
    out_lo[2], out_hi[2] = s_lo + 1.0, s_hi + 1.0
    out_lo[3], out_hi[3] = _cos_range(lo[3] * x, hi[3] * x)
    return out_lo - 1e-12, out_hi + 1e-12


# -- interval bound propagation through the gain MLP -------------------------------------------
def _act_range(name: str, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
    if name == "relu":
        return np.maximum(lo, 0.0), np.maximum(hi, 0.0)
    if name == "tanh":
        return np.tanh(lo), np.tanh(hi)
    if name == "silu":  # decreasing below x* = -1.27846, increasing above
        xs = -1.2784645427610738
        f = lambda a: a / (1.0 + np.exp(-a))  # noqa: E731
        fl, fh = f(lo), f(hi)
        top = np.maximum(fl, fh)
        bot = np.where((lo < xs) & (hi > xs), f(np.array(xs)), np.minimum(fl, fh))
        return bot, top
    raise CertifyError(f"interval bounds support relu, tanh and silu layers; this network uses "
                       f"{name!r}.")


def network_interval(net: Any, c_lo: NDArray, c_hi: NDArray, r_lo: float, r_hi: float
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Sound bounds on a ``gain``-preset :class:`~hyperno.learn.NetworkKernels` output over an
    input box (interval bound propagation in float64 through its float32 weights).

    Each affine layer maps centre/radius as :math:`(m W + b, \rho |W|)`; each activation is
    applied to the endpoints (monotone pieces, SiLU's minimum handled); the float32 evaluation's
    rounding is added as the standard dot-product bound :math:`\gamma_n |h| |W|`,
    :math:`\gamma_n = n u / (1 - n u)`, :math:`u = 2^{-24}`, plus :math:`4u` relative for the
    normalization, the bias sum and the activation.

    Parameters
    ----------
    net : NetworkKernels
        A ``gain`` model (MLP branch, cached linear readout).
    c_lo, c_hi : ndarray, shape (4, N+1)
    r_lo, r_hi : float

    Returns
    -------
    (lo, hi) : ndarrays, shape (2 (N+1),)
        Bounds on ``(Ku(1, .), Km(1, .))`` concatenated.
    """
    if not hasattr(net, "_layers_np"):
        raise CertifyError(f"{getattr(net, 'name', 'the network')} is not a 'gain'-preset model "
                           "(MLP branch); interval bounds are written for that preset only.")
    act = net._act
    lo = np.concatenate([np.ravel(c_lo), [r_lo]]).astype(float)
    hi = np.concatenate([np.ravel(c_hi), [r_hi]]).astype(float)
    mean, std = net._mean32.astype(float), net._std32.astype(float)
    lo, hi = (lo - mean) / std, (hi - mean) / std
    mag = np.maximum(np.abs(lo), np.abs(hi))
    lo, hi = lo - 4 * U32 * mag, hi + 4 * U32 * mag   # float32 subtract and divide
    layers = [(w.astype(float), b.astype(float)) for w, b in net._layers_np]
    M, m0 = (a.astype(float) for a in net._readout_np)

    def affine(lo: NDArray, hi: NDArray, W: NDArray, b: NDArray) -> tuple[NDArray, NDArray]:
        mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        out_mid = mid @ W + b
        out_rad = rad @ np.abs(W)
        n = W.shape[0]
        g = n * U32 / (1 - n * U32)
        mag = np.maximum(np.abs(lo), np.abs(hi))
        err = g * (mag @ np.abs(W)) + 2 * U32 * (np.abs(out_mid) + out_rad + np.abs(b))
        return out_mid - out_rad - err, out_mid + out_rad + err

    for W, b in layers:
        lo, hi = affine(lo, hi, W, b)
        lo, hi = _act_range(act, lo, hi)
        mag = np.maximum(np.abs(lo), np.abs(hi))
        lo, hi = lo - 4 * U32 * mag - 1e-30, hi + 4 * U32 * mag + 1e-30
    lo, hi = affine(lo, hi, M, m0)
    return lo, hi


def _dact_range(name: str, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
    """Exact range of the activation's derivative over ``[lo, hi]`` (elementwise)."""
    if name == "relu":
        return np.where(hi > 0, np.where(lo >= 0, 1.0, 0.0), 0.0), np.where(hi > 0, 1.0, 0.0)
    if name == "tanh":  # 1 - tanh^2: increasing below 0, decreasing above
        d = lambda a: 1.0 - np.tanh(a) ** 2  # noqa: E731
        dl, dh = d(lo), d(hi)
        return np.minimum(dl, dh), np.where((lo < 0) & (hi > 0), 1.0, np.maximum(dl, dh))
    if name == "silu":  # s (1 + a (1 - s)): minimum at -2.39936, maximum at +2.39936
        def d(a):
            sg = 1.0 / (1.0 + np.exp(-a))
            return sg * (1.0 + a * (1.0 - sg))
        xs = 2.399357280515467
        dl, dh = d(lo), d(hi)
        bot = np.where((lo < -xs) & (hi > -xs), d(np.array(-xs)), np.minimum(dl, dh))
        top = np.where((lo < xs) & (hi > xs), d(np.array(xs)), np.maximum(dl, dh))
        return bot, top
    raise CertifyError(f"affine bounds support relu, tanh and silu layers; this network uses "
                       f"{name!r}.")


def _act(name: str, a: NDArray) -> NDArray:
    if name == "relu":
        return np.maximum(a, 0.0)
    if name == "tanh":
        return np.tanh(a)
    return a / (1.0 + np.exp(-a))


def paper_coefficient_affine(lo: NDArray, hi: NDArray, x: NDArray
                             ) -> tuple[NDArray, NDArray, NDArray]:
    r"""The paper family's coefficients on a cell as an affine form in the cell's normalized
    parameters :math:`\varepsilon \in [-1, 1]^5` (:math:`p = p_0 + h \circ \varepsilon`):
    :math:`c(p) = c_0 + G \varepsilon + \rho`, :math:`|\rho| \le` ``rem``, by Taylor's theorem
    with the exact second-derivative bounds (:math:`\theta^2` for :math:`\cos(\sigma \theta)`,
    :math:`x^2` for the others). Shapes (4n,), (4n, 5), (4n,), rows ``c1..c4`` node by node
    as ``c.ravel()``."""
    x = np.asarray(x, float)
    n = x.size
    p0, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    th = np.arccos(np.clip(x, -1.0, 1.0))
    c0 = np.empty((4, n))
    G = np.zeros((4, n, 5))
    rem = np.empty((4, n))
    for i in (0, 1):
        c0[i] = np.cos(p0[i] * th)
        G[i, :, i] = -th * np.sin(p0[i] * th) * h[i]
        rem[i] = 0.5 * th ** 2 * h[i] ** 2
    c0[2] = np.sin(1.0 - p0[2] * x) + 1.0
    G[2, :, 2] = -x * np.cos(1.0 - p0[2] * x) * h[2]
    rem[2] = 0.5 * x ** 2 * h[2] ** 2
    c0[3] = np.cos(p0[3] * x)
    G[3, :, 3] = -x * np.sin(p0[3] * x) * h[3]
    rem[3] = 0.5 * x ** 2 * h[3] ** 2
    return c0.ravel(), G.reshape(4 * n, 5), rem.ravel() + 1e-12


def network_affine(net: Any, lo: NDArray, hi: NDArray, x: NDArray
                   ) -> tuple[NDArray, NDArray, NDArray]:
    r"""Sound affine bounds of a ``gain`` network's output over a cell of the paper box:
    :math:`\hat k(p_0 + h \circ \varepsilon) \in c_0 + G \varepsilon \pm \rho` for every
    :math:`\varepsilon \in [-1, 1]^5` (affine arithmetic).

    The input is the Taylor form of :func:`paper_coefficient_affine`; an affine layer maps the
    form exactly; an activation :math:`\phi` at a neuron with form :math:`z_0 + g \cdot
    \varepsilon \pm \rho` and range :math:`[l, u]` becomes :math:`\phi(z_0) + \alpha (g \cdot
    \varepsilon) \pm (|\alpha| \rho + \beta (|g|_1 + \rho))` by the mean-value theorem, with
    :math:`\alpha \pm \beta` the exact range of :math:`\phi'` on :math:`[l, u]`. The float32
    evaluation's rounding is added to :math:`\rho` as in :func:`network_interval`. Unlike
    interval bounds this keeps the correlation of the 4(N+1) inputs through the 5 parameters.

    Returns
    -------
    (c0, G, rho) : shapes (2 (N+1),), (2 (N+1), 5), (2 (N+1),)
    """
    if not hasattr(net, "_layers_np"):
        raise CertifyError(f"{getattr(net, 'name', 'the network')} is not a 'gain'-preset model "
                           "(MLP branch); affine bounds are written for that preset only.")
    act = net._act
    c0, G, rem = paper_coefficient_affine(lo, hi, x)
    h_r = 0.5 * (hi[4] - lo[4])
    z0 = np.concatenate([c0, [0.5 * (lo[4] + hi[4])]])
    Gz = np.vstack([G, np.eye(5)[4] * h_r])
    rho = np.concatenate([rem, [0.0]])
    mean, std = net._mean32.astype(float), net._std32.astype(float)
    z0, Gz, rho = (z0 - mean) / std, Gz / std[:, None], rho / std
    rho = rho + 4 * U32 * (np.abs(z0) + np.abs(Gz).sum(1) + rho)
    layers = [(w.astype(float), b.astype(float)) for w, b in net._layers_np]
    M, m0 = (a.astype(float) for a in net._readout_np)

    def affine(z0, Gz, rho, W, b):
        n_in = W.shape[0]
        g = n_in * U32 / (1 - n_in * U32)
        mag = np.abs(z0) + np.abs(Gz).sum(1) + rho
        z1 = z0 @ W + b
        G1 = W.T @ Gz
        r1 = rho @ np.abs(W)
        r1 = r1 + g * (mag @ np.abs(W)) + 2 * U32 * (np.abs(z1) + np.abs(G1).sum(1) + r1
                                                     + np.abs(b))
        return z1, G1, r1

    for W, b in layers:
        z0, Gz, rho = affine(z0, Gz, rho, W, b)
        spread = np.abs(Gz).sum(1) + rho
        dlo, dhi = _dact_range(act, z0 - spread, z0 + spread)
        alpha, beta = 0.5 * (dlo + dhi), 0.5 * (dhi - dlo)
        v0 = _act(act, z0)
        rho = np.abs(alpha) * rho + beta * spread
        Gz = alpha[:, None] * Gz
        z0 = v0
        rho = rho + 4 * U32 * (np.abs(z0) + np.abs(Gz).sum(1) + rho) + 1e-30
    z0, Gz, rho = affine(z0, Gz, rho, M, m0)
    return z0, Gz, rho


# -- the certificate ---------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Cell:
    """One cell of the box and its verdict."""

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    error_bound: float
    """Sound network range (IBP) plus the ESTIMATED exact-gain variation: ||e|| <= this."""
    margin_estimate: float
    """Smallest certified delta_c at the cell's sample points (an ESTIMATE of its minimum)."""
    certified: bool


@dataclass(frozen=True, kw_only=True)
class Certificate:
    """The verdict of :func:`certify_network` and every number behind it."""

    verdict: str
    N: int
    box: dict[str, tuple[float, float]]
    sampled: dict[str, Any]
    adversarial: dict[str, Any]
    cells: list[Cell]
    certified_fraction: float
    smallest_ratio: float
    smallest_ratio_at: list[float]
    counterexample: dict[str, Any] | None
    seconds: float
    epsilon0_log10: float | None = None
    notes: list[str] = field(default_factory=list)
    sound: SoundCells | None = None
    """The sound cells (:func:`~hyperno.verify.margin._cell.refine_cells`): the verdict."""
    proved_fraction: float = 0.0
    """Volume fraction of the box whose cells are proved (every frozen loop stable)."""
    sound_smallest_ratio: float = 0.0
    """Smallest ``delta_allowed / delta`` over the sound cells with a certificate (> 1:
    proved); nan when no cell was examined (``null`` in :meth:`to_dict`)."""
    sound_smallest_ratio_at: list[float] = field(default_factory=list)
    epsilon0: dict | None = None
    """Where epsilon_0 came from (``source``, ``young_weight``)."""

    def statements(self) -> list[str]:
        """One sentence each on what is proved and what is not."""
        return [
            "Proved (floating point): at each sampled point the loop with the network's gains "
            "has its gain error below the certified margin delta_c, so it is stable there; the "
            "margin is exact for the discretized loop with frozen parameters.",
            "Proved (floating point): on each proved cell every frozen loop, at every "
            "parameter point of the cell with the network's gains there, is stable: the loop "
            "at the centre with its exact gains closed by the coefficient, boundary and gain "
            "perturbations, each soundly bounded over the cell (the network's change by its "
            "affine form, linear part by direction and remainder by norm, or by interval "
            "bounds; float32 rounding included), passes the matrix small-gain test rho < 1 "
            "with certified H-infinity norms.",
            "Estimated, not proved: the estimated cell verdict beside it (the exact gains' "
            "variation and the margin's minimum over each cell sampled at corners, centre and "
            "random points).",
            "The adversarial search (Nelder-Mead and projected gradient ascent) gives a lower "
            "bound on the worst error/margin ratio only.",
            "epsilon_0 is Theorem 3's number (from the upper estimates of its constants: a "
            "certificate for the adaptive PDE loop, but of a size no network reaches).",
            "The claim for the PDE rests on the grid convergence of the margin "
            "(docs/certificate.md); the adaptive loop (moving estimates) is not covered by a "
            "frozen-parameter margin: see MonitoredKernels.",
        ]

    def _eps_text(self) -> str:
        if self.epsilon0_log10 is None:
            why = (self.epsilon0 or {}).get("source", "not computed")
            return f"epsilon_0 (Theorem 3's number): {why}"
        src = self.epsilon0 or {}
        nu = src.get("young_weight")
        return (f"epsilon_0 (Theorem 3's number, from "
                f"{src.get('source', 'the bounds JSON')}"
                + (f", Young weight {nu:g}" if nu is not None else "")
                + f") = 10^{self.epsilon0_log10:.1f}")

    def _sound_text(self, where: str) -> str:
        """The summary's line on the sound cells (the verdict)."""
        sound = self.sound
        n_p = sum(c.proved for c in sound.certificates)
        head = (f"PROVED fraction of the box {100 * self.proved_fraction:.3g} % ({n_p} of "
                f"{len(sound.certificates)} cells")
        worst = _worst_sound_cell(sound)
        if sound.evaluated == 0 or worst is None:
            return (head + "; sound small-gain cells): no cells examined (the budget was spent "
                    "before the first cell; a larger budget examines them)")
        c = worst[1]
        if c.centre_abscissa >= 0:
            why = " (a cell whose centre loop is itself unstable)"
        elif c.delta_allowed == 0:
            why = " (a cell where the plant variation alone fails the small-gain test)"
        elif not math.isfinite(c.delta):
            why = " (no finite bound on the network's deviation over the cell)"
        else:
            why = ""
        return (head + f", {sound.evaluated} examined; sound small-gain cells); smallest "
                f"allowed/actual gain deviation {c.ratio:.3g}{why} at {where}")

    def summary(self) -> str:
        eps = self._eps_text()
        s = self.sampled
        where = ", ".join(f"{k} = {v:.4g}" for k, v in zip(self.box, self.sound_smallest_ratio_at,
                                                          strict=False))
        lines = [f"verdict: {self.verdict.upper()} (N = {self.N}, {self.seconds:.0f} s)"]
        if self.sound is not None:
            lines.append(self._sound_text(where))
        lines.append(
            f"ESTIMATED cell verdict (sampled, not a proof): {100 * self.certified_fraction:.1f}"
            f" % ({sum(c.certified for c in self.cells)} of {len(self.cells)} cells), smallest "
            f"margin/error ratio {self.smallest_ratio:.3g} at " + ", ".join(
                f"{k} = {v:.4g}" for k, v in zip(self.box, self.smallest_ratio_at, strict=True)))
        lines.append(f"sampled ({s['n']} held-out points, {100 * s['proved_fraction']:.0f} % "
                     f"proved stable): max ||e|| = {s['max_error']:.3g}, min delta_c = "
                     f"{s['min_margin']:.3g}, min ratio {s['min_ratio']:.3g}")
        lines.append(f"adversarial max error/margin {self.adversarial['max_ratio']:.3g} (a lower "
                     "bound on the sup)")
        lines.append(eps)
        # one labelled line per comparison (a terminal and the report's markdown alike)
        return "\n".join(lines[:1] + [f"  {ln}" for ln in lines[1:]])

    def to_dict(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "N": self.N, "box": self.box,
                "sampled": self.sampled, "adversarial": self.adversarial,
                "cells": [{"lower": c.lower.tolist(), "upper": c.upper.tolist(),
                           "error_bound": c.error_bound, "error_bound_kind":
                           "IBP / affine network bounds (sound) + exact-gain variation "
                           "(ESTIMATE)",
                           "margin_estimate": c.margin_estimate, "certified": c.certified}
                          for c in self.cells],
                "certified_fraction": self.certified_fraction,
                "smallest_ratio": self.smallest_ratio,
                "smallest_ratio_at": self.smallest_ratio_at,
                "counterexample": self.counterexample, "seconds": self.seconds,
                "epsilon0_log10": self.epsilon0_log10, "epsilon0": self.epsilon0,
                "proved_fraction": self.proved_fraction,
                "sound_smallest_ratio": (None if math.isnan(self.sound_smallest_ratio)
                                         else self.sound_smallest_ratio),
                "sound_smallest_ratio_at": self.sound_smallest_ratio_at,
                "sound_cells": [] if self.sound is None else [
                    {**c.to_dict(), "lower": a.tolist(), "upper": b.tolist(),
                     "examined": ex, "kind": "sound (small-gain, floating point)"}
                    for a, b, c, ex in zip(self.sound.lower, self.sound.upper,
                                           self.sound.certificates, self.sound.examined,
                                           strict=True)],
                "statements": self.statements(), "notes": self.notes}

    def report(self) -> str:
        """A markdown report."""
        lines = ["# Gain-network certificate", "",
                 *(f"- {ln.strip()}" for ln in self.summary().splitlines()), "",
                 "## What is proved", ""]
        lines += [f"- {s}" for s in self.statements()]
        if self.sound is not None:
            lines += ["", "## Sound cells (the verdict)", "",
                      "| cell (lower .. upper) | delta (sound) | allowed | rho | proved | "
                      "examined |", "|---|---|---|---|---|---|"]
            for a, b, c, ex in zip(self.sound.lower, self.sound.upper,
                                   self.sound.certificates, self.sound.examined, strict=True):
                rng = "; ".join(f"{x:.4g}..{y:.4g}" for x, y in zip(a, b, strict=True))
                if not c.evaluated:
                    lines.append(f"| {rng} | - | - | - | {c.proved} | no (budget) |")
                    continue
                lines.append(f"| {rng} | {c.delta:.3g} | {c.delta_allowed:.3g} | {c.rho:.3g} | "
                             f"{c.proved} | {'yes' if ex else 'no: the enclosing cell'} |")
        lines += ["", "## Cells, estimated (sampled: not a proof)", "",
                  "| cell (lower .. upper) | error bound | margin (est.) | "
                  "certified (est.) |", "|---|---|---|---|"]
        for c in self.cells:
            rng = "; ".join(f"{a:.3g}..{b:.3g}" for a, b in zip(c.lower, c.upper, strict=True))
            lines.append(f"| {rng} | {c.error_bound:.3g} | {c.margin_estimate:.3g} | "
                         f"{c.certified} |")
        if self.counterexample is not None:
            lines += ["", "## Counterexample", "", "```", str(self.counterexample), "```"]
        lines += [""] + [f"note: {n}" for n in self.notes]
        return "\n".join(lines) + "\n"


def _plant(p: NDArray):
    from hyperno._scenarios import paper_2x2_plant

    return paper_2x2_plant(tuple(float(v) for v in p[:4]), float(p[4]))


class _Evaluator:
    """Exact gains, network gains and margin at parameter points (cached by point)."""

    def __init__(self, net: Any, N: int) -> None:
        from hyperno.discretize.loop._controllers import ExactKernels

        self.net, self.N = net, N
        self.exact = ExactKernels.for_grid(1.0, 1.0, N)
        self.x = np.arange(N + 1) / N
        self.cache: dict[tuple, tuple] = {}
        self.exact_cache: dict[tuple, NDArray] = {}
        self.span = np.ones(5)

    def __call__(self, p: NDArray) -> tuple[NDArray, NDArray, float]:
        key = tuple(np.round(p, 14))
        if key not in self.cache:
            pl = _plant(p)
            c = pl.sample(self.x)
            k = np.concatenate(self.exact.gains(c, pl.r))
            kh = np.concatenate(self.net.gains(c, pl.r))
            try:
                _, dlow, _ = complex_radius(pl, self.N)
            except UnstableLoopError:
                dlow = 0.0
            self.cache[key] = (k, kh, dlow)
        return self.cache[key]

    def exact_gains(self, p: NDArray) -> NDArray[np.float64]:
        """The exact gains at ``p`` (no margin), cached."""
        key = tuple(np.round(p, 14))
        if key in self.cache:
            return self.cache[key][0]
        if key not in self.exact_cache:
            pl = _plant(p)
            self.exact_cache[key] = np.concatenate(self.exact.gains(pl.sample(self.x), pl.r))
        return self.exact_cache[key]

    def error(self, p: NDArray) -> tuple[float, float]:
        k, kh, d = self(p)
        e = kh - k
        return gain_norm(e[:self.N + 1], e[self.N + 1:]), d


def certify_network(net: Any, *, box: dict[str, tuple[float, float]] | None = None,
                    samples: int = 32, starts: int = 4, max_evals: int = 40,
                    cells: tuple[int, int] = (4, 2), cell_samples: int = 6,
                    budget: float = 240.0, seed: int = 0,
                    epsilon0_log10: float | None = None, interval: Any = None,
                    gradient_steps: int = 8, split: str = "combined",
                    estimate_share: float = 0.25, epsilon0: dict | None = None,
                    directional: bool = True) -> Certificate:
    """Certify a ``gain``-preset network over the paper's box (see the module text).

    Parameters
    ----------
    net : NetworkKernels
        Trained on the paper family with lam = mu = 1.
    box : dict, optional
        Default :data:`~hyperno.verify.PAPER_BOX`.
    samples : int
        Held-out Latin-hypercube points.
    starts, max_evals : int
        Adversarial searches and evaluations each.
    cells : (n_r, n_sigma1)
        Initial cells along r and sigma_1 (the parameters the margin depends on most);
        undecided cells are bisected (widest scaled side) while ``budget`` lasts.
    cell_samples : int
        Random points per cell, besides its corners in (r, sigma_1) and its centre.
    budget : float
        Seconds for both cell refinements: the sound one (:func:`~hyperno.verify.margin.
        _cell.refine_cells`, the verdict) and, with ``estimate_share`` of it, the sampled
        estimate beside it; cells left are undecided.
    epsilon0_log10 : float, optional
        Theorem 3's epsilon_0 (log10), reported beside the margin.
    gradient_steps : int
        Steps of the projected gradient ascent from each start (0: Nelder-Mead only).
    split : {"combined", "per-coefficient"}
        The coefficient perturbation as one block or one per coefficient
        (:func:`~hyperno.verify.margin._cell.centre_channels`).
    estimate_share : float
        Fraction of ``budget`` for the sampled (estimated) cell verdict.
    epsilon0 : dict, optional
        Where epsilon_0 came from and its Young weight (reported with it).
    directional : bool
        Where the norm bound does not prove a cell, try the network's linear part over it by
        direction, one scalar block per parameter
        (:func:`~hyperno.verify.margin._cell.directional_channels`), the gain block bounding the
        remainder only; False: the norm bound alone.
    interval : callable, optional
        ``interval(c_lo, c_hi, r_lo, r_hi) -> (lo, hi)``, sound bounds on the network's output
        over an input box; default :func:`network_interval` of ``net`` (and then also the
        tighter affine form :func:`network_affine`).
    """
    t0 = time.perf_counter()
    box = dict(PAPER_BOX if box is None else box)
    names = tuple(PAPER_BOX)
    if set(box) != set(names):
        raise ParameterError(name="box", value=sorted(box), allowed=f"the keys {list(names)}")
    lo = np.array([box[k][0] for k in names], float)
    hi = np.array([box[k][1] for k in names], float)
    if split not in SPLITS:
        raise ParameterError(name="split", value=split, allowed=f"one of {SPLITS}")
    if not 0.0 <= estimate_share <= 1.0:
        raise ParameterError(name="estimate_share", value=estimate_share,
                             allowed="0 <= estimate_share <= 1")
    gradient_steps = check_int("gradient_steps", gradient_steps, low=0)
    N = int(net.N)
    ev = _Evaluator(net, N)
    ev.span = hi - lo
    aff = None
    if interval is None:
        def interval(c_lo, c_hi, r_lo, r_hi):  # noqa: ANN001, ANN202
            return network_interval(net, c_lo, c_hi, r_lo, r_hi)

        def aff(a, b):  # noqa: ANN001, ANN202
            return network_affine(net, a, b, ev.x)
    rng = np.random.default_rng(seed)
    notes: list[str] = []
    # sampled
    cube = (np.stack([rng.permutation(samples) for _ in range(5)], axis=1)
            + rng.uniform(size=(samples, 5))) / samples
    pts = lo + cube * (hi - lo)
    errs = np.array([ev.error(p) for p in pts])  # (n, 2): ||e||, delta_c lower
    ratios = np.where(errs[:, 0] > 0, errs[:, 1] / np.maximum(errs[:, 0], 1e-300), np.inf)
    sampled = {"n": samples, "max_error": float(errs[:, 0].max()),
               "min_margin": float(errs[:, 1].min()), "min_ratio": float(ratios.min()),
               "proved_fraction": float(np.mean(errs[:, 0] < errs[:, 1])),
               "median_relative_error": float(np.median(
                   [errs[i, 0] / gain_norm(*np.split(ev(p)[0], 2)) for i, p in
                    enumerate(pts)])),
               "kind": "proved at each point (floating point)"}
    # adversarial: maximize ||e|| / delta_c
    import scipy.optimize as so

    best = {"ratio": -np.inf, "p": None}

    def neg_ratio(z: NDArray) -> float:
        p = lo + np.clip(z, 0, 1) * (hi - lo)
        e, d = ev.error(p)
        r = e / d if d > 0 else np.inf
        if r > best["ratio"]:
            best.update(ratio=r, p=p.copy())
        return -min(r, 1e300)

    for k in np.argsort(ratios)[:starts]:
        so.minimize(neg_ratio, cube[k], method="Nelder-Mead", bounds=[(0.0, 1.0)] * 5,
                    options={"maxfev": max_evals, "xatol": 1e-4, "fatol": 1e-9})
    for i, p in enumerate(pts):
        r = errs[i, 0] / errs[i, 1] if errs[i, 1] > 0 else np.inf
        if r > best["ratio"]:
            best.update(ratio=r, p=p.copy())
    nm_ratio, nm_at = float(best["ratio"]), best["p"].copy()
    grad = {"max_ratio": None, "at": None, "starts": 0}
    if gradient_steps > 0 and starts > 0:
        seeds = [pts[k] for k in np.argsort(ratios)[:starts]] + [nm_at]
        g_best, g_at, _ = gradient_ascent(
            lambda p: _ratio(ev, p), lambda p, h: _grad_parts(ev, net, p, h), lo, hi, seeds,
            steps=gradient_steps)
        grad = {"max_ratio": g_best, "at": g_at.tolist(), "starts": len(seeds)}
        if g_best > best["ratio"]:
            best.update(ratio=g_best, p=g_at.copy())
    adversarial = {"max_ratio": float(best["ratio"]), "at": best["p"].tolist(),
                   "starts": starts, "nelder_mead": {"max_ratio": nm_ratio,
                                                     "at": nm_at.tolist()},
                   "gradient": grad,
                   "kind": "lower bound on the sup (the better of Nelder-Mead and projected "
                   "gradient ascent: network by torch autograd, exact gains and delta_c by "
                   "central differences)"}
    counter = None
    if best["ratio"] >= 1.0:
        p = best["p"]
        k, kh, d = ev(p)
        pl = _plant(p)
        try:
            stability_margin(pl, N, gains=(kh[:N + 1], kh[N + 1:]), discrete=False)
            stable = True
            absc = None
        except UnstableLoopError as exc:
            stable, absc = False, str(exc)
        counter = {"point": dict(zip(names, p.tolist(), strict=True)),
                   "error_norm": float(ev.error(p)[0]), "delta_c": float(d),
                   "network_gains": kh.tolist(), "exact_gains": k.tolist(),
                   "network_loop_stable": stable, "network_loop_instability": absc}
    # cells, sound: the verdict
    span = hi - lo
    t_cells = time.perf_counter()
    sound = refine_cells(_sound_cell_fn(ev, interval, aff, split, directional),
                         _initial_cells(lo, hi, cells),
                         budget=max(budget * (1.0 - estimate_share)
                                    - (t_cells - t0), 0.0) + 1e-9, span=span)
    t_est = time.perf_counter()
    # cells, estimated (sampled), beside it
    c_list = _initial_cells(lo, hi, cells)
    done: list[Cell] = []
    while c_list:
        clo, chi = c_list.pop(0)
        cell = _cell_verdict(ev, interval, clo, chi, cell_samples, rng, aff)
        if (cell.certified or time.perf_counter() - t_est > budget * estimate_share
                or counter is not None):
            done.append(cell)
            continue
        if np.max((chi - clo) / np.where(span > 0, span, 1)) < 1 / 64:
            done.append(cell)
            continue
        j = int(np.argmax((chi - clo) / np.where(span > 0, span, 1)))
        mid = 0.5 * (clo[j] + chi[j])
        a_hi, b_lo = chi.copy(), clo.copy()
        a_hi[j], b_lo[j] = mid, mid
        c_list += [(clo, a_hi), (b_lo, chi)]
    if c_list:
        notes.append(f"{len(c_list)} estimated cells not examined (budget)")
    n_left = sum(not e for e in sound.examined)
    if n_left:
        notes.append(f"{n_left} sound cells not examined within the budget (their enclosing "
                     "cell's bound is reported)")
    vol = np.prod(np.where(span > 0, span, 1))
    frac = sum(np.prod(np.where(span > 0, c.upper - c.lower, 1)) / vol
               for c in done if c.certified)
    ratio_all = [(c.margin_estimate / c.error_bound if c.error_bound > 0 else np.inf,
                  0.5 * (c.lower + c.upper)) for c in done]
    rmin, at = min(ratio_all, key=lambda t: t[0])
    s_min, s_at = _smallest_sound_ratio(sound)
    if counter is not None:
        verdict = "refuted"
    elif all(c.proved for c in sound.certificates):
        verdict = "certified"
    else:
        verdict = "undecided"
    out = Certificate(verdict=verdict, N=N, box=box, sampled=sampled, adversarial=adversarial,
                      cells=done, certified_fraction=float(frac), smallest_ratio=float(rmin),
                      smallest_ratio_at=[float(v) for v in at], counterexample=counter,
                      seconds=time.perf_counter() - t0, epsilon0_log10=epsilon0_log10,
                      notes=notes, sound=sound, proved_fraction=sound.proved_fraction(span),
                      sound_smallest_ratio=float(s_min),
                      sound_smallest_ratio_at=[float(v) for v in s_at], epsilon0=epsilon0)
    logger.debug("%s", out.summary())
    return out


def _smallest_sound_ratio(sound: SoundCells) -> tuple[float, NDArray | list]:
    """The smallest ``delta_allowed / delta`` over the sound cells that have a certificate
    (their own, or their enclosing cell's) and the centre of that cell; ``(nan, [])`` when no
    cell was examined (the placeholders of cells never examined carry no number)."""
    worst = _worst_sound_cell(sound)
    if worst is None:
        return math.nan, []
    i, c = worst
    return c.ratio, 0.5 * (sound.lower[i] + sound.upper[i])


def _worst_sound_cell(sound: SoundCells) -> tuple[int, CellCertificate] | None:
    """Index and certificate of the sound cell of the smallest ratio, among the cells with a
    computed certificate; None when there is none."""
    done = [(i, c) for i, c in enumerate(sound.certificates) if c.evaluated]
    return min(done, key=lambda t: t[1].ratio) if done else None


def _ratio(ev: _Evaluator, p: NDArray) -> tuple[float, NDArray, float]:
    """``(||e|| / delta_c, e, delta_c)`` at ``p`` (inf where the loop has no margin)."""
    k, kh, d = ev(p)
    e = kh - k
    n_e = gain_norm(e[:ev.N + 1], e[ev.N + 1:])
    return (n_e / d if d > 0 else np.inf), e, d


def _grad_parts(ev: _Evaluator, net: Any, p: NDArray, h: float
                ) -> tuple[NDArray, NDArray, NDArray]:
    """The Jacobians of the network's gains (torch autograd, else central differences) and of
    the exact gains (central differences of the compiled solver), and delta_c's gradient
    (central differences), at ``p`` with relative step ``h`` of the box."""
    span = ev.span
    Jh = network_jacobian(net, p, ev.x)
    Jk = np.zeros((2 * (ev.N + 1), 5))
    Jn = np.zeros_like(Jk)
    dd = np.zeros(5)
    for i in range(5):
        step = np.zeros(5)
        step[i] = h * span[i]
        if step[i] == 0:
            continue
        kp, khp, dp = ev(p + step)
        km, khm, dm = ev(p - step)
        Jk[:, i] = (kp - km) / (2 * step[i])
        Jn[:, i] = (khp - khm) / (2 * step[i])
        dd[i] = (dp - dm) / (2 * step[i])
    return (Jn if Jh is None else Jh), Jk, dd


def _network_deviation(interval: Any, aff: Any, lo: NDArray, hi: NDArray, x: NDArray,
                       kc: NDArray) -> tuple[NDArray, NDArray | None, NDArray | None]:
    """Sound componentwise bounds on ``|g(p) - kc|`` over the cell (the smaller of the interval
    and the affine bound), the affine form's linear part ``G`` (2(N+1), 5) and the bound
    ``|z0 - kc| + rho`` on its remainder ``|g(p) - kc - G eps|`` (None without a form)."""
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, x)
    g_lo, g_hi = interval(c_lo, c_hi, lo[4], hi[4])
    dev = np.maximum(g_hi - kc, kc - g_lo)
    if aff is None:
        return dev, None, None
    z0, G, rho = aff(lo, hi)
    rem = np.abs(z0 - kc) + rho
    return np.minimum(dev, rem + np.abs(G).sum(axis=1)), G, rem


def _sound_cell_fn(ev: _Evaluator, interval: Any, aff: Any, split: str,  # noqa: ANN202
                   directional: bool = True):
    """The cell function of :func:`refine_cells`: the sound certificate of a cell and each
    dimension's share of its rho (the plant blocks' and the network's variation)."""

    def cell_fn(lo: NDArray, hi: NDArray) -> tuple[CellCertificate, NDArray]:
        p0 = 0.5 * (lo + hi)
        kc = ev.exact_gains(p0)
        N = ev.N
        c_lo, c_hi = paper_coefficient_ranges(lo, hi, ev.x)
        dev, G, rho = _network_deviation(interval, aff, lo, hi, ev.x, kc)
        pl = _plant(p0)
        kw = {"plant_centre": pl, "gains_centre": (kc[:N + 1], kc[N + 1:]), "c_lo": c_lo,
              "c_hi": c_hi, "split": split}
        if G is not None and directional:
            # the norm route, then the network's linear part by direction
            cert = cell_certificate(lo, hi, g_dev=dev, g_linear=G, g_remainder=rho, **kw)
        else:
            cert = cell_certificate(lo, hi, g_dev=dev, **kw)
        nm = cert.norms
        if not np.all(np.isfinite(nm)):
            return cert, (hi - lo) / np.where(ev.span > 0, ev.span, 1.0)
        per = coefficient_deviation(c_lo, c_hi, pl.sample(ev.x), split="per-coefficient")
        at = {b: i for i, b in enumerate(cert.blocks)}
        g_coef = (nm[at["coef"], at["coef"]] if "coef" in at else
                  np.array([nm[at[f"c{i}"], at[f"c{i}"]] for i in range(1, 5)]))
        g_r, g_g = nm[at["r"], at["r"]], nm[-1, -1]
        scores = np.zeros(5)
        scores[:4] = per * g_coef
        scores[4] = 0.5 * (hi[4] - lo[4]) * g_r
        n = N + 1
        if "g1" in at:  # the scalar blocks' loop gains
            scores += np.array([nm[at[f"g{i + 1}"], -1] for i in range(5)])
        elif G is not None:
            scores += g_g * np.array([gain_norm(np.abs(G[:n, i]), np.abs(G[n:, i]))
                                      for i in range(5)])
        if G is not None:
            w = ((hi - lo) / np.where(ev.span > 0, ev.span, 1.0)) ** 2
            scores += g_g * gain_norm(rho[:n], rho[n:]) * w / max(float(w.sum()), 1e-300)
        return cert, scores

    return cell_fn


def _initial_cells(lo: NDArray, hi: NDArray, cells: tuple[int, int]
                   ) -> list[tuple[NDArray, NDArray]]:
    n_r, n_s = cells
    out = []
    r_edges = np.linspace(lo[4], hi[4], n_r + 1)
    s_edges = np.linspace(lo[0], hi[0], n_s + 1)
    for i, j in itertools.product(range(n_r), range(n_s)):
        a, b = lo.copy(), hi.copy()
        a[4], b[4] = r_edges[i], r_edges[i + 1]
        a[0], b[0] = s_edges[j], s_edges[j + 1]
        out.append((a, b))
    return out


def _cell_verdict(ev: _Evaluator, interval: Any, lo: NDArray, hi: NDArray, n_random: int,
                  rng: np.random.Generator, affine: Any = None) -> Cell:
    """A cell's error bound: per gain component the smaller of the interval bound and the affine
    bound (network form minus the exact gains' central-difference linearization), each plus the
    exact gains' sampled deviation from their own linearization or centre value (ESTIMATES)."""
    N = ev.N
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, ev.x)
    g_lo, g_hi = interval(c_lo, c_hi, lo[4], hi[4])
    p0, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    pts = [p0]
    for corner in itertools.product((0, 1), repeat=2):  # corners in (sigma1, r)
        p = p0.copy()
        p[0] = (lo[0], hi[0])[corner[0]]
        p[4] = (lo[4], hi[4])[corner[1]]
        pts.append(p)
    pts += [lo + rng.uniform(size=5) * (hi - lo) for _ in range(n_random)]
    vals = [ev(p) for p in pts]
    kc = vals[0][0]
    var = np.max([np.abs(v[0] - kc) for v in vals], axis=0)   # ESTIMATED variation
    emax = np.maximum(g_hi - (kc - var), (kc + var) - g_lo)
    if affine is not None:
        z0, Gz, rho = affine(lo, hi)
        D = np.zeros((kc.size, 5))                              # d k / d eps (central differences)
        for i in range(5):
            if h[i] > 0:
                e = np.zeros(5)
                e[i] = h[i]
                D[:, i] = 0.5 * (ev(p0 + e)[0] - ev(p0 - e)[0])
        eps = [(p - p0) / np.where(h > 0, h, 1.0) for p in pts]
        rem = np.max([np.abs(v[0] - kc - D @ z) for v, z in zip(vals, eps, strict=True)],
                     axis=0)
        e_aff = np.abs(z0 - kc) + np.abs(Gz - D).sum(axis=1) + rho + 2.0 * rem
        emax = np.minimum(emax, e_aff)
    bound = gain_norm(emax[:N + 1], emax[N + 1:])
    margin = float(min(v[2] for v in vals))
    return Cell(lower=lo, upper=hi, error_bound=float(bound), margin_estimate=margin,
                certified=bool(bound < margin and margin > 0))


def best_epsilon0(eps: dict | None) -> tuple[float, float] | None:
    """``(log10 epsilon_0, Young weight)``: the largest of the upper estimates' values (each a
    certificate of Theorem 3) in ``hyperno bounds --json``'s ``"epsilon0"``; None without (a value
    written as ``null``, a non-finite one, is skipped)."""
    up = [u for u in ((eps or {}).get("upper") or [])
          if u and u.get("converged", True) and u.get("log10_epsilon0") is not None]
    if not up:
        return None
    u = max(up, key=lambda u: u["log10_epsilon0"])
    return float(u["log10_epsilon0"]), float(u["young_weight"])


def read_epsilon0(path: str) -> float | None:
    """``log10 epsilon_0`` (the best of the upper estimates over the Young weights, see
    :func:`best_epsilon0`) from the JSON of ``hyperno bounds --json``."""
    import json

    data = json.loads(open(path).read())  # noqa: SIM115
    best = best_epsilon0(data.get("epsilon0"))
    return None if best is None else best[0]


__all__ = ["Certificate", "CertifyError", "certify_network", "network_affine",
           "network_interval", "paper_coefficient_affine",
           "paper_coefficient_ranges", "read_epsilon0", "best_epsilon0", "VERDICTS"]
