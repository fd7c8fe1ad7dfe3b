r"""The compact parameter set of the stability proof, and its Chebyshev parametrization.

The paper's Lemma 2 bounds the kernels over the set of estimates the projection keeps,
:math:`\|\hat c_i\|_\infty \le \bar c_i`, :math:`|\hat r| \le \bar r` (eq. bounds). The supremum
of :math:`|K|` over merely bounded coefficients and over smooth ones differ, so a set here also
states its smoothness class: :math:`|c_i'| \le \bar c_i'` on [0, 1]. The upper estimates of
:mod:`hyperno.verify._bounds` use the amplitude bounds (and, for the majorant, :math:`\bar c_4'`);
the lower estimates search the finite-dimensional subset of Chebyshev polynomials of a given
degree that satisfy both bounds, which lies in the set, so every kernel they find is a kernel of
the set.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_int, check_positive, check_sequence
from hyperno.symbolic import Plant2x2


class ParameterSetError(ParameterError):
    """A parameter set is malformed or does not contain the plant it must contain."""


def _nonneg(name: str, v: object) -> float:
    return check_positive(name, v, allow_zero=True, error=ParameterSetError)


def chebyshev_matrices(degree: int, x: NDArray[np.float64]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Values and x-derivatives of :math:`T_k(2x - 1)`, ``k = 0..degree``, at ``x``.

    Returns
    -------
    (V, D) : ndarrays, shape (len(x), degree + 1)
        ``c(x) = V @ a`` and ``c'(x) = D @ a`` for coefficients ``a``.
    """
    t = 2.0 * np.asarray(x, dtype=np.float64) - 1.0
    V = np.polynomial.chebyshev.chebvander(t, degree)
    D = np.zeros_like(V)
    for k in range(1, degree + 1):
        e = np.zeros(degree + 1)
        e[k] = 1.0
        D[:, k] = 2.0 * np.polynomial.chebyshev.chebval(t, np.polynomial.chebyshev.chebder(e))
    return V, D


def _chebyshev_function(a: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.polynomial.chebyshev.chebval(2.0 * np.asarray(x) - 1.0, a)


def _ramp(sgn: float, b: float, beta: float, s0: float, x: NDArray[np.float64]
          ) -> NDArray[np.float64]:
    return sgn * np.clip(b - beta * (x - s0), -b, b)


@dataclass(frozen=True, kw_only=True)
class ParameterSet:
    r"""A compact set of plant parameters for the bounds of Lemma 2 and Theorem 3.

    .. math::

        \mathcal P = \{(c_1, .., c_4, r) : \|c_i\|_\infty \le \bar c_i,\
            \|c_i'\|_\infty \le \bar c_i',\ |r| \le \bar r\}, \quad \lambda, \mu \text{ fixed.}

    Parameters
    ----------
    lam, mu : float
        Transport speeds on the unit interval (1/s), > 0.
    c_bounds : tuple of 4 floats
        :math:`\bar c_1 .. \bar c_4` (1/s), finite, >= 0; a zero bound means the coefficient is
        known to be zero (not estimated).
    r_bound : float
        :math:`\bar r` (dimensionless), finite, >= 0.
    slope_bounds : tuple of 4 floats
        :math:`\bar c_1' .. \bar c_4'` (1/s per unit length), finite, >= 0: the smoothness class.
    degree : int
        Chebyshev degree (>= 0) of the subset the lower estimates search.
    name : str
    """

    lam: float
    mu: float
    c_bounds: tuple[float, float, float, float]
    r_bound: float
    slope_bounds: tuple[float, float, float, float]
    degree: int = 12
    name: str = "custom"

    def __post_init__(self) -> None:
        Plant2x2(lam=self.lam, mu=self.mu)  # lam, mu finite and > 0
        for field in ("c_bounds", "slope_bounds"):
            object.__setattr__(self, field, check_sequence(field, getattr(self, field), 4,
                                                           _nonneg, error=ParameterSetError))
        object.__setattr__(self, "r_bound", _nonneg("r_bound", self.r_bound))
        object.__setattr__(self, "lam", float(self.lam))
        object.__setattr__(self, "mu", float(self.mu))
        check_int("degree", self.degree, low=0, high=40, error=ParameterSetError)

    @property
    def active(self) -> tuple[int, ...]:
        """Indices of the coefficients that may be non-zero (``c_bounds[i] > 0``)."""
        return tuple(i for i, b in enumerate(self.c_bounds) if b > 0)

    def violations(self, plant: Plant2x2, points: int = 2001) -> list[str]:
        """Why ``plant`` is not in the set (empty if it is), checked on ``points`` grid points
        (slopes by second-order differences, with a relative slack of 1e-3 for their error)."""
        out = []
        for name, a, b in (("lam", plant.lam, self.lam), ("mu", plant.mu, self.mu)):
            if not math.isclose(a, b, rel_tol=1e-12):
                out.append(f"{name} = {a:g} differs from the set's {name} = {b:g}")
        if abs(plant.r) > self.r_bound * (1 + 1e-12):
            out.append(f"|r| = {abs(plant.r):g} > r_bound = {self.r_bound:g}")
        x = np.linspace(0.0, 1.0, points)
        c = plant.sample(x)
        for i in range(4):
            amp = float(np.abs(c[i]).max())
            if amp > self.c_bounds[i] * (1 + 1e-12) + 1e-15:
                out.append(f"max |c{i + 1}| = {amp:g} > c_bounds[{i}] = {self.c_bounds[i]:g}")
            slope = float(np.abs(np.gradient(c[i], x, edge_order=2)).max())
            if slope > self.slope_bounds[i] * (1 + 1e-3) + 1e-12:
                out.append(f"max |c{i + 1}'| = {slope:g} > slope_bounds[{i}] = "
                           f"{self.slope_bounds[i]:g}")
        return out

    def check_contains(self, plant: Plant2x2) -> None:
        """Raise :class:`ParameterSetError` unless ``plant`` lies in the set."""
        bad = self.violations(plant)
        if bad:
            raise ParameterSetError(f"the parameter set {self.name!r} does not contain the "
                                    f"plant: {'; '.join(bad)}. Widen the bounds.",
                                    name="plant", value=plant,
                                    allowed=f"a plant of the set {self.name!r}")

    # -- the Chebyshev subset -------------------------------------------------------------
    @property
    def n_vars(self) -> int:
        """Number of NLP variables: ``degree + 1`` per active coefficient, and ``r``."""
        return len(self.active) * (self.degree + 1) + 1

    def coefficients(self, z: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``c1 .. c4`` at ``x`` (shape (4, len(x))) from the variables ``z`` (last one is r)."""
        V, _ = chebyshev_matrices(self.degree, x)
        c = np.zeros((4, len(x)))
        d = self.degree + 1
        for k, i in enumerate(self.active):
            c[i] = V @ z[k * d:(k + 1) * d]
        return c

    def plant(self, z: NDArray[np.float64]) -> Plant2x2:
        """The plant of the variables ``z`` (coefficients as functions of x)."""
        d = self.degree + 1
        kw: dict = {}
        for k, i in enumerate(self.active):
            a = np.array(z[k * d:(k + 1) * d], dtype=np.float64)
            kw[f"c{i + 1}"] = functools.partial(_chebyshev_function, a)
        return Plant2x2(lam=self.lam, mu=self.mu, r=float(z[-1]), **kw)

    def constraint_points(self) -> NDArray[np.float64]:
        """Points where the NLP imposes the bounds (Chebyshev-Lobatto, 4 (degree + 1) + 1)."""
        m = 4 * (self.degree + 1) + 1
        return 0.5 * (1.0 - np.cos(np.pi * np.arange(m) / (m - 1)))

    def scale_into(self, z: NDArray[np.float64], points: int = 2001) -> NDArray[np.float64]:
        """``z`` with each coefficient scaled down until it meets both bounds on ``points`` grid
        points (and ``r`` clipped), so that the plant lies in the set."""
        z = np.array(z, dtype=np.float64)
        x = np.linspace(0.0, 1.0, points)
        V, D = chebyshev_matrices(self.degree, x)
        d = self.degree + 1
        for k, i in enumerate(self.active):
            a = z[k * d:(k + 1) * d]
            amp, slope = np.abs(V @ a).max(), np.abs(D @ a).max()
            s = 1.0
            if amp > 0:
                s = min(s, self.c_bounds[i] / amp)
            if slope > 0:
                s = min(s, self.slope_bounds[i] / slope)
            z[k * d:(k + 1) * d] = a * s * (1 - 1e-9)
        z[-1] = float(np.clip(z[-1], -self.r_bound, self.r_bound))
        return z

    def sample(self, rng: np.random.Generator, count: int) -> NDArray[np.float64]:
        """``count`` random points of the Chebyshev subset, shape (count, n_vars).

        Half are random polynomials (coefficients ~ N(0, 1/(k+1)^2), scaled into the set by a
        factor drawn in [0.5, 1] of the largest admissible), half are constants at
        ``+- c_bounds`` with random signs (every second of them with ``c4`` instead a steepest
        ramp between its bounds, interpolated by the Chebyshev polynomial and scaled into the
        set); ``r`` is uniform in ``[-r_bound, r_bound]``, or at ``+- r_bound`` for the
        constants.
        """
        d = self.degree + 1
        out = np.zeros((count, self.n_vars))
        for s in range(count):
            z = np.zeros(self.n_vars)
            if s % 2 == 0:
                for k, _ in enumerate(self.active):
                    z[k * d:(k + 1) * d] = rng.normal(size=d) / (1.0 + np.arange(d))
                z[-1] = rng.uniform(-self.r_bound, self.r_bound)
                big = self.scale_into(z * 1e6)  # the largest admissible multiple
                ratio = rng.uniform(0.5, 1.0)
                z = big * ratio
                z[-1] = rng.uniform(-self.r_bound, self.r_bound)
            else:
                for k, i in enumerate(self.active):
                    z[k * d] = rng.choice([-1.0, 1.0]) * self.c_bounds[i] * (1 - 1e-9)
                z[-1] = rng.choice([-1.0, 1.0]) * self.r_bound
                if s % 4 == 3 and 3 in self.active and self.slope_bounds[3] > 0:
                    # c4 a steepest ramp between its bounds, from a random height
                    k = self.active.index(3)
                    b, beta = self.c_bounds[3], self.slope_bounds[3]
                    s0 = rng.uniform(-0.5, 0.5) * 2 * b / beta
                    sgn = rng.choice([-1.0, 1.0])
                    z[k * d:(k + 1) * d] = self.fit(functools.partial(_ramp, sgn, b, beta, s0))
                    z = self.scale_into(z)
            out[s] = z
        return out

    def fit(self, f: Any) -> NDArray[np.float64]:
        """Chebyshev coefficients (degree :attr:`degree`) interpolating ``f`` at the
        Chebyshev points of [0, 1] (not scaled into the set)."""
        m = self.degree + 1
        x = 0.5 * (1.0 - np.cos(np.pi * (np.arange(m) + 0.5) / m))
        V, _ = chebyshev_matrices(self.degree, x)
        return np.linalg.solve(V, np.asarray(f(x), dtype=np.float64))


PAPER_2X2_SLOPES = (21.0, 1.0, 21.0, 11.0)
"""Slope bounds of ``paper-2x2``: the paper's training family (Section 5.1) has
:math:`\\sigma_1 \\in [3.5, 4.5]`, :math:`\\sigma_2 \\in [0.8, 1]`, :math:`\\sigma_3 \\in [20, 21]`,
:math:`\\sigma_4 \\in [10, 11]`, so :math:`|c_1'| \\le \\sigma_1^2 \\le 20.25` (at x = 1),
:math:`|c_2'| \\le \\sigma_2^2 \\le 1`, :math:`|c_3'| \\le \\sigma_3 \\le 21`,
:math:`|c_4'| \\le \\sigma_4 \\le 11`; rounded up."""


def paper_2x2_set(degree: int = 12) -> ParameterSet:
    """``paper-2x2``: lam = mu = 1, c-bar = 3 each and r-bar = 6 (the scenario's
    ``AdaptationOptions``), slopes :data:`PAPER_2X2_SLOPES`; contains the paper's test plant."""
    from hyperno._scenarios import paper_2x2_plant, paper_2x2_scenario

    sc = paper_2x2_scenario()
    s = ParameterSet(lam=sc.plant.lam, mu=sc.plant.mu, c_bounds=sc.adaptation.c_bounds,
                     r_bound=sc.adaptation.r_bound, slope_bounds=PAPER_2X2_SLOPES,
                     degree=degree, name="paper-2x2")
    s.check_contains(paper_2x2_plant())
    return s


def paper_arz_set(degree: int = 12) -> ParameterSet:
    r"""``paper-arz``: the linearized ARZ model on the unit interval (lam = v*/L,
    mu = (gamma p* - v*)/L), only :math:`c_3 = c(x)` estimated, with
    :math:`\bar c_3` from :func:`hyperno.discretize.arz_adaptation` (twice the larger of
    :math:`|c|` for the true and the guessed relaxation time), :math:`c_1 = c_2 = c_4 = 0`
    (known, bound 0), :math:`\bar r = |r_0| + 1` (the adaptation's bound; r is known),
    and :math:`|c_3'| \le 2 L/(\tau_{min}^2 v^*)` with :math:`\tau_{min}` the smaller of the
    two relaxation times (``|c'| = L/(tau^2 v*) e^{-L x/(tau v*)}``)."""
    from hyperno._scenarios import paper_arz_scenario

    sc = paper_arz_scenario()
    arz, opts = sc.arz, sc.adaptation
    tau_min = min(arz.tau, sc.tau_guess)
    slope = 2.0 * arz.length / (tau_min**2 * arz.v_star)
    plant = arz.to_plant2x2()
    s = ParameterSet(lam=plant.lam, mu=plant.mu, c_bounds=(0.0, 0.0, float(opts.c_bounds[2]), 0.0),
                     r_bound=opts.r_bound, slope_bounds=(0.0, 0.0, slope, 0.0), degree=degree,
                     name="paper-arz")
    s.check_contains(plant)
    return s


PARAMETER_SETS = {"paper-2x2": paper_2x2_set, "paper-arz": paper_arz_set}
"""Presets by scenario name."""


def parameter_set(name: str, degree: int = 12) -> ParameterSet:
    """The preset ``name`` (one of :data:`PARAMETER_SETS`)."""
    if name not in PARAMETER_SETS:
        choices = ", ".join(repr(k) for k in PARAMETER_SETS)
        raise ParameterSetError(f"unknown scenario {name!r}; choose one of {choices}.",
                                name="name", value=name, allowed=f"one of {choices}")
    return PARAMETER_SETS[name](degree)
