r"""Passive identifier and projection update laws on the node grid (paper eqs. 7-10, lawc12).

.. math::

    \hat u_t = -\lambda \hat u_x + \hat c_1 u + \hat c_2 m + \rho_I e_1 \|\varpi\|^2, \quad
    \hat m_t = \mu \hat m_x + \hat c_3 u + \hat c_4 m + \rho_I e_2 \|\varpi\|^2,

    \hat u(0) = \frac{\hat r m(0) + u(0) m(0)^2}{1 + m(0)^2}\ \text{(ERRATA item 2)}, \qquad
    \hat m(1) = U,

    \hat c_{1t} = \mathrm{Proj}_{\bar c_1}\{\gamma_1 e^{-\gamma_w x} e_1 u, \hat c_1\}, \ldots,
    \dot{\hat r} = \mathrm{Proj}_{\bar r}\{\gamma_5 e_1(0) m(0), \hat r\}.

Time stepping. At each node the identifier error and the estimates form, with the measurement
held, a linear system that is stiff when the state is large: with
:math:`e = e_1`, :math:`q = \hat c_1 u + \hat c_2 m - f` and :math:`f` the plant's own
reaction term :math:`c_1 u + c_2 m` (likewise for :math:`e_2`),

.. math::

    e_t = -q - k e, \quad q_t = \Omega^2 e, \quad
    k = \rho_I \|\varpi\|^2, \quad \Omega^2 = e^{-\gamma_w x}(\gamma_1 u^2 + \gamma_2 m^2),

a damped oscillator whose rates reach :math:`k \approx 2 \cdot 10^3` 1/s and :math:`\Omega` a few
hundred 1/s on the paper's transient (peak norm 44). An explicit step of it is unstable beyond
:math:`\Omega\,dt \approx 2.8` (RK4), and applying the damping alone by its exact flow
after the step (a Lie splitting, as before issue 8) gives the slow mode the rate
:math:`\Omega^2 dt/2` instead of :math:`\Omega^2/k` once :math:`k\,dt \gg 1`: the paper-2x2 run
blew up at dt = 0.02 and depended on dt below. :meth:`PassiveIdentifier.local_flow` therefore
integrates this local part **exactly** (closed form of the 2x2 system, the estimates follow from
:math:`\int e\,dt`), and the adaptive controller composes it with an explicit step of the
rest (transport of :math:`\hat u, \hat m` plus the term :math:`f`, the plant and the
:math:`\hat r` law) in a Strang splitting. The controller does not know :math:`f`: it
recovers it from the measured time derivative, :math:`f = u_t + \lambda u_x` with its own
difference operator (:meth:`PassiveIdentifier.measured_source`). Moving :math:`f` between the
two parts changes nothing in exact arithmetic; it makes the local flow relax to the true
equilibrium :math:`\tilde c \cdot (u, m) = 0`, whereas
without it the local flow would drive :math:`\hat c \cdot (u, m)` to zero and the explicit step
undo it (the split then was first order with a large constant and unstable at dt = 0.02). What
stays explicit has the transport CFL limit and the :math:`\hat r` law's rate
:math:`\le \gamma_5`, checked by :meth:`PassiveIdentifier.check_step`. The projection acts on
each local step: an estimate that :func:`proj` stops at the start of the step is frozen for it,
one that crosses its bound during the step is put back on it (:class:`ClipCount`); this makes
the scheme first order in dt at projection events.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import (
    ParameterError,
    check_choice,
    check_positive,
    check_real,
    check_sequence,
)
from hyperno.symbolic import Coefficient, sample_coefficient

from ..plants._transport import TransportScheme, trapezoid

IDENTIFIER_INITS: tuple[str, ...] = ("zero", "measured")
"""Choices of :attr:`AdaptationOptions.identifier_init`."""
IDENTIFIER_BCS: tuple[str, ...] = ("corrected", "as_printed")
"""Choices of :attr:`AdaptationOptions.identifier_bc`."""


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
        check_choice("identifier_init", self.identifier_init, IDENTIFIER_INITS)
        check_choice("identifier_bc", self.identifier_bc, IDENTIFIER_BCS)
        check_positive("weight", self.weight)
        check_positive("identifier_gain", self.identifier_gain)
        r_bound = check_positive("r_bound", self.r_bound)
        check_sequence("gains", self.gains, 5, check_positive)
        check_sequence("c_bounds", self.c_bounds, 4, check_positive)
        check_sequence("adapt", self.adapt, 5, lambda name, v: v)
        check_sequence("c_hat0", self.c_hat0, 4, lambda name, v: v)
        check_real("r_hat0", self.r_hat0, low=-r_bound, high=r_bound)


def proj(tau: NDArray[np.float64], hat: NDArray[np.float64], bound: float | NDArray[np.float64]
         ) -> NDArray[np.float64]:
    """Projection operator: zero where ``|hat| >= bound`` and ``hat * tau >= 0``, else ``tau``."""
    return np.where((np.abs(hat) >= bound) & (hat * tau >= 0), 0.0, tau)


@dataclass(frozen=True)
class ClipCount:
    """How often the discrete projection (the clip of an estimate back onto its bound) acted.

    Attributes
    ----------
    crossings : int
        Estimates inside their bound at the start of a (sub)step that crossed it during the step
        and were put back on it: the expected discrete-time form of the projection.
    violations : int
        Estimates that started a (sub)step on their bound with an outward rate, where
        :func:`proj` must hold them, and still ended outside. Zero whenever the projection law
        acts; a positive count means the clip did work the projection should have done.
    """

    crossings: int = 0
    violations: int = 0

    def __add__(self, other: ClipCount) -> ClipCount:
        return ClipCount(crossings=self.crossings + other.crossings,
                         violations=self.violations + other.violations)


def damped_flow(e0: NDArray[np.float64], q0: NDArray[np.float64], k: float,
                om2: NDArray[np.float64], h: float
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Exact solution of :math:`e' = -q - k e,\ q' = \Omega^2 e` over a time ``h``.

    Parameters
    ----------
    e0, q0 : array, any shape (one independent system per element)
        Initial values.
    k : float
        Damping rate :math:`k \ge 0` (1/s), shared by all elements.
    om2 : array, the shape of ``e0``
        :math:`\Omega^2 \ge 0` (1/s^2).
    h : float
        Time (s).

    Returns
    -------
    e_h : array, the shape of ``e0``
        :math:`e(h)`.
    E : array, the shape of ``e0``
        :math:`\int_0^h e(s)\,ds`.

    Notes
    -----
    With the roots :math:`s_{1,2} = -k/2 \pm D`, :math:`D = \sqrt{k^2/4 - \Omega^2}` (complex
    when under-damped), :math:`e = A_1 e^{s_1 t} + A_2 e^{s_2 t}`,
    :math:`A_1 = (s_1 e_0 - q_0)/(2D)`; the slow root is formed as
    :math:`s_1 = -\Omega^2/(k/2 + D)` (no cancellation when :math:`k \gg \Omega`), and for
    :math:`|D| h < 10^{-5}` the double-root form is used.
    """
    e0 = np.asarray(e0, dtype=float)
    q0 = np.asarray(q0, dtype=float)
    om2 = np.asarray(om2, dtype=float)
    delta = 0.5 * k
    D = np.sqrt((delta**2 - om2).astype(complex))
    denom = delta + D  # zero only where k = 0 and om2 = 0
    if np.count_nonzero(denom) < denom.size:
        denom = np.where(denom == 0, 1.0, denom)
    s1 = -om2 / denom
    D2 = 2 * D
    confluent = np.abs(D) * h < 1e-5
    n_conf = np.count_nonzero(confluent)
    if n_conf:
        D2 = np.where(confluent, 1.0, D2)
    A1 = (s1 * e0 - q0) / D2
    A2 = e0 - A1
    z = np.stack([s1 * h, -(delta + D) * h])  # s1 h, s2 h
    ez = np.exp(z)
    e_h = (A1 * ez[0] + A2 * ez[1]).real
    small = np.abs(z) < 1e-4
    if np.count_nonzero(small):
        zs = np.where(small, 1.0, z)
        p = np.where(small, 1 + z / 2 + z**2 / 6, (ez - 1) / zs)
    else:
        p = (ez - 1) / z
    E = h * (A1 * p[0] + A2 * p[1]).real
    if n_conf:
        # double root s = -delta: e = (e0 + (p0 + delta e0) t) e^{-delta t}, p0 = -q0 - k e0
        b = -q0 - delta * e0
        zc = -delta * h
        e_c = (e0 + b * h) * np.exp(zc)
        E_c = h * e0 * np.real(_phi1(zc)) + b * h**2 * _psi(zc)
        e_h = np.where(confluent, e_c, e_h)
        E = np.where(confluent, E_c, E)
    return np.asarray(e_h, dtype=float), np.asarray(E, dtype=float)


def _phi1(z: NDArray | complex) -> NDArray:
    """:math:`(e^z - 1)/z`, 1 at z = 0."""
    z = np.asarray(z, dtype=complex)
    small = np.abs(z) < 1e-4
    zs = np.where(small, 1.0, z)
    return np.where(small, 1 + z / 2 + z**2 / 6, (np.exp(zs) - 1) / zs)


def _psi(z: float) -> float:
    r""":math:`\int_0^1 \tau e^{z \tau} d\tau = (e^z (z - 1) + 1)/z^2`, 1/2 at z = 0."""
    if abs(z) < 1e-3:
        return 0.5 + z / 3 + z**2 / 8 + z**3 / 30
    return float((np.exp(z) * (z - 1) + 1) / z**2)


@dataclass(frozen=True, eq=False)
class PassiveIdentifier:
    """The identifier and update laws for speeds ``lam, mu`` on the grid ``x`` of [0, 1].

    The identifier state is a dict with ``uh, mh`` (N+1,), ``ch`` (4, N+1) and ``rh`` (float).
    A time step is :meth:`local_flow` over ``dt/2``, an explicit step of
    :meth:`transport_rates` (with the plant's stages, :meth:`transport_rates_measured`)
    followed by :meth:`clip_r`, and :meth:`local_flow` over ``dt/2`` (Strang splitting; see the
    module docstring). The adaptive controller (:mod:`._adaptive`) merges the two half flows
    between consecutive steps on a stage-coupled plant; on a sampled plant (ARZ), whose
    measurement is held over a step anyway, it takes one flow over ``dt`` after the explicit
    step.
    """

    lam: float
    mu: float
    x: NDArray[np.float64]
    scheme: TransportScheme
    options: AdaptationOptions
    dx: float = field(init=False)
    _w_minus: NDArray[np.float64] = field(init=False, repr=False)
    _w_plus: NDArray[np.float64] = field(init=False, repr=False)
    _gw4: NDArray[np.float64] = field(init=False, repr=False)
    _adapt4: NDArray[np.float64] = field(init=False, repr=False)
    _bounds4: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        opt = self.options
        object.__setattr__(self, "dx", float(self.x[1] - self.x[0]))
        object.__setattr__(self, "_w_minus", np.exp(-opt.weight * self.x))
        object.__setattr__(self, "_w_plus", np.exp(opt.weight * self.x))
        w4 = np.stack([self._w_minus, self._w_minus, self._w_plus, self._w_plus])
        object.__setattr__(self, "_gw4", np.array(opt.gains[:4], dtype=float)[:, None] * w4)
        object.__setattr__(self, "_adapt4", np.array(opt.adapt[:4], dtype=float)[:, None])
        object.__setattr__(self, "_bounds4", np.array(opt.c_bounds, dtype=float)[:, None])

    def initial_state(self, u: NDArray[np.float64] | None = None,
                      m: NDArray[np.float64] | None = None) -> dict:
        """Identifier states (zero, or the measured ``u, m`` if the options say so) and the
        initial estimates of the options."""
        opt = self.options
        ch = np.stack([sample_coefficient(f"c_hat0[{i}]", v, self.x)
                       for i, v in enumerate(opt.c_hat0)])
        if np.any(np.abs(ch).max(axis=1) > np.array(opt.c_bounds)):
            raise ParameterError("c_hat0 violates c_bounds: the initial estimates must lie "
                                 "within the projection bounds.", name="c_hat0",
                                 value=np.abs(ch).max(axis=1).tolist(),
                                 allowed=f"sup |c_hat0[i]| <= c_bounds[i] = {opt.c_bounds}")
        n = self.x.size
        if opt.identifier_init == "measured":
            if u is None or m is None:
                raise ParameterError("identifier_init='measured' needs the measured u and m.",
                                     name="u, m", value=None, allowed="the measured states")
            return {"uh": np.array(u, dtype=float), "mh": np.array(m, dtype=float), "ch": ch,
                    "rh": float(opt.r_hat0)}
        return {"uh": np.zeros(n), "mh": np.zeros(n), "ch": ch, "rh": float(opt.r_hat0)}

    def check_step(self, dt: float) -> None:
        r"""Raise ``ValueError`` if the explicit part of the step is unstable for ``dt``.

        The explicit part holds the transport (checked against the CFL limit by
        :meth:`AdaptiveBackstepping.check_step`) and
        the :math:`\hat r` law, :math:`\dot{\hat r} = \gamma_5 m_0 (u_0 - \hat r m_0)/(1 +
        m_0^2)`, whose rate :math:`\gamma_5 m_0^2/(1 + m_0^2)` is below :math:`\gamma_5`; forward
        Euler is stable for :math:`\gamma_5\,dt \le 2`, RK4 for :math:`\gamma_5\,dt \le 2.78`.
        The stiff local part is integrated exactly and sets no limit.
        """
        limit = 2.0 if self.scheme.stages == 1 else 2.78
        g5 = self.options.gains[4]
        if self.options.adapt[4] and g5 * dt > limit:
            raise ParameterError(f"dt = {dt:g} s is too large for the r-hat update law with "
                                 f"gain gains[4] = {g5:g}: the {self.scheme.name} step needs "
                                 f"gains[4] * dt <= {limit:g}, i.e. dt <= {limit / g5:.3g} s.",
                                 name="dt", value=dt, allowed=f"<= {limit / g5:.3g} s")

    def apply_bc(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64], U: float) -> None:
        """Boundary values in place: ``uh(0)`` (ERRATA item 2) and ``mh(1) = U``."""
        m0 = m[0]
        first = m0 if self.options.identifier_bc == "corrected" else u[0]
        s["uh"][0] = (s["rh"] * first + u[0] * m0**2) / (1 + m0**2)
        s["mh"][-1] = U

    def transport_rates(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64],
                        source: NDArray[np.float64] | None = None) -> dict:
        """The explicit part: time derivatives of ``uh, mh`` and ``rh``.

        ``uh, mh`` are transported and, if given, receive ``source`` (2, N+1), the same term
        that :meth:`local_flow` subtracts (see there). Returns a dict with keys ``uh``, ``mh``
        (N+1,) and ``rh`` (float); ``ch`` is constant during the explicit step.
        """
        sch, dx = self.scheme, self.dx
        duh = -self.lam * sch.d_right(s["uh"], dx)
        dmh = self.mu * sch.d_left(s["mh"], dx)
        if source is not None:
            duh += source[0]
            dmh += source[1]
            duh[0] = 0.0
            dmh[-1] = 0.0
        return {"uh": duh, "mh": dmh, "rh": self.r_rate(s, u, m)}

    def measured_source(self, u: NDArray[np.float64], m: NDArray[np.float64],
                        u_t: NDArray[np.float64], m_t: NDArray[np.float64]
                        ) -> NDArray[np.float64]:
        r"""The reaction term recovered from measured time derivatives with this identifier's
        own difference operators, shape (2, N+1):

        .. math::

            f_u = u_t + \lambda D^+ u, \qquad f_m = m_t - \mu D^- m.

        At the algebraic boundary nodes (``u(0)``, ``m(1)``, where the plant's rate is zero) the
        value is meaningless and unused: :meth:`local_flow` holds the error there and
        :meth:`transport_rates_measured` sets the rate to zero.
        """
        sch, dx = self.scheme, self.dx
        out = np.empty((2, u.size))
        out[0] = u_t + self.lam * sch.d_right(u, dx)
        out[1] = m_t - self.mu * sch.d_left(m, dx)
        return out

    def transport_rates_measured(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64],
                                 u_t: NDArray[np.float64], m_t: NDArray[np.float64]) -> dict:
        r""":meth:`transport_rates` with the source :meth:`measured_source` substituted:

        .. math::

            \hat u_t = u_t + \lambda D^+ (u - \hat u), \qquad
            \hat m_t = m_t + \mu D^- (\hat m - m)

        (one difference per field; equal to ``transport_rates(s, u, m, measured_source(...))``
        up to round-off).
        """
        sch, dx = self.scheme, self.dx
        duh = u_t + self.lam * sch.d_right(u - s["uh"], dx)
        dmh = m_t + self.mu * sch.d_left(s["mh"] - m, dx)
        duh[0] = 0.0
        dmh[-1] = 0.0
        return {"uh": duh, "mh": dmh, "rh": self.r_rate(s, u, m)}

    def r_rate(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64]) -> float:
        r""":math:`\dot{\hat r} = \mathrm{Proj}_{\bar r}\{\gamma_5 e_1(0) m(0), \hat r\}`."""
        opt = self.options
        tau = opt.gains[4] * (u[0] - s["uh"][0]) * m[0]
        return float(opt.adapt[4]) * float(proj(np.array(tau), np.array(s["rh"]), opt.r_bound))

    def r_tau(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64]) -> float:
        r"""The unprojected :math:`\hat r` rate :math:`\gamma_5 e_1(0) m(0)` (for
        :meth:`clip_r`)."""
        return float(self.options.gains[4] * (u[0] - s["uh"][0]) * m[0])

    def clip_r(self, s: dict, r_start: float, tau_start: float) -> ClipCount:
        """Put ``rh`` back on its bound after an explicit step that started at ``r_start`` with
        unprojected rate ``tau_start``; count the clip (see :class:`ClipCount`)."""
        b = self.options.r_bound
        if abs(s["rh"]) <= b:
            return ClipCount()
        s["rh"] = float(np.clip(s["rh"], -b, b))
        held = abs(r_start) >= b and r_start * tau_start > 0
        return ClipCount(crossings=int(not held), violations=int(held))

    def local_flow(self, s: dict, u: NDArray[np.float64], m: NDArray[np.float64],
                   h: float, source: NDArray[np.float64] | None = None) -> ClipCount:
        r"""Advance ``uh, mh, ch`` in place by the exact flow of the local part over ``h``.

        With the measurement ``u, m`` and :math:`\|\varpi\|^2` held, at each interior node

        .. math::

            \hat u_t = \hat c_1 u + \hat c_2 m + \rho_I (u - \hat u)\|\varpi\|^2, \quad
            \hat c_{1t} = \gamma_1 e^{-\gamma_w x} (u - \hat u) u, \quad
            \hat c_{2t} = \gamma_2 e^{-\gamma_w x} (u - \hat u) m

        (and the same for :math:`\hat m, \hat c_3, \hat c_4` with :math:`e^{+\gamma_w x}`) is the
        damped oscillator of :func:`damped_flow` in :math:`e_1` and
        :math:`q = \hat c_1 u + \hat c_2 m - f`; each estimate moves by its gain times
        :math:`\int e_1 dt`. ``source`` (2, N+1) is :math:`f` for the two blocks; the adaptive
        controller passes the plant's reaction terms :math:`(c_1 u + c_2 m, c_3 u + c_4 m)`,
        recovered from measured rates (:meth:`measured_source`), and adds the same term to
        ``uh, mh`` in the explicit step (:meth:`transport_rates_measured`), so that this flow is the
        error system :math:`e_t = \tilde c \cdot (u, m) - k e` with its true equilibrium; with
        ``source=None`` (:math:`f = 0`) it is the identifier's own local part. At the boundary
        nodes (``uh(0)``, ``mh(1)`` algebraic) the error is
        held. An estimate is frozen for the substep when :func:`proj` stops its rate at the
        start; estimates that cross their bound during the substep are put back on it.

        Returns
        -------
        ClipCount
        """
        opt = self.options
        sq = u @ u + m @ m - 0.5 * (u[0] ** 2 + u[-1] ** 2 + m[0] ** 2 + m[-1] ** 2)
        k = opt.identifier_gain * self.dx * sq  # rho_I ||varpi||^2 (trapezoidal rule)
        ch = s["ch"]
        ch2 = ch.reshape(2, 2, -1)  # (block, component, node): (c1, c2), (c3, c4)
        e0 = np.stack([u - s["uh"], m - s["mh"]])  # (2, n): e1, e2
        phi = np.stack([u, m])  # the regressor of (c1, c2) and of (c3, c4)
        gwphi = self._gw4.reshape(2, 2, -1) * phi  # gain * weight * regressor
        tau = (gwphi * e0[:, None, :]).reshape(4, -1)
        active = self._adapt4 * (proj(tau, ch, self._bounds4) == tau)
        rate = active.reshape(2, 2, -1) * gwphi  # d c_hat / d(int e dt)
        om2 = rate[:, 0] * u + rate[:, 1] * m
        q0 = ch2[:, 0] * u + ch2[:, 1] * m
        if source is not None:
            q0 = q0 - source
        eh, E = damped_flow(e0, q0, k, om2, h)
        # boundary nodes uh(0), mh(1) are algebraic: the error is held there
        eh[0, 0], eh[1, -1] = e0[0, 0], e0[1, -1]
        E[0, 0], E[1, -1] = e0[0, 0] * h, e0[1, -1] * h
        s["uh"] = u - eh[0]
        s["mh"] = m - eh[1]
        new = (ch2 + rate * E[:, None, :]).reshape(4, -1)
        outside = np.abs(new) > self._bounds4
        s["ch"] = new
        if not np.count_nonzero(outside):
            return ClipCount()
        held = (np.abs(ch) >= self._bounds4) & (ch * tau > 0)
        s["ch"] = np.clip(new, -self._bounds4, self._bounds4)
        return ClipCount(crossings=int(np.count_nonzero(outside & ~held)),
                         violations=int(np.count_nonzero(outside & held)))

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
