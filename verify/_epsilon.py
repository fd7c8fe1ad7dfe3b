r"""Theorem 3 as numbers: every constant of its proof, and the largest :math:`\epsilon_0`.

The paper proves that a neural operator whose kernel error is below some :math:`\epsilon_0 > 0`
keeps the adaptive loop stable, with

.. math::

    \epsilon_0 = \frac{\sqrt{a_1 (2 d - 1)}}{\sqrt{2 \mu e^k \bar\Gamma^2}},

but the constants :math:`a_1, d, k` only "exist". This module writes each of them (and the others
of the proof: :math:`h_1..h_6, A_1..A_4, a, \delta, a_2, \theta_1, \theta_2, k_1, k_2`) as an
explicit function of the bounds (:class:`ProofBounds`, produced elsewhere from a scenario's
parameter set) and the design gains, and maximizes :math:`\epsilon_0` over the free Lyapunov
parameters :math:`(\delta, k, a)` and two Young weights with CasADi's ``nlpsol`` (IPOPT).

:math:`\epsilon_0` depends on :math:`\bar c_1, \bar c_2, \bar c_4, \bar r, \bar L, \bar\Gamma,
\lambda, \mu` only: :math:`\bar K` enters through :math:`h_4` (the :math:`\tilde r^2 z(0)^2`
term, moved into :math:`g_7`) and :math:`T`'s norms in the :math:`g_i`, the :math:`M_j` through
:math:`\theta_1`.

Derivation (the printed proof gives only the structure; every choice below is ours)
-----------------------------------------------------------------------------------
Notation: :math:`\|\cdot\|` is the :math:`L^2(0, 1)` norm, :math:`V_4 = \int e^{-\delta x} w^2`,
:math:`V_5 = \int e^{k x} z^2`, :math:`V = V_4 + a V_5`, :math:`\|w\|^2 \le e^\delta V_4`,
:math:`\|z\|^2 \le V_5`. The target system is the paper's eq. target_NO with the exact estimated
kernels :math:`\breve K`; its boundary condition is :math:`w(0) = r z(0) + r e_2(0) - e_1(0)` with
the *true* :math:`r` (:math:`|r| \le \bar r`; it follows from ERRATA item 2's identifier boundary
condition), and :math:`\omega = \hat c_2 \breve L^u`, :math:`\kappa = \hat c_2 \breve L^m` (the
printed integral equations for :math:`\omega, \kappa` are the resolvent identities of the inverse
kernels multiplied by :math:`\hat c_2`), so :math:`|\omega|, |\kappa| \le \bar\omega = \bar c_2
\bar L`.

*Operator bounds* (Cauchy-Schwarz on each slice :math:`x`: :math:`|\int_0^x K f|^2 \le \bar K^2 x
\|f\|^2`, and :math:`\int_0^1 x\,dx = 1/2`): :math:`\|T[f, g]\| \le A_1 \|f\| + A_2 \|g\|`,
:math:`\|T^{-1}[w, z]\| \le A_3 \|w\| + A_4 \|z\|` with

.. math::

    A_1 = \bar K / \sqrt 2, \quad A_2 = 1 + \bar K / \sqrt 2, \quad
    A_3 = \bar L / \sqrt 2, \quad A_4 = 1 + \bar L / \sqrt 2 .

*The perturbation* :math:`\Gamma = z(1) = -\int \tilde K^u(1, \cdot) w - \int \tilde K^m(1, \cdot)
T^{-1}[w, z]` obeys, by Cauchy-Schwarz, :math:`|\Gamma| \le \epsilon ((1 + A_3)\|w\| + A_4 \|z\|)
\le \epsilon \bar\Gamma (\|w\| + \|z\|)` whenever :math:`\|\tilde K^u(1, \cdot)\| \le \epsilon` and
:math:`\|\tilde K^m(1, \cdot)\| \le \epsilon` and :math:`\bar\Gamma \ge 1 + \bar L/\sqrt 2` (the
paper's :math:`\bar\Gamma = 1 + \bar L` qualifies). **So** :math:`\epsilon_0` **bounds the gain
error only** -- the :math:`L^2(0, 1)` norm in :math:`\xi` of :math:`\hat K^{u,m}(1, \xi) -
\breve K^{u,m}(1, \xi)`, each of the two gains, uniformly in :math:`t` -- not the error on the rest
of the triangle. A bound on :math:`\sup_{\xi} |\tilde K(1, \xi)|` (or on the sup over
:math:`\mathcal T_1`, the accuracy of the paper's Theorem 2) implies it.

*Young's inequality* :math:`2 p q \le \nu p^2 + q^2 / \nu`. Every source term whose other factor
is an identifier error (:math:`e_1, e_2, e_1(0), e_2(0)`), a kernel rate :math:`\breve K_t`, the
damping term :math:`\rho e \|\varpi\|^2` or :math:`\tilde r z(0)` is split with one weight
:math:`\nu` (``young_weight``): its :math:`V` part gets :math:`\nu`, the integrable part
:math:`1/\nu` (into the :math:`g_i`). The couplings of :math:`w` with :math:`z` get free weights
:math:`\alpha_3` (:math:`\hat c_2 z`) and :math:`\alpha_5` (:math:`\int_0^x \kappa z`), optimized
with :math:`(\delta, k, a)`; :math:`\int_0^x \omega w` is bounded directly,
:math:`2\int e^{-\delta x} w \int_0^x \omega w \le \sqrt 2 \bar\omega V_4` (Cauchy-Schwarz, and
:math:`\int_0^x w^2 \le e^{\delta x} V_4`). With :math:`w(0)^2 \le (1 + \nu) r^2 z(0)^2 + (1 +
1/\nu)(r e_2(0) - e_1(0))^2`:

.. math::

    \dot V_4 &\le h_1 z(0)^2 - (\lambda\delta - h_2) V_4 + h_3 V_5 + g_1 V_4 + g_2, \\
    \dot V_5 &\le \mu e^k \Gamma^2 - (\mu - e^k h_4 \tilde r^2) z(0)^2 + h_5 V_4
               - (k\mu - h_6) V_5 + g_3 V_4 + g_4 V_5 + g_5,

    h_1 = (1 + \nu) \lambda \bar r^2, \quad
    h_2 = 2 \bar c_1 + \alpha_3 + \sqrt 2 \bar\omega + \alpha_5 + \nu (4 + 4 A_3^2), \quad
    h_3 = \bar c_2^2 / \alpha_3 + \bar\omega^2 / (2 \alpha_5) + 4 \nu A_4^2,

    h_4 = \lambda^2 \bar K^2 / \nu, \quad h_5 = \nu (2 + 4 A_3^2), \quad
    h_6 = 2 \bar c_4 + \nu (6 + 4 A_4^2) .

(:math:`h_2`: :math:`2\hat c_1 w^2`; the two couplings; :math:`\hat c_1 e_1, \hat c_2 e_2`
(:math:`\nu` each); and :math:`\rho e_1 \|\varpi\|^2 \le \rho^2 e^\delta \|e_1\|^2 \|\varpi\|^2
V_4 / \nu + \nu e^{-\delta} \|\varpi\|^2` with :math:`\|\varpi\|^2 \le 2 e^\delta (1 + 2 A_3^2)
V_4 + 4 A_4^2 V_5 + 2 \|e_1\|^2 + 2 \|e_2\|^2`, which gives :math:`\nu(2 + 4 A_3^2)` of
:math:`h_2` and :math:`4 \nu A_4^2` of :math:`h_3`. :math:`h_6`: :math:`2 \hat c_4 z^2`; six
source terms of the :math:`z` equation, :math:`\nu V_5` each (the three :math:`\breve K^u(x, 0)`
boundary terms, bounded with :math:`\int_0^1 e^{kx} \le e^k`, the two :math:`\int \breve K_t`
terms, :math:`T[\hat c e]`); and the same split of :math:`\rho T[e_1, e_2] \|\varpi\|^2`, which
gives :math:`h_5` and :math:`4\nu A_4^2` of :math:`h_6`.) As :math:`\nu \to 0` the :math:`h_i`
lose every identifier-error contribution and :math:`\epsilon_0` grows (by a thousand decades on
``paper-2x2``: unit weights give :math:`h_5 = 2 + 4 A_3^2`, which with :math:`a \ge h_1/\mu`
forces :math:`\delta \approx a h_5 / \lambda` in the thousands), while :math:`\theta_1,
\theta_2` grow like :math:`1/\nu`: :math:`\nu` is a trade-off, not optimized.
The :math:`g_i` are nonnegative and integrable (listed in :func:`proof_constants`); they do not
enter :math:`\epsilon_0`.

*Combining*, with :math:`a \mu \ge h_1` (the :math:`z(0)^2` terms cancel) and

.. math::

    d = \min\{\lambda\delta - h_2 - a h_5,\; k\mu - h_6 - h_3 / a\},

:math:`\dot V \le -(d - a \mu e^k \epsilon^2 \bar\Gamma^2 / a_1) V + g_6 V + g_7`, with
:math:`g_6 = \max\{g_1 + a g_3, g_4\}` (as printed) and
:math:`a_1 = a e^{-\delta} / (a + e^{-\delta})`, the best constant of
:math:`a_1 (\|w\| + \|z\|)^2 \le V` (weighted Cauchy-Schwarz:
:math:`(p + q)^2 \le (1/\alpha + 1/\beta)(\alpha p^2 + \beta q^2)`); :math:`a_2 = \max\{1, a e^k\}`.

**The printed** :math:`\epsilon_0` **drops a factor** :math:`a`: :math:`\Gamma^2` enters
:math:`\dot V_5`, and :math:`V = V_4 + a V_5`, so the term in :math:`\dot V` is
:math:`a \mu e^k \Gamma^2`. Requiring :math:`d - a\mu e^k\epsilon^2\bar\Gamma^2/a_1 > \eta`
(the paper's margin :math:`\eta = 1/2`) gives

.. math::

    \epsilon_0 = \sqrt{\frac{a_1 (d - \eta)}{a \mu e^k \bar\Gamma^2}}
    \quad (\eta = 1/2: \ \sqrt{a_1 (2 d - 1)} / \sqrt{2 a \mu e^k \bar\Gamma^2}),

the default ``form="corrected"``; ``form="as_printed"`` omits the :math:`a` (and is larger than
the corrected value whenever :math:`a > 1`, that is, not a valid bound then).

*Not determined by the printed proof:* the :math:`\tilde r^2 z(0)^2` term is moved into
:math:`g_7`, whose integrability needs :math:`\int \tilde r^2 z(0)^2 dt`; :math:`\theta_1` needs
:math:`\int \|\hat c_{it}\|^2 dt`, and the update laws :math:`\hat c_{1t} = \gamma_1
e^{-\gamma_w x} e_1 u` (a pointwise product) are not bounded in :math:`L^2` by Lemma 1's
:math:`\|e_1\| \|\varpi\| \in L^2`; :math:`\theta_2` needs :math:`\int e_1(0)^2 dt`, while the
identifier's :math:`\dot V_1` only gives :math:`\int e_1(0)^2 m(0)^2 dt \le V_1(0)/\lambda`.
:func:`proof_constants` computes :math:`\theta_1, \theta_2` only under these three stated
hypotheses (:class:`L1Hypotheses`), and reports them as not determined otherwise.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields
from typing import Literal

import casadi as ca
import numpy as np

from hyperno._validation import ParameterError, check_choice, check_positive, check_sequence

logger = logging.getLogger(__name__)

EpsilonForm = Literal["corrected", "as_printed"]
EPSILON_FORMS: tuple[str, ...] = ("corrected", "as_printed")


class BoundsError(ParameterError):
    """A bound or gain is out of its allowed range; the message names it."""


def _nonneg(name: str, v: object) -> float:
    return check_positive(name, v, allow_zero=True, error=BoundsError)


def _pos(name: str, v: object) -> float:
    return check_positive(name, v, error=BoundsError)


@dataclass(frozen=True, kw_only=True)
class ProofBounds:
    r"""Bounds over the compact parameter set, the inputs of the Theorem 3 constants.

    Attributes
    ----------
    K_bar : float
        :math:`\sup |\breve K^u|, |\breve K^m|` over the triangle and the set (dimensionless).
    M : tuple of 10 floats
        :math:`M_1..M_{10}` of Lemma 2 (eqs. ku-t, kv-t): :math:`\|\breve K^u_t\| \le
        \sum_{j \le 4} M_j \|\hat c_{jt}\| + M_5 |\dot{\hat r}|`, and :math:`M_6..M_{10}` for
        :math:`\breve K^m_t` (:math:`L^2(\mathcal T_1)` norms of the rates, :math:`L^2(0, 1)`
        of :math:`\hat c_{jt}`; constants valid for sup norms of the rates are valid too).
    L_bar : float
        :math:`\sup |\breve L^u|, |\breve L^m|` (inverse kernels).
    Gamma_bar : float
        :math:`\bar\Gamma` of :math:`|\Gamma| \le \epsilon \bar\Gamma (\|w\| + \|z\|)`; the paper
        takes :math:`1 + \bar L`. Must be at least :math:`1 + \bar L / \sqrt 2` (the bound derived
        in the module docstring), else :class:`BoundsError`.
    c_bar : tuple of 4 floats
        :math:`\bar c_1..\bar c_4` (1/s), sup-norm bounds of the coefficients (>= 0).
    r_bar : float
        :math:`\bar r` (>= 0).
    lam, mu : float
        Transport speeds (1/s on the unit interval), > 0.
    """

    K_bar: float
    M: tuple[float, ...]
    L_bar: float
    Gamma_bar: float
    c_bar: tuple[float, ...]
    r_bar: float
    lam: float
    mu: float

    def __post_init__(self) -> None:
        for name in ("K_bar", "L_bar", "r_bar"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        for name in ("Gamma_bar", "lam", "mu"):
            object.__setattr__(self, name, _pos(name, getattr(self, name)))
        for name, n in (("M", 10), ("c_bar", 4)):
            object.__setattr__(self, name, check_sequence(name, getattr(self, name), n, _nonneg,
                                                          error=BoundsError))
        lo = 1.0 + self.L_bar / math.sqrt(2.0)
        if self.Gamma_bar < lo * (1 - 1e-12):
            raise BoundsError(
                f"Gamma_bar = {self.Gamma_bar!r} is out of range; allowed with L_bar = "
                f"{self.L_bar:g}: >= 1 + L_bar/sqrt(2) = {lo:.6g} (the paper uses 1 + L_bar).",
                name="Gamma_bar", value=self.Gamma_bar, allowed=f">= {lo:.6g}")


@dataclass(frozen=True, kw_only=True)
class DesignGains:
    r"""Gains of the identifier and update laws that enter :math:`k_1, k_2, \theta_1, \theta_2`.

    Attributes
    ----------
    weight : float
        Lyapunov weight :math:`\gamma_w` of :math:`e^{\mp\gamma_w x}` (the paper's :math:`\gamma`).
    gains : tuple of 5 floats
        Update gains :math:`\gamma_1..\gamma_5`.
    rho : float
        Identifier damping gain :math:`\rho` (the paper's :math:`\rho`, ERRATA item 6).
    """

    weight: float = 1.0
    gains: tuple[float, ...] = (20.0, 20.0, 20.0, 20.0, 20.0)
    rho: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "weight", _pos("weight", self.weight))
        object.__setattr__(self, "rho", _pos("rho", self.rho))
        object.__setattr__(self, "gains",
                           check_sequence("gains", self.gains, 5, _pos, error=BoundsError))

    @classmethod
    def from_options(cls, options: object) -> DesignGains:
        """From an :class:`hyperno.discretize.AdaptationOptions`."""
        return cls(weight=options.weight, gains=tuple(options.gains),  # type: ignore[attr-defined]
                   rho=options.identifier_gain)  # type: ignore[attr-defined]


@dataclass(frozen=True, kw_only=True)
class L1Hypotheses:
    r"""Hypotheses the printed proof needs but does not prove (see the module docstring).

    Each is a constant :math:`\beta` with :math:`\int_0^\infty s(t)\,dt \le \beta V_1(0)`.

    Attributes
    ----------
    rates : float
        For :math:`s = \sum_{i \le 4} \|\hat c_{it}\|^2`.
    e1_boundary : float
        For :math:`s = e_1(0, t)^2`.
    rz_boundary : float
        For :math:`s = \tilde r(t)^2 z(0, t)^2`.
    """

    rates: float
    e1_boundary: float
    rz_boundary: float

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _nonneg(f.name, getattr(self, f.name)))


@dataclass(frozen=True, kw_only=True)
class TheoremConstants:
    r"""Every constant of the Theorem 3 proof at one choice of :math:`(\delta, k, a)`.

    ``epsilon0`` is NaN (and ``feasible`` False) when :math:`d \le \eta` or :math:`a\mu < h_1`.
    ``theta1``/``theta2`` are None unless :class:`L1Hypotheses` were given (``theta_note`` says
    why). Units: :math:`h_i, d` in 1/s; the others dimensionless (on the unit interval).
    """

    delta: float
    k: float
    a: float
    alpha3: float
    alpha5: float
    young_weight: float
    A1: float
    A2: float
    A3: float
    A4: float
    omega_bar: float
    h1: float
    h2: float
    h3: float
    h4: float
    h5: float
    h6: float
    d_V4: float
    r""":math:`\lambda\delta - h_2 - a h_5`, the decay rate available to :math:`V_4`."""
    d_V5: float
    r""":math:`k\mu - h_6 - h_3/a`, the decay rate available to :math:`V_5`."""
    d: float
    a1: float
    a2: float
    k1: float
    k2: float
    theta1: float | None
    theta2: float | None
    theta_note: str
    epsilon0: float
    log10_epsilon0: float
    """:math:`\\log_{10} \\epsilon_0`, finite where ``epsilon0`` underflows to 0."""
    epsilon0_as_printed: float
    form: str
    decay_margin: float
    feasible: bool

    def as_dict(self) -> dict[str, object]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _structural(b: ProofBounds, nu: float) -> dict[str, float]:
    """The constants that depend on the bounds and the weight ``nu`` only."""
    s2 = math.sqrt(2.0)
    A1, A2 = b.K_bar / s2, 1.0 + b.K_bar / s2
    A3, A4 = b.L_bar / s2, 1.0 + b.L_bar / s2
    c1, c2, _c3, c4 = b.c_bar
    om = c2 * b.L_bar
    return {
        "A1": A1, "A2": A2, "A3": A3, "A4": A4, "omega_bar": om,
        "h1": (1.0 + nu) * b.lam * b.r_bar**2,
        "h2_fixed": 2.0 * c1 + s2 * om + nu * (4.0 + 4.0 * A3**2),
        "h3_fixed": 4.0 * nu * A4**2,
        "C3": c2**2,
        "C5": om**2 / 2.0,
        "h4": b.lam**2 * b.K_bar**2 / nu,
        "h5": nu * (2.0 + 4.0 * A3**2),
        "h6": 2.0 * c4 + nu * (6.0 + 4.0 * A4**2),
    }


def _ratio(C: float, alpha: float, name: str) -> float:
    """``C / alpha`` with ``0 / 0 = 0`` (a coupling that is absent needs no weight)."""
    if C == 0.0:
        return 0.0
    if alpha <= 0.0:
        raise BoundsError(f"{name} = {alpha!r} is out of range; allowed: > 0 when its "
                          "coupling is nonzero.", name=name, value=alpha,
                          allowed="> 0 (the coupling is nonzero)")
    return C / alpha


def _exp(x: float) -> float:
    """``exp(x)``, inf instead of OverflowError."""
    return math.exp(x) if x < 709.0 else math.inf


def _prod(x: float, y: float) -> float:
    """``x * y`` with ``inf * 0 = 0`` (a term whose coefficient is zero is absent)."""
    return 0.0 if x == 0.0 or y == 0.0 else x * y


def _check_form(form: str, decay_margin: float) -> float:
    check_choice("form", form, EPSILON_FORMS, error=BoundsError)
    return _pos("decay_margin", decay_margin)


def proof_constants(bounds: ProofBounds, *, delta: float, k: float, a: float,
                    alpha3: float | None = None, alpha5: float | None = None,
                    young_weight: float = 1.0, design: DesignGains | None = None,
                    hypotheses: L1Hypotheses | None = None, form: EpsilonForm = "corrected",
                    decay_margin: float = 0.5) -> TheoremConstants:
    r"""All constants of the proof of Theorem 3 for the Lyapunov parameters ``delta, k, a``.

    Parameters
    ----------
    bounds : ProofBounds
    delta, k, a : float
        :math:`V = \int e^{-\delta x} w^2 + a \int e^{k x} z^2`; all > 0.
    alpha3, alpha5 : float, optional
        Young weights of the couplings :math:`\hat c_2 z` and :math:`\int\kappa z` in
        :math:`\dot V_4` (>= 0). Default: :math:`\alpha_3 = \bar c_2 \sqrt{\lambda/(a\mu)}`,
        :math:`\alpha_5 = \bar\omega \sqrt{\lambda / (2 a \mu)}`, the minimizers of
        :math:`h_2/\lambda + h_3/(a\mu)`.
    young_weight : float
        :math:`\nu > 0`, the weight of every Young split whose other half is integrable
        (module docstring); :math:`\epsilon_0` grows as :math:`\nu \to 0`, :math:`\theta_1,
        \theta_2` like :math:`1/\nu`.
    design : DesignGains, optional
        Identifier gains for :math:`k_1, k_2, \theta_i` (default: :class:`DesignGains()`).
    hypotheses : L1Hypotheses, optional
        If given, :math:`\theta_1, \theta_2` are computed from them (see below).
    form : {"corrected", "as_printed"}
        Which :math:`\epsilon_0` is ``epsilon0`` (both are stored).
    decay_margin : float
        :math:`\eta` of :math:`d - a\mu e^k \epsilon^2 \bar\Gamma^2 / a_1 > \eta`; the paper's 1/2.

    Notes
    -----
    :math:`k_1 S \le V_1 + V \le k_2 S` with (from :math:`\|e_1\|^2 \le 2\|u\|^2 + 2\|\hat u\|^2`,
    :math:`\|z\| \le A_1\|\hat u\| + A_2\|\hat m\|`, :math:`\|\hat m\| \le A_3\|w\| + A_4\|z\|`)

    .. math::

        k_2 = \max\{2, 2 e^{\gamma_w}, 3 + 2 a e^k A_1^2, 2 e^{\gamma_w} + 2 a e^k A_2^2,
              \gamma_i^{-1}, \lambda / (2 \gamma_5)\},

        1/k_1 = \max\{3 e^\delta (1 + 2 A_3^2), 6 A_4^2 / a, 2 e^{\gamma_w}, 2, \gamma_{1..4},
              2\gamma_5 / \lambda\}.

    With :math:`B_V = V_1(0)` and the integrals that :math:`\dot V_1 \le 0` gives
    (:math:`\int\|e_1\|^2 \le e^{\gamma_w} B_V / (\lambda\gamma_w)`, :math:`\int\|e_2\|^2 \le
    B_V / (\mu\gamma_w)`, :math:`\int e_2(0)^2 \le B_V/\mu`, :math:`\int \dot{\hat r}^2 \le
    \gamma_5^2 B_V / \lambda`, :math:`\int \|e_1\|^2\|\varpi\|^2 \le e^{\gamma_w} B_V / (2\rho)`,
    :math:`\int \|e_2\|^2\|\varpi\|^2 \le e^{-\gamma_w} B_V / (2\rho)`) and the hypotheses
    :math:`\beta_c, \beta_e, \beta_z`, the integrals of

    .. math::

        g_1 = \rho^2 e^\delta \|e_1\|^2\|\varpi\|^2 / \nu, \quad
        g_3 = e^{k+\delta} (\|\breve K^u_t\|^2 + 2 A_3^2 \|\breve K^m_t\|^2) / \nu, \quad
        g_4 = 2 e^k A_4^2 \|\breve K^m_t\|^2 / \nu
              + 2\rho^2 e^{k+\delta} \|\varpi\|^2 (A_1^2\|e_1\|^2 + A_2^2\|e_2\|^2) / \nu,

        g_2 = 2\lambda (1 + 1/\nu) (\bar r^2 e_2(0)^2 + e_1(0)^2)
              + (\bar c_1^2/\nu + 2\nu e^{-\delta})\|e_1\|^2
              + (\bar c_2^2/\nu + 2\nu e^{-\delta})\|e_2\|^2,

        g_5 = \lambda^2\bar K^2 e^k (\bar r^2 e_2(0)^2 + e_1(0)^2) / \nu
              + 4 e^k ((A_1^2\bar c_1^2 + A_2^2\bar c_3^2)\|e_1\|^2
                       + (A_1^2\bar c_2^2 + A_2^2 \bar c_4^2)\|e_2\|^2) / \nu
              + 2 \nu e^{-\delta}(\|e_1\|^2 + \|e_2\|^2),

    with :math:`\|\breve K^u_t\|^2 \le (\sum_{j \le 5} M_j^2)(\sum\|\hat c_{it}\|^2 +
    \dot{\hat r}^2)` (Cauchy-Schwarz), give :math:`\theta_1 = \|g_1 + a g_3 + g_4\|_1 / B_V \ge
    \|g_6\|_1/B_V` and :math:`\theta_2 = \max\{1, \|g_2 + a g_5 + a e^k h_4 \tilde r^2
    z(0)^2\|_1 / B_V\}`.
    """
    eta = _check_form(form, decay_margin)
    delta = _pos("delta", delta)
    k = _pos("k", k)
    a = _pos("a", a)
    nu = _pos("young_weight", young_weight)
    design = design if design is not None else DesignGains()
    b = bounds
    s = _structural(b, nu)
    A1, A2, A3, A4 = s["A1"], s["A2"], s["A3"], s["A4"]
    if alpha3 is None:
        alpha3 = b.c_bar[1] * math.sqrt(b.lam / (a * b.mu))
    if alpha5 is None:
        alpha5 = s["omega_bar"] * math.sqrt(b.lam / (2 * a * b.mu))
    alpha3 = _nonneg("alpha3", alpha3)
    alpha5 = _nonneg("alpha5", alpha5)
    h2 = s["h2_fixed"] + alpha3 + alpha5
    h3 = s["h3_fixed"] + _ratio(s["C3"], alpha3, "alpha3") + _ratio(s["C5"], alpha5, "alpha5")
    d_V4 = b.lam * delta - h2 - a * s["h5"]
    d_V5 = k * b.mu - s["h6"] - h3 / a
    d = min(d_V4, d_V5)
    log_a1 = math.log(a) - delta - float(np.logaddexp(math.log(a), -delta))
    a1 = math.exp(log_a1)
    a2 = max(1.0, a * _exp(k))
    feasible = d > eta and a * b.mu >= s["h1"]
    if feasible:
        log_base = log_a1 + math.log(d - eta) - math.log(b.mu) - k - 2 * math.log(b.Gamma_bar)
        log_c, log_p = 0.5 * (log_base - math.log(a)), 0.5 * log_base
    else:
        log_c = log_p = math.nan
    eps_c, eps_p = math.exp(log_c), math.exp(log_p)
    gw = design.weight
    g1_5 = design.gains
    k2 = max(2.0, 2 * _exp(gw), 3 + 2 * a * _exp(k) * A1**2,
             2 * _exp(gw) + 2 * a * _exp(k) * A2**2,
             *(1.0 / g for g in g1_5[:4]), b.lam / (2 * g1_5[4]))
    k1 = 1.0 / max(3 * _exp(delta) * (1 + 2 * A3**2), 6 * A4**2 / a, 2 * _exp(gw), 2.0,
                   *g1_5[:4], 2 * g1_5[4] / b.lam)
    theta1 = theta2 = None
    if hypotheses is None:
        note = ("theta1, theta2 not determined by the printed proof: they need "
                "int ||c_hat_t||^2, int e1(0)^2 and int r_tilde^2 z(0)^2 in terms of V1(0), "
                "which Lemma 1 does not give; pass L1Hypotheses to compute them.")
    else:
        note = (f"theta1, theta2 under the hypotheses {hypotheses} (not proved in the paper).")
        rho, lam, mu = design.rho, b.lam, b.mu
        Mu2, Mm2 = sum(m**2 for m in b.M[:5]), sum(m**2 for m in b.M[5:])
        B = hypotheses.rates + g1_5[4] ** 2 / lam
        e1n, e2n = _exp(gw) / (lam * gw), 1.0 / (mu * gw)
        theta1 = (rho * _exp(delta + gw) / (2 * nu)
                  + _prod(a * _exp(k + delta), (Mu2 + 2 * A3**2 * Mm2) * B / nu)
                  + _prod(2 * _exp(k), A4**2 * Mm2 * B / nu)
                  + rho * _exp(k + delta) * (A1**2 * _exp(gw) + A2**2 * _exp(-gw)) / nu)
        c1, c2, c3, c4 = b.c_bar
        be = hypotheses.e1_boundary
        int_g2 = (2 * lam * (1 + 1 / nu) * (b.r_bar**2 / mu + be)
                  + (c1**2 / nu + 2 * nu * _exp(-delta)) * e1n
                  + (c2**2 / nu + 2 * nu * _exp(-delta)) * e2n)
        int_g5 = (lam**2 * b.K_bar**2 * _exp(k) * (b.r_bar**2 / mu + be) / nu
                  + 4 * _exp(k) * ((A1**2 * c1**2 + A2**2 * c3**2) * e1n
                                   + (A1**2 * c2**2 + A2**2 * c4**2) * e2n) / nu
                  + 2 * nu * _exp(-delta) * (e1n + e2n))
        theta2 = max(1.0, int_g2 + a * int_g5
                     + a * _exp(k) * s["h4"] * hypotheses.rz_boundary)
    return TheoremConstants(
        delta=delta, k=k, a=a, alpha3=alpha3, alpha5=alpha5, young_weight=nu,
        A1=A1, A2=A2, A3=A3, A4=A4, omega_bar=s["omega_bar"],
        h1=s["h1"], h2=h2, h3=h3, h4=s["h4"], h5=s["h5"], h6=s["h6"],
        d_V4=d_V4, d_V5=d_V5, d=d, a1=a1, a2=a2, k1=k1, k2=k2, theta1=theta1, theta2=theta2,
        theta_note=note, epsilon0=eps_c if form == "corrected" else eps_p,
        log10_epsilon0=(log_c if form == "corrected" else log_p) / math.log(10.0),
        epsilon0_as_printed=eps_p, form=form, decay_margin=eta, feasible=feasible)


CONSTRAINT_NAMES: tuple[str, ...] = (
    "V4 decay: d <= lam*delta - h2 - a*h5",
    "V5 decay: d <= k*mu - h6 - h3/a",
    "boundary cancellation: a*mu >= h1",
    "k >= 0",
)


def _fmt(value: float, log10_value: float) -> str:
    if value > 1e-300 or not math.isfinite(log10_value):
        return f"{value:.6g}"
    return f"10^{log10_value:.6g} (underflows a float)"


@dataclass(frozen=True, kw_only=True, eq=False)
class Epsilon0Result:
    r"""The largest :math:`\epsilon_0` over the Lyapunov parameters, explained.

    Attributes
    ----------
    name : str
    value : float
        The maximum; NaN when the NLP did not converge (see ``converged``, ``status``).
    form : str
        "corrected" (default) or "as_printed" (module docstring).
    method : str
    maximizer : dict
        ``delta, k, a, d`` at the optimum (the last iterate when not converged).
    active : tuple of str
        Constraints with zero slack at the maximizer (what limits :math:`\epsilon_0`).
    converged : bool
    status : str
        IPOPT's return status.
    constants : TheoremConstants
        Every proof constant at the maximizer.
    norm : str
        What :math:`\epsilon_0` bounds, and in which norm.
    """

    name: str
    value: float
    log10_value: float
    """:math:`\\log_{10}` of ``value`` (finite where ``value`` underflows to 0)."""
    form: str
    method: str
    maximizer: dict[str, float]
    active: tuple[str, ...]
    converged: bool
    status: str
    constants: TheoremConstants
    norm: str = field(default=(
        "epsilon0 bounds the gain error only: max(||K_hat^u(1,.) - K^u(1,.)||, "
        "||K_hat^m(1,.) - K^m(1,.)||) in L2(0,1) in xi, uniformly in t (implied by a sup-norm "
        "bound on (x, xi) or on xi at x = 1); the rest of the triangle does not enter."))

    def __str__(self) -> str:
        c = self.constants
        shown = _fmt(c.epsilon0, c.log10_epsilon0)
        head = (f"{self.name} = {_fmt(self.value, self.log10_value)}" if self.converged
                else f"{self.name}: NOT CONVERGED ({self.status}); last iterate gives "
                     f"{shown}, not a certified value")
        lines = [
            head + f"   [form {self.form}, {self.method}]",
            "  maximizer: " + ", ".join(f"{k} = {v:.6g}" for k, v in self.maximizer.items()),
            "  active constraints: " + ("; ".join(self.active) or "none"),
            f"  h1..h6 = {c.h1:.4g}, {c.h2:.4g}, {c.h3:.4g}, {c.h4:.4g}, {c.h5:.4g}, {c.h6:.4g}",
            f"  A1..A4 = {c.A1:.4g}, {c.A2:.4g}, {c.A3:.4g}, {c.A4:.4g};  omega_bar = "
            f"{c.omega_bar:.4g}",
            f"  a1 = {c.a1:.4g}, a2 = {c.a2:.4g}, k1 = {c.k1:.4g}, k2 = {c.k2:.4g}",
            f"  d = {c.d:.6g} (V4: {c.d_V4:.6g}, V5: {c.d_V5:.6g}), decay margin "
            f"{c.decay_margin:g}",
            "  epsilon0 as printed (no factor a) at the same point: "
            f"{_fmt(c.epsilon0_as_printed, c.log10_epsilon0 + 0.5 * math.log10(c.a))}",
            "  theta1 = " + (f"{c.theta1:.4g}" if c.theta1 is not None else "not determined")
            + ", theta2 = " + (f"{c.theta2:.4g}" if c.theta2 is not None else "not determined"),
            "  " + c.theta_note,
            "  " + self.norm,
        ]
        return "\n".join(lines)


def maximize_epsilon0(bounds: ProofBounds, *, young_weight: float = 1.0,
                      design: DesignGains | None = None, hypotheses: L1Hypotheses | None = None,
                      form: EpsilonForm = "corrected", decay_margin: float = 0.5,
                      ipopt_options: dict | None = None) -> Epsilon0Result:
    r"""Maximize :math:`\epsilon_0` over :math:`(\delta, k, a, \alpha_3, \alpha_5)` with IPOPT
    (``casadi.nlpsol``).

    The nonsmooth :math:`d = \min\{\cdot, \cdot\}` is an NLP variable with two inequality
    constraints; the objective is :math:`\log \epsilon_0^2 = -\delta - \log(a + e^{-\delta})
    + \log(d - \eta) - k - \log(\mu\bar\Gamma^2)` (+ :math:`\log a` for ``"as_printed"``), smooth
    and finite on the feasible set. :math:`\nu` (``young_weight``) is not optimized: it trades
    :math:`\epsilon_0` against :math:`\theta_1, \theta_2` (module docstring).

    Parameters
    ----------
    bounds : ProofBounds
    young_weight, design, hypotheses, form, decay_margin
        As in :func:`proof_constants`.
    ipopt_options : dict, optional
        Extra IPOPT options (e.g. ``{"max_iter": 50}``).

    Returns
    -------
    Epsilon0Result
        ``value`` is NaN and ``converged`` False if IPOPT fails or its answer violates a
        constraint.
    """
    eta = _check_form(form, decay_margin)
    nu = _pos("young_weight", young_weight)
    if not isinstance(bounds, ProofBounds):
        raise TypeError("bounds must be a ProofBounds.")
    b, s = bounds, _structural(bounds, nu)
    v = ca.SX.sym("v", 6)
    delta, k, a, d, al3, al5 = (v[i] for i in range(6))
    obj = -delta - ca.log(a + ca.exp(-delta)) + ca.log(d - eta) - k
    if form == "as_printed":
        obj = obj + ca.log(a)
    h2 = s["h2_fixed"] + al3 + al5
    h3 = s["h3_fixed"]
    if s["C3"] > 0:
        h3 = h3 + s["C3"] / al3
    if s["C5"] > 0:
        h3 = h3 + s["C5"] / al5
    g = ca.vertcat(b.lam * delta - h2 - a * s["h5"] - d,
                   a * (k * b.mu - s["h6"] - d) - h3,
                   a * b.mu - s["h1"])
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-12, "ipopt.max_iter": 3000}
    for key, val in (ipopt_options or {}).items():
        opts[f"ipopt.{key}"] = val
    a0 = max(2.0 * s["h1"] / b.mu, 1.0)
    d0 = eta + 1.0
    al0 = [math.sqrt(C) if C > 0 else 0.0 for C in (s["C3"], s["C5"])]
    h2_0 = s["h2_fixed"] + sum(al0)
    h3_0 = s["h3_fixed"] + sum(C / x for C, x in zip((s["C3"], s["C5"]), al0, strict=True) if C)
    x0 = [(h2_0 + a0 * s["h5"] + d0) / b.lam + 1.0, (s["h6"] + h3_0 / a0 + d0) / b.mu + 1.0,
          a0, d0, *al0]
    al_lb = [1e-12 if C > 0 else 0.0 for C in (s["C3"], s["C5"])]
    al_ub = [ca.inf if C > 0 else 0.0 for C in (s["C3"], s["C5"])]
    # IPOPT's tol 1e-12 can end in Search_Direction_Becomes_Too_Small at the optimum when the
    # variables are large (delta ~ 1e6 for paper-2x2's upper bounds); one retry from there with
    # tol 1e-10 (unless the caller set tol) then succeeds at the same point.
    attempts = [opts] + ([{**opts, "ipopt.tol": 1e-10}]
                         if "tol" not in (ipopt_options or {}) else [])
    first = ""
    for n_try, o in enumerate(attempts):
        solver = ca.nlpsol("epsilon0", "ipopt", {"x": v, "f": -obj, "g": g}, o)
        sol = solver(x0=x0, lbx=[1e-12, 0.0, 1e-12, eta + 1e-12, *al_lb],
                     ubx=[ca.inf] * 4 + al_ub, lbg=[0.0] * 3, ubg=[ca.inf] * 3)
        stats = solver.stats()
        if stats.get("success", False) or stats.get("return_status") in (
                "Maximum_Iterations_Exceeded", "Infeasible_Problem_Detected"):
            break
        if n_try == 0:
            first = str(stats.get("return_status", "unknown"))
            x0 = [float(t) for t in np.asarray(sol["x"]).ravel()]
    xs = [float(t) for t in np.asarray(sol["x"]).ravel()]
    gs = np.asarray(sol["g"]).ravel()
    lam_g = np.asarray(sol["lam_g"]).ravel()
    lam_x = np.asarray(sol["lam_x"]).ravel()
    # Project onto the exact feasible set (IPOPT satisfies bounds only to its tolerance); the
    # reported constants are those of the projected point, with d recomputed as the min.
    delta_s, k_s, a_s, _, al3_s, al5_s = xs
    delta_s, k_s = max(delta_s, 1e-300), max(k_s, 1e-300)
    a_s = max(a_s, s["h1"] / b.mu, 1e-300)
    al3_s, al5_s = max(al3_s, 0.0), max(al5_s, 0.0)
    const = proof_constants(b, delta=delta_s, k=k_s, a=a_s, alpha3=al3_s, alpha5=al5_s,
                            young_weight=nu, design=design, hypotheses=hypotheses, form=form,
                            decay_margin=eta)
    scale = [max(1.0, abs(b.lam * delta_s)), max(1.0, abs(a_s * k_s * b.mu)),
             max(1.0, s["h1"])]
    violated = any(gs[i] < -1e-8 * scale[i] for i in range(3))
    converged = bool(stats.get("success", False)) and not violated and const.feasible
    active = [CONSTRAINT_NAMES[i] for i in range(3)
              if gs[i] <= 1e-7 * scale[i] or abs(lam_g[i]) > 1e-9]
    if k_s <= 1e-9 or abs(lam_x[1]) > 1e-9:
        active.append(CONSTRAINT_NAMES[3])
    status = str(stats.get("return_status", "unknown"))
    if first:
        status += f" (retried with tol 1e-10 after {first})"
    success = bool(stats.get("success", False))
    if violated:
        status += " (constraint violated at the returned point)"
    elif success and not const.feasible:
        status += (f" (but the projected point is infeasible: d = {const.d:.6g} <= decay margin "
                   f"{eta:g} or a mu = {a_s * b.mu:.6g} < h_1 = {s['h1']:.6g})")
    if not converged:
        if success:
            logger.warning("epsilon0 NLP: IPOPT reported %s; epsilon_0 is not reported (NaN).",
                           status)
        else:
            logger.warning("epsilon0 NLP did not converge: %s", status)
    return Epsilon0Result(
        name="epsilon0", value=const.epsilon0 if converged else math.nan,
        log10_value=const.log10_epsilon0 if converged else math.nan, form=form,
        method=("IPOPT via casadi.nlpsol over (delta, k, a, d, alpha3, alpha5), d = min of the "
                f"two decay rates, Young weight nu = {nu:g}"),
        maximizer={"delta": delta_s, "k": k_s, "a": a_s, "d": const.d, "alpha3": al3_s,
                   "alpha5": al5_s},
        active=tuple(active), converged=converged, status=status, constants=const)
