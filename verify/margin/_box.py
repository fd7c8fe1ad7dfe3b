r"""The stability margin over a parameter box: its infimum located by sampling and local search.

For the paper's family :math:`(\sigma_1..\sigma_4, r)` (:func:`hyperno.paper_2x2_plant`, the box
of its data sets), :func:`margin_over_box` evaluates :math:`\delta_c` (the certified complex
radius of :func:`~hyperno.verify.stability_margin`) at a Latin-hypercube sample, then runs a
bounded Nelder-Mead search from the smallest few. The result is an *attained* value: the margin
of a loop in the box, so an **upper bound on the infimum** (and its location); no lower bound over
the box is claimed. The Lipschitz constant printed beside it is the largest difference quotient
between sampled points: **an estimate from samples, not a bound**.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize as so
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_int

from ._margin import UnstableLoopError, complex_radius

logger = logging.getLogger(__name__)

#: The paper's parameter box (the ranges its data sets draw from; ``learn``'s ``PAPER_RANGES``).
PAPER_BOX: dict[str, tuple[float, float]] = {
    "sigma1": (3.5, 4.5), "sigma2": (0.8, 1.0), "sigma3": (20.0, 21.0), "sigma4": (10.0, 11.0),
    "r": (2.0, 5.0)}


def paper_point_margin(p: NDArray[np.float64], N: int, scheme: str = "upwind2"
                       ) -> tuple[float, bool]:
    """``(delta_c, certified)`` of ``paper_2x2_plant(p[:4], p[4])``; ``(0.0, True)`` when that
    loop is not stable (no margin)."""
    from hyperno._scenarios import paper_2x2_plant

    try:
        d, _, cert = complex_radius(paper_2x2_plant(tuple(p[:4]), float(p[4])), N,
                                    scheme=scheme)
    except UnstableLoopError:
        return 0.0, True
    return d, cert


@dataclass(frozen=True, kw_only=True)
class BoxMargin:
    r"""The margin over a box: samples, the smallest found and where.

    Attributes
    ----------
    names : tuple of str
        Parameter names (the box's keys).
    lower, upper : ndarray, shape (d,)
        The box.
    points : ndarray, shape (n, d)
        Every evaluated point (sample and search).
    delta_c : ndarray, shape (n,)
        Its margin (0 where the nominal loop is unstable).
    worst : ndarray, shape (d,)
        The point of the smallest margin found.
    inf_upper : float
        That margin: attained, so an upper bound on :math:`\inf_{\text{box}} \delta_c`.
    lipschitz_estimate : float
        Largest :math:`|\Delta\delta_c| / |\Delta p|` over pairs of sampled points (``p``
        scaled to the unit cube): an estimate from samples, **not** a bound.
    certified : bool
        Every evaluated margin passed its Hamiltonian test.
    unstable : int
        Evaluated points whose nominal loop is not stable (margin 0; on coarse grids the exact
        gains do not stabilize the whole box).
    N : int
    scheme : str
    """

    names: tuple[str, ...]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    points: NDArray[np.float64]
    delta_c: NDArray[np.float64]
    worst: NDArray[np.float64]
    inf_upper: float
    lipschitz_estimate: float
    certified: bool
    unstable: int
    N: int
    scheme: str

    def __str__(self) -> str:
        where = ", ".join(f"{n} = {v:.4g}" for n, v in zip(self.names, self.worst, strict=True))
        return (f"BoxMargin(N={self.N}, {len(self.delta_c)} loops): inf delta_c <= "
                f"{self.inf_upper:.4g} (attained at {where}; an upper bound on the infimum, no "
                f"lower bound claimed); sampled Lipschitz constant {self.lipschitz_estimate:.3g} "
                "per unit cube side (an ESTIMATE from samples, not a bound); "
                + (f"{self.unstable} evaluated loops NOT stable; " if self.unstable else "")
                + ("every margin certified" if self.certified else "NOT every margin certified"))


def margin_over_box(*, N: int = 20, box: dict[str, tuple[float, float]] | None = None,
                    samples: int = 64, starts: int = 3, max_evals: int = 60, seed: int = 0,
                    scheme: str = "upwind2") -> BoxMargin:
    """The smallest :math:`\\delta_c` over the paper family's box, by sampling and local search.

    Parameters
    ----------
    N : int
        Grid intervals of each loop.
    box : dict, optional
        ``{"sigma1": (lo, hi), ..., "r": (lo, hi)}`` (all five keys of :data:`PAPER_BOX`);
        default :data:`PAPER_BOX`.
    samples : int
        Latin-hypercube points (>= 2).
    starts : int
        Local searches (bounded Nelder-Mead) from the smallest sampled margins.
    max_evals : int
        Margin evaluations per local search.
    seed : int
        Seed of the sample.

    Returns
    -------
    BoxMargin
    """
    box = dict(PAPER_BOX if box is None else box)
    if set(box) != set(PAPER_BOX):
        raise ParameterError(name="box", value=sorted(box),
                             allowed=f"the keys {sorted(PAPER_BOX)}")
    names = tuple(PAPER_BOX)
    lo = np.array([float(box[k][0]) for k in names])
    hi = np.array([float(box[k][1]) for k in names])
    if not np.all(hi >= lo):
        raise ParameterError(name="box", value=box, allowed="lo <= hi for every parameter")
    samples = check_int("samples", samples, low=2)
    starts = check_int("starts", starts, low=0)
    rng = np.random.default_rng(seed)
    d = lo.size
    cube = (np.stack([rng.permutation(samples) for _ in range(d)], axis=1)
            + rng.uniform(size=(samples, d))) / samples
    pts: list[NDArray] = []
    vals: list[float] = []
    certs: list[bool] = []

    def f(z: NDArray) -> float:
        p = lo + np.clip(z, 0.0, 1.0) * (hi - lo)
        v, c = paper_point_margin(p, N, scheme)
        pts.append(p)
        vals.append(v)
        certs.append(c)
        return v

    sampled = np.array([f(z) for z in cube])
    span = hi - lo
    span[span == 0] = 1.0
    Z = (np.array(pts) - lo) / span
    dist = np.linalg.norm(Z[:, None] - Z[None, :], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.abs(sampled[:, None] - sampled[None, :]) / dist
    lip = float(np.nanmax(np.where(dist > 0, q, np.nan))) if samples > 1 else math.nan
    for k in np.argsort(sampled)[:starts]:
        so.minimize(f, cube[k], method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                    options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-6})
    P, V = np.array(pts), np.array(vals)
    k = int(np.argmin(V))
    out = BoxMargin(names=names, lower=lo, upper=hi, points=P, delta_c=V, worst=P[k],
                    inf_upper=float(V[k]), lipschitz_estimate=lip, certified=all(certs),
                    unstable=int(np.sum(V == 0.0)), N=N,
                    scheme=scheme)
    logger.debug("%s", out)
    return out


def margin_grid(r_values: NDArray, sigma1_values: NDArray, *, N: int = 20,
                box: dict[str, tuple[float, float]] | None = None, scheme: str = "upwind2"
                ) -> NDArray[np.float64]:
    """:math:`\\delta_c` on the (r, sigma_1) plane, the other sigmas at the box's centre;
    shape (len(sigma1_values), len(r_values))."""
    box = dict(PAPER_BOX if box is None else box)
    mid = [0.5 * (box[k][0] + box[k][1]) for k in ("sigma2", "sigma3", "sigma4")]
    out = np.empty((len(sigma1_values), len(r_values)))
    for i, s1 in enumerate(sigma1_values):
        for j, r in enumerate(r_values):
            out[i, j] = paper_point_margin(np.array([s1, *mid, r]), N, scheme)[0]
    return out


@dataclass(frozen=True, kw_only=True)
class SetMargin:
    r"""The margin sampled over a :class:`~hyperno.verify.ParameterSet` (a scenario's projection
    box in the Chebyshev parametrization of ``hyperno bounds``).

    Attributes
    ----------
    name : str
    points : ndarray, shape (n, n_vars)
        The sampled Chebyshev variables (last: r).
    delta_c : ndarray, shape (n,)
        Their margins (0 where the exact-gain loop is not stable).
    worst : ndarray, shape (n_vars,)
    inf_upper : float
        Smallest sampled margin: attained, an upper bound on the infimum over the set.
    unstable : int
        Sampled plants whose exact-gain loop on this grid is not stable.
    certified : bool
    N : int
    """

    name: str
    points: NDArray[np.float64]
    delta_c: NDArray[np.float64]
    worst: NDArray[np.float64]
    inf_upper: float
    unstable: int
    certified: bool
    N: int

    def __str__(self) -> str:
        return (f"SetMargin({self.name}, N={self.N}, {len(self.delta_c)} sampled plants): "
                f"inf delta_c <= {self.inf_upper:.4g} (attained; an upper bound on the "
                f"infimum, no lower bound claimed); {self.unstable} sampled loops NOT stable; "
                f"median delta_c {float(np.median(self.delta_c)):.4g}; "
                + ("every margin certified" if self.certified else "NOT every margin certified"))


def margin_over_set(pset: Any, *, N: int = 20, samples: int = 32, seed: int = 0,
                    scheme: str = "upwind2") -> SetMargin:
    """:math:`\\delta_c` at ``samples`` plants of ``pset``'s Chebyshev subset (its own sampler:
    random polynomials scaled into the set, and extreme constants / ramps), at ``N``."""
    samples = check_int("samples", samples, low=1)
    z = pset.sample(np.random.default_rng(seed), samples)
    vals, certs = [], []
    for row in z:
        try:
            d, _, c = complex_radius(pset.plant(row), N, scheme=scheme)
        except UnstableLoopError:
            d, c = 0.0, True
        vals.append(d)
        certs.append(c)
    V = np.array(vals)
    k = int(np.argmin(V))
    out = SetMargin(name=pset.name, points=z, delta_c=V, worst=z[k], inf_upper=float(V[k]),
                    unstable=int(np.sum(V == 0.0)), certified=all(certs), N=N)
    logger.debug("%s", out)
    return out
