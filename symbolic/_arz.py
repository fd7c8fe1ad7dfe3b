r"""The Aw-Rascle-Zhang traffic model, its equilibrium and its linearisation (ERRATA 3 and 4).

.. math::

    \rho_t + (\rho v)_x = 0, \qquad (v + p(\rho))_t + v (v + p(\rho))_x = \frac{V(\rho) - v}{\tau},

    p(\rho) = v_m (\rho/\rho_m)^\gamma, \qquad V(\rho) = v_m - p(\rho) \ \text{(Greenshields)},

with inflow :math:`\rho(0) v(0) = q^* = \rho^* v^*` and speed limit :math:`v(L) = v^* + U`. With
:math:`w = v + p(\rho)`, :math:`u_1 = (w - w^*) e^{x/(\tau v^*)}` and :math:`m_1 = v - v^*`, the
linearisation is the 2x2 plant with :math:`\lambda = v^*`, :math:`\mu = \gamma p^* - v^*`,
:math:`c(x) = -e^{-x/(\tau v^*)}/\tau` (in the :math:`m_1` equation) and
:math:`u_1(0) = r_0 m_1(0)`, :math:`r_0 = (v^* - \gamma p^*)/v^*` (the derivative :math:`V'`, not
:math:`V`). Units are SI throughout: m, s, veh/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import check_positive

from ._plant import Plant2x2, PlantParameterError


def veh_per_km(value: float) -> float:
    """Density in veh/km to veh/m."""
    return value / 1000.0


def to_veh_per_km(value: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
    """Density in veh/m to veh/km."""
    return value * 1000.0


def kmh(value: float) -> float:
    """Speed in km/h to m/s."""
    return value / 3.6


@dataclass(frozen=True, kw_only=True, eq=False)
class ARZ:
    """ARZ model on a road of ``length`` m around the congested equilibrium ``rho_star``.

    Parameters
    ----------
    v_max : float
        Free-flow speed :math:`v_m` (m/s).
    rho_max : float
        Jam density :math:`\\rho_m` (veh/m; see :func:`veh_per_km`).
    rho_star : float
        Equilibrium density (veh/m), in the congested regime.
    tau : float
        Relaxation time (s).
    gamma : float
        Pressure exponent (the paper's :math:`\\gamma`; not the Lyapunov weight, ERRATA 6).
    length : float
        Road length :math:`L` (m).
    v_star : float, optional
        If given, it must equal :math:`V(\\rho^*)` (ERRATA 4: the paper prints 36 m/s where the
        model gives 10 m/s); otherwise it is computed.
    """

    v_max: float
    rho_max: float
    rho_star: float
    tau: float
    gamma: float
    length: float
    v_star: float | None = None

    def __post_init__(self) -> None:
        for name in ("v_max", "rho_max", "rho_star", "tau", "gamma", "length"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name),
                                                         error=PlantParameterError))
        if self.rho_star >= self.rho_max:
            raise PlantParameterError(
                f"rho_star = {self.rho_star:g} veh/m is out of range; allowed: below "
                f"rho_max = {self.rho_max:g} veh/m.", name="rho_star", value=self.rho_star,
                allowed=f"< rho_max = {self.rho_max:g}")
        v_eq = self.V(self.rho_star)
        if self.v_star is not None and not math.isclose(self.v_star, v_eq, rel_tol=1e-9):
            raise PlantParameterError(
                f"v_star = {self.v_star:g} m/s is not on the fundamental diagram: "
                f"V(rho_star) = {v_eq:.6g} m/s (ERRATA item 4); leave v_star out to compute it.")
        object.__setattr__(self, "v_star", v_eq)
        if self.mu <= 0:
            rho_c = self.rho_max * (1 + self.gamma) ** (-1 / self.gamma)
            raise PlantParameterError(
                f"rho_star = {self.rho_star:g} veh/m is in free flow: mu = gamma p* - v* = "
                f"{self.mu:.4g} m/s <= 0. The 2x2 boundary-control form needs congested "
                f"traffic, rho_star > {rho_c:.6g} veh/m ({to_veh_per_km(rho_c):.4g} veh/km).")

    # fundamental diagram -------------------------------------------------------------------
    def p(self, rho: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """Traffic pressure :math:`p(\\rho) = v_m (\\rho/\\rho_m)^\\gamma` (m/s)."""
        return self.v_max * (np.asarray(rho) / self.rho_max) ** self.gamma

    def V(self, rho: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """Equilibrium speed :math:`V(\\rho) = v_m - p(\\rho)` (m/s)."""
        return self.v_max - self.p(rho)

    def rho_of_p(self, p: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """Inverse of :meth:`p` (veh/m); ``p`` is clipped at 0."""
        return self.rho_max * (np.maximum(p, 0.0) / self.v_max) ** (1 / self.gamma)

    @property
    def p_star(self) -> float:
        return float(self.p(self.rho_star))

    @property
    def q_star(self) -> float:
        """Equilibrium flux :math:`\\rho^* v^*` (veh/s)."""
        return self.rho_star * float(self.v_star)

    @property
    def lam(self) -> float:
        """Speed of :math:`u_1` (m/s): :math:`v^*`."""
        return float(self.v_star)

    @property
    def mu(self) -> float:
        """Speed of :math:`m_1` (m/s): :math:`\\gamma p^* - v^*`."""
        return self.gamma * self.p_star - float(self.v_star)

    @property
    def r0(self) -> float:
        """:math:`r_0 = (\\rho^* V'(\\rho^*) + v^*)/v^* = (v^* - \\gamma p^*)/v^*`."""
        return (float(self.v_star) - self.gamma * self.p_star) / float(self.v_star)

    def c(self, x: NDArray[np.float64], tau: float | None = None) -> NDArray[np.float64]:
        """:math:`c(x) = -e^{-x/(\\tau v^*)}/\\tau` at physical ``x`` (m), in 1/s."""
        tau = self.tau if tau is None else tau
        return -np.exp(-np.asarray(x) / (tau * float(self.v_star))) / tau

    # the 2x2 form ------------------------------------------------------------------------
    def to_plant2x2(self, tau: float | None = None) -> Plant2x2:
        """The linearised model on the unit interval :math:`\\tilde x = x/L`.

        Speeds become :math:`v^*/L` and :math:`(\\gamma p^* - v^*)/L` (1/s); :math:`c_3(\\tilde x)
        = c(L \\tilde x)`; the other coefficients are zero and :math:`r = r_0`.
        """
        L = self.length
        return Plant2x2(lam=self.lam / L, mu=self.mu / L,
                        c3=lambda xt: self.c(L * np.asarray(xt), tau), r=self.r0)

    def to_characteristic(
        self, rho: NDArray[np.float64], v: NDArray[np.float64], x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(rho, v) at physical ``x`` (m) to :math:`(u_1, m_1)` (m/s)."""
        w = v + self.p(rho)
        w_star = float(self.v_star) + self.p_star
        return (w - w_star) * np.exp(x / (self.tau * float(self.v_star))), v - float(self.v_star)

    def from_characteristic(
        self, u1: NDArray[np.float64], m1: NDArray[np.float64], x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Inverse of :meth:`to_characteristic`: returns (rho, v)."""
        v = m1 + float(self.v_star)
        w = u1 * np.exp(-x / (self.tau * float(self.v_star))) + float(self.v_star) + self.p_star
        return self.rho_of_p(w - v), v


def paper_arz() -> ARZ:
    """The paper's ARZ example: L = 600 m, v_m = 40 m/s, rho_m = 160 veh/km, rho* = 120 veh/km,
    tau = 60 s, gamma = 1 (so v* = 10 m/s, ERRATA 4)."""
    return ARZ(v_max=40.0, rho_max=veh_per_km(160.0), rho_star=veh_per_km(120.0), tau=60.0,
               gamma=1.0, length=600.0)
