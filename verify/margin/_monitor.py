r"""A run-time monitor for a gain network in the loop: :class:`MonitoredKernels`.

The adaptive loop's estimates move, so a margin for frozen parameters is no proof for it. The
monitor watches the quantity the margin is about, at run time: at *check* calls it computes the
exact gains at the current estimates and the frozen-parameter margin :math:`\delta_c` there
(:func:`~hyperno.verify.margin._margin.complex_radius`), and the network's error
:math:`\|\hat k - k\|`. Between checks it bounds the error by the last checked error plus
:math:`L\,\|(\hat c, \hat r) - (\hat c, \hat r)_{\text{check}}\|` with :math:`L` the largest
difference quotient of the error seen between checks (an **estimate**, not a Lipschitz bound);
when that bound would reach :math:`\theta\,\delta_c` it checks at once. When a checked error
reaches :math:`\theta\,\delta_c` (or the frozen loop has no margin), it returns the exact gains
instead (a *fallback*) until a later check passes. Every call is recorded.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import check_int, check_positive

from ._margin import UnstableLoopError, complex_radius, gain_norm

logger = logging.getLogger(__name__)


@dataclass
class MonitorRecord:
    """What :class:`MonitoredKernels` saw, one entry per ``gains`` call."""

    bound: list[float] = field(default_factory=list)
    """The error bound used at the call (the checked error at a check call)."""
    margin: list[float] = field(default_factory=list)
    """The frozen-parameter margin :math:`\\delta_c` it was compared with."""
    checked: list[bool] = field(default_factory=list)
    fallback: list[bool] = field(default_factory=list)
    """Whether the exact gains were returned."""

    @property
    def checks(self) -> int:
        return int(sum(self.checked))

    @property
    def fallbacks(self) -> int:
        return int(sum(self.fallback))

    def worst_fraction(self) -> float:
        """Largest ``bound / margin`` over the calls that used the network (0 if none)."""
        q = [b / m if m > 0 else math.inf for b, m, f in
             zip(self.bound, self.margin, self.fallback, strict=True) if not f]
        return max(q, default=0.0)


class MonitoredKernels:
    r"""A :class:`~hyperno.discretize.KernelProvider` that checks a network against the exact
    gains and the loop's margin, and falls back to the exact gains.

    Parameters
    ----------
    network : KernelProvider
        The provider watched (a :class:`~hyperno.learn.NetworkKernels`, or any provider).
    every : int
        Check every this many calls (>= 1), and whenever the bound would cross the threshold.
    fraction : float
        :math:`\theta \in (0, 1]`: the error must stay below :math:`\theta\,\delta_c`.
    N : int, optional
        Grid intervals (default ``network.N``).
    lam, mu : float
        Transport speeds of the loop (for the exact gains and the margin).
    exact : KernelProvider, optional
        Default: the exact compiled solver on the grid.
    scheme : str
        Plant scheme of the margin.
    margin_every : int
        Recompute the margin at every this many regular checks (>= 1; the exact error is
        computed at every check, and at every call while the exact gains are in use). The
        margin varies slowly with the estimates; it is the cost of a check (a Hamiltonian
        eigenvalue problem), so larger values cut the overhead.
    margin_travel : float, optional
        Also recompute the margin at a regular check when the estimates have moved, since the
        margin's point, by more than this fraction of their norm (RMS over the nodes): a margin
        refreshed where the estimates move and kept where they rest. A heuristic: the margin's
        own variation between refreshes is not bounded.

    Attributes
    ----------
    record : MonitorRecord
    """

    def __init__(self, network: Any, *, every: int = 10, fraction: float = 0.5,
                 N: int | None = None, lam: float = 1.0, mu: float = 1.0,
                 exact: Any = None, scheme: str = "upwind2", margin_every: int = 1,
                 margin_travel: float | None = None) -> None:
        from hyperno.discretize.loop._controllers import ExactKernels

        self.network = network
        self.every = check_int("every", every, low=1)
        self.fraction = check_positive("fraction", fraction)
        if self.fraction > 1:
            raise ValueError(f"fraction = {fraction} is out of range; allowed: 0 < fraction <= 1.")
        self.N = int(N if N is not None else network.N)
        self.lam, self.mu = float(lam), float(mu)
        self.exact = exact or ExactKernels.for_grid(self.lam, self.mu, self.N)
        self.scheme = scheme
        self.margin_every = check_int("margin_every", margin_every, low=1)
        self.margin_travel = (None if margin_travel is None
                              else check_positive("margin_travel", margin_travel))
        self.record = MonitorRecord()
        self._reset_state()

    def _reset_state(self) -> None:
        self._calls = 0
        self._checks = 0
        self._last: tuple[NDArray, float, float, float] | None = None  # (p, err, margin, L)
        self._fallback = False
        self._p_margin: NDArray | None = None

    def _margin(self, c: NDArray, r: float, k: tuple[NDArray, NDArray]) -> float:
        from hyperno.symbolic import Plant2x2

        plant = Plant2x2(lam=self.lam, mu=self.mu, c1=c[0], c2=c[1], c3=c[2], c4=c[3], r=r)
        try:
            _, low, _ = complex_radius(plant, self.N, scheme=self.scheme, gains=k)
        except UnstableLoopError:
            return 0.0
        return low

    def gains(self, c: NDArray[np.float64], r: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        c = np.asarray(c, dtype=float)
        r = float(r)
        p = np.concatenate([c.ravel(), [r]])
        kh = self.network.gains(c, r)
        rec = self.record
        bound = math.inf
        if self._last is not None:
            p0, err0, margin0, L = self._last
            bound = err0 + L * float(np.linalg.norm(p - p0)) / math.sqrt(self.N)
        regular = self._last is None or self._calls % self.every == 0
        check = regular or self._fallback or bound >= self.fraction * self._last[2]
        self._calls += 1
        if not check:
            rec.bound.append(bound)
            rec.margin.append(self._last[2])
            rec.checked.append(False)
            rec.fallback.append(False)
            return kh
        k = self.exact.gains(c, r)
        e = np.concatenate(kh) - np.concatenate(k)
        err = gain_norm(e[:self.N + 1], e[self.N + 1:])
        moved = False
        if regular and self.margin_travel is not None and self._p_margin is not None:
            scale = float(np.linalg.norm(self._p_margin)) + 1e-300
            moved = float(np.linalg.norm(p - self._p_margin)) > self.margin_travel * scale
        if self._last is None or (regular and (self._checks % self.margin_every == 0 or moved)):
            margin = self._margin(c, r, k)
            self._p_margin = p
        else:
            margin = self._last[2]
        if regular:
            self._checks += 1
        L = 0.0
        if self._last is not None:
            p0, err0, _, L0 = self._last
            d = float(np.linalg.norm(p - p0)) / math.sqrt(self.N)
            L = max(L0, abs(err - err0) / d) if d > 0 else L0
        self._last = (p, err, margin, L)
        fb = not (err < self.fraction * margin)
        if fb and not self._fallback:
            logger.info("monitor: network gain error %.3g >= %.2f x margin %.3g at call %d; "
                        "using the exact gains", err, self.fraction, margin, self._calls)
        self._fallback = fb
        rec.bound.append(err)
        rec.margin.append(margin)
        rec.checked.append(True)
        rec.fallback.append(fb)
        return (np.asarray(k[0], float), np.asarray(k[1], float)) if fb else kh

    def summary(self) -> str:
        """One line: the worst error fraction of the margin, the checks and the fallbacks."""
        rec = self.record
        return (f"monitor: {len(rec.bound)} gain calls, {rec.checks} checks, {rec.fallbacks} "
                "with the exact gains (fallback); where the network was used, its gain error "
                f"stayed at or below {rec.worst_fraction():.3g} of the frozen margin delta_c "
                "(checked errors exact; between checks bounded with a sampled difference "
                "quotient, an ESTIMATE)")
