r"""Passive identifier and projection update laws on the node grid (paper eqs. 7-10, lawc12).

.. math::

    \hat u_t = -\lambda \hat u_x + \hat c_1 u + \hat c_2 m + \rho_I e_1 \|\varpi\|^2, \quad
    \hat m_t = \mu \hat m_x + \hat c_3 u + \hat c_4 m + \rho_I e_2 \|\varpi\|^2,

    \hat u(0) = \frac{\hat r m(0) + u(0) m(0)^2}{1 + m(0)^2}\ \text{(ERRATA item 2)}, \qquad
    \hat m(1) = U,

    \hat c_{1t} = \mathrm{Proj}_{\bar c_1}\{\gamma_1 e^{-\gamma_w x} e_1 u, \hat c_1\}, \ldots,
    \dot{\hat r} = \mathrm{Proj}_{\bar r}\{\gamma_5 e_1(0) m(0), \hat r\}.

The damping term is stiff for large states and is applied by its exact flow after each step
(:meth:`PassiveIdentifier.damp`); the rest is explicit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import Coefficient, sample_coefficient

from ._transport import TransportScheme, trapezoid


@dataclass(frozen=True, kw_only=True)
class AdaptationOptions:
    """Design gains, bounds and initial estimates of the identifier and the update laws."""

    weight: float = 1.0
    """Lyapunov weight :math:`\\gamma_w` of :math:`e^{\\mp\\gamma_w x}` in the update laws
    (the paper's :math:`\\gamma`, renamed: ERRATA item 6)."""
    gains: tuple[float, float, float, float, float] = (20.0, 20.0, 20.0, 20.0, 20.0)
    """Update gains :math:`\\gamma_1 .. \\gamma_5` for :math:`\\hat c_1 .. \\hat c_4, \\hat r`."""
    identifier_gain: float = 1.0
    """:math:`\\rho_I > 0` of the identifier's damping term (the paper's :math:`\\rho`)."""
    c_bounds: tuple[float, float, float, float] = (5.0, 5.0, 5.0, 5.0)
    """Bounds :math:`\\bar c_i` of the projection (must exceed the true sup norms)."""
    r_bound: float = 10.0
    """Bound :math:`\\bar r` of the projection."""
    c_hat0: tuple[Coefficient, Coefficient, Coefficient, Coefficient] = (0.0, 0.0, 0.0, 0.0)
    """Initial estimates :math:`\\hat c_i(x, 0)`."""
    r_hat0: float = 0.0
    """Initial estimate :math:`\\hat r(0)`."""
    adapt: tuple[bool, bool, bool, bool, bool] = (True, True, True, True, True)
    """Which of ``c1 .. c4, r`` are estimated; the others stay at their initial estimate."""
    identifier_init: str = "zero"
    """Initial identifier state: ``"zero"``, or ``"measured"`` (the plant's initial state, so
    that the identifier errors start at zero and V1 holds only the parameter errors)."""
    identifier_bc: str = "corrected"
    r"""``"corrected"`` (ERRATA item 2) or ``"as_printed"``: the paper's
    :math:`\hat u(0) = (\hat r u(0) + u(0) m(0)^2)/(1 + m(0)^2)`, kept only to show it is wrong."""

    def __post_init__(self) -> None:
        if self.identifier_init not in ("zero", "measured"):
            raise ValueError("identifier_init must be 'zero' or 'measured'; "
                             f"got {self.identifier_init!r}.")
        if self.identifier_bc not in ("corrected", "as_printed"):
            raise ValueError("identifier_bc must be 'corrected' or 'as_printed'; "
                             f"got {self.identifier_bc!r}.")
        def positive(name: str, v: float) -> None:
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is out of range; it must be finite and > 0.")

        positive("weight", self.weight)
        positive("identifier_gain", self.identifier_gain)
        positive("r_bound", self.r_bound)
        if len(self.gains) != 5 or len(self.c_bounds) != 4 or len(self.adapt) != 5:
            raise ValueError("gains needs 5 values, c_bounds 4 and adapt 5.")
        for i, g in enumerate(self.gains):
            positive(f"gains[{i}]", g)
        for i, b in enumerate(self.c_bounds):
            positive(f"c_bounds[{i}]", b)
        if abs(self.r_hat0) > self.r_bound:
            raise ValueError(f"r_hat0 = {self.r_hat0} exceeds r_bound = {self.r_bound}.")


def proj(tau: NDArray[np.float64], hat: NDArray[np.float64], bound: float | NDArray[np.float64]
         ) -> NDArray[np.float64]:
    """Projection operator: zero where ``|hat| >= bound`` and ``hat * tau >= 0``, else ``tau``."""
    return np.where((np.abs(hat) >= bound) & (hat * tau >= 0), 0.0, tau)


@dataclass(frozen=True, eq=False)
class PassiveIdentifier:
    """The identifier and update laws for speeds ``lam, mu`` on the grid ``x`` of [0, 1].

    The identifier state is a dict with ``uh, mh`` (N+1,), ``ch`` (4, N+1) and ``rh`` (float).
    """

    lam: float
    mu: float
    x: NDArray[np.float64]
    scheme: TransportScheme
    options: AdaptationOptions
    dx: float = field(init=False)
    _w_minus: NDArray[np.float64] = field(init=False, repr=False)
    _w_plus: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dx", float(self.x[1] - self.x[0]))
        object.__setattr__(self, "_w_minus", np.exp(-self.options.weight * self.x))
        object.__setattr__(self, "_w_plus", np.exp(self.options.weight * self.x))

    def initial_state(self, u: NDArray[np.float64] | None = None,
                      m: NDArray[np.float64] | None = None) -> dict:
        """Identifier states (zero, or the measured ``u, m`` if the options say so) and the
        initial estimates of the options."""
        opt = self.options
        ch = np.stack([sample_coefficient(f"c_hat0[{i}]", v, self.x)
                       for i, v in enumerate(opt.c_hat0)])
        if np.any(np.abs(ch).max(axis=1) > np.array(opt.c_bounds)):
            raise ValueError("c_hat0 violates c_bounds: the initial estimates must lie within "
                             "the projection bounds.")
        n = self.x.size
        if opt.identifier_init == "measured":
            if u is None or m is None:
                raise ValueError("identifier_init='measured' needs the measured u and m.")
            return {"uh": np.array(u, dtype=float), "mh": np.array(m, dtype=float), "ch": ch,
                    "rh": float(opt.r_hat0)}
        return {"uh": np.zeros(n), "mh": np.zeros(n), "ch": ch, "rh": float(opt.r_hat0)}

    def apply_bc(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64], U: float) -> None:
        """Boundary values in place: ``uh(0)`` (ERRATA item 2) and ``mh(1) = U``."""
        m0 = m[0]
        first = m0 if self.options.identifier_bc == "corrected" else u[0]
        s["uh"][0] = (s["rh"] * first + u[0] * m0**2) / (1 + m0**2)
        s["mh"][-1] = U

    def rates(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64],
              timings: dict | None = None) -> dict:
        """Time derivatives of the identifier state, without the damping term.

        With ``timings``, the seconds spent are added under ``"identifier"`` and ``"update"``.
        """
        t0 = time.perf_counter() if timings is not None else 0.0
        d = self.identifier_rates(s, u, m)
        t1 = time.perf_counter() if timings is not None else 0.0
        d.update(self.update_rates(s, u, m))
        if timings is not None:
            timings["identifier"] = timings.get("identifier", 0.0) + t1 - t0
            timings["update"] = timings.get("update", 0.0) + time.perf_counter() - t1
        return d

    def identifier_rates(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64]) -> dict:
        """Time derivatives of ``uh, mh`` (without the damping term)."""
        sch, dx, ch = self.scheme, self.dx, s["ch"]
        duh = -self.lam * sch.d_right(s["uh"], dx) + ch[0] * u + ch[1] * m
        dmh = self.mu * sch.d_left(s["mh"], dx) + ch[2] * u + ch[3] * m
        duh[0] = 0.0
        dmh[-1] = 0.0
        return {"uh": duh, "mh": dmh}

    def update_rates(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64]) -> dict:
        """Time derivatives of the estimates: the projection laws."""
        opt, ch = self.options, s["ch"]
        e1, e2 = u - s["uh"], m - s["mh"]
        g = opt.gains
        taus = np.stack([g[0] * self._w_minus * e1 * u, g[1] * self._w_minus * e1 * m,
                         g[2] * self._w_plus * e2 * u, g[3] * self._w_plus * e2 * m])
        mask = np.array(opt.adapt[:4], dtype=float)[:, None]
        dch = mask * proj(taus, ch, np.array(opt.c_bounds)[:, None])
        drh = float(opt.adapt[4]) * float(proj(np.array(g[4] * e1[0] * m[0]),
                                               np.array(s["rh"]), opt.r_bound))
        return {"ch": dch, "rh": drh}

    def damp(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64], dt: float) -> None:
        """Exact flow of :math:`e_t = -\\rho_I \\|\\varpi\\|^2 e` over ``dt``, then the discrete
        projection that keeps every estimate within its bound."""
        w2 = trapezoid(u**2 + m**2, self.dx)
        decay = np.exp(-self.options.identifier_gain * w2 * dt)
        s["uh"] = u - decay * (u - s["uh"])
        s["mh"] = m - decay * (m - s["mh"])
        b = np.array(self.options.c_bounds)[:, None]
        s["ch"] = np.clip(s["ch"], -b, b)
        s["rh"] = float(np.clip(s["rh"], -self.options.r_bound, self.options.r_bound))

    def lyapunov(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64],
                 c: NDArray[np.float64], r: float) -> float:
        """:math:`V_1` of the paper's eq. (V_1) for the true ``c`` (4, N+1) and ``r``; only
        estimated parameters contribute their error terms."""
        opt, dx = self.options, self.dx
        e1, e2 = u - s["uh"], m - s["mh"]
        val = trapezoid(self._w_minus * e1**2, dx) + trapezoid(self._w_plus * e2**2, dx)
        for i in range(4):
            if opt.adapt[i]:
                val += trapezoid((c[i] - s["ch"][i]) ** 2, dx) / opt.gains[i]
        if opt.adapt[4]:
            val += self.lam / (2 * opt.gains[4]) * (r - s["rh"]) ** 2
        return float(val)
