r"""The 2x2 plant step and the adaptive controller's step as CasADi Functions.

The arithmetic is that of :func:`hyperno.discretize.simulate` (the numpy reference), written
once more over CasADi ``SX``: the scheme's own ``d_right``/``d_left`` and the shared
:func:`explicit_step` run on ``SX`` unchanged; the exact local flow of the identifier errors and
estimates (:func:`hyperno.discretize.loop._identifier.damped_flow`)
is spelled out in real arithmetic
on (real, imaginary) pairs, branch for branch. The kernel gains
:math:`(K^u(1, \cdot), K^m(1, \cdot))` are an input of every step, so any
:class:`KernelProvider` plugs in; :mod:`._compiled_loop` composes the exact kernel scheme into
the same graph.

One step of the plant from the state ``(u, m)`` left by the previous step (its boundary nodes
are those of the previous step):

.. math::

    U_n = \mathrm{trapz}(K^u u + K^m m)\ \text{(or given)}, \quad
    m_N \leftarrow U_n, \quad u_0 \leftarrow r m_0, \quad
    (u, m) \leftarrow \text{Euler or RK4 step of the upwind method of lines},

with the boundary values of every RK4 stage set the same way (``U`` from the stage's state, or
held). The adaptive step adds the identifier transport and the :math:`\hat r` law to the
explicit step and the exact local flow over ``h`` after it (Strang splitting, see
:mod:`hyperno.discretize.loop._identifier`).

Parameters that do not change the structure of the graph (the plant's coefficients, ``r``, the
adaptation gains and bounds, ``dt``) are inputs, so one compiled library serves every plant with
the same ``(lam, mu, N, scheme)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..loop._identifier import PassiveIdentifier
from ..plants._transport import TransportScheme, explicit_step, get_scheme

CONTROLS: tuple[str, ...] = ("input", "gains")
"""How the plant step gets ``U``: held over the step (``"input"``), or the trapezoidal law of
the given gains, recomputed at every RK4 stage as ``simulate`` does (``"gains"``)."""


# ---------------------------------------------------------------------------------------------
# small SX helpers


def _elements(v: ca.SX) -> NDArray[np.object_]:
    """The entries of an SX column as a numpy object array (for the scheme's numpy code)."""
    return np.array([v[i] for i in range(v.numel())], dtype=object)


def _column(a: NDArray[np.object_]) -> ca.SX:
    return ca.vertcat(*[ca.SX(e) for e in a])


def _d_right(sch: TransportScheme, v: ca.SX, dx: float) -> ca.SX:
    return _column(sch.d_right(_elements(v), dx))


def _d_left(sch: TransportScheme, v: ca.SX, dx: float) -> ca.SX:
    return _column(sch.d_left(_elements(v), dx))


def _trapz(f: ca.SX, dx: float) -> ca.SX:
    """``dx (sum f - (f_0 + f_N)/2)``, as :func:`._transport.trapezoid`."""
    return dx * (ca.sum1(f) - 0.5 * (f[0] + f[f.numel() - 1]))


def _sq_norm(u: ca.SX, m: ca.SX) -> ca.SX:
    """``u.u + m.m - (u_0^2 + u_N^2 + m_0^2 + m_N^2)/2`` (the trapezoidal norm over dx)."""
    n = u.numel()
    return (ca.dot(u, u) + ca.dot(m, m)
            - 0.5 * (u[0] ** 2 + u[n - 1] ** 2 + m[0] ** 2 + m[n - 1] ** 2))


def _proj(tau: ca.SX, hat: ca.SX, bound: ca.SX) -> ca.SX:
    """:func:`._identifier.proj`: zero where ``|hat| >= bound`` and ``hat * tau >= 0``."""
    return ca.if_else(ca.logic_and(ca.fabs(hat) >= bound, hat * tau >= 0), 0.0, tau)


def _phi(z: ca.SX, ez: ca.SX) -> ca.SX:
    """``(e^z - 1)/z`` (real), by its series ``1 + z/2 + z^2/6`` for ``|z| < 1e-4``."""
    small = ca.fabs(z) < 1e-4
    return ca.if_else(small, 1 + z / 2 + z**2 / 6, (ez - 1) / ca.if_else(small, 1.0, z))


def damped_flow_sx(e0: ca.SX, q0: ca.SX, k: ca.SX, om2: ca.SX, h: ca.SX) -> tuple[ca.SX, ca.SX]:
    r""":func:`._identifier.damped_flow` in SX: the exact flow of
    :math:`e' = -q - k e,\ q' = \Omega^2 e` over ``h``, in real arithmetic.

    Parameters
    ----------
    e0, q0, om2 : SX, shape (n, 1)
        Initial values and :math:`\Omega^2` (1/s^2), one system per entry.
    k : SX scalar
        Damping rate (1/s).
    h : SX scalar
        Time (s).

    Returns
    -------
    (e_h, E) : SX, shape (n, 1) each
        :math:`e(h)` and :math:`\int_0^h e\,ds`.

    Notes
    -----
    The branches of the numpy function, with :math:`\delta = k/2`,
    :math:`D^2 = \delta^2 - \Omega^2`: over-damped (:math:`D^2 \ge 0`) the real roots
    :math:`s_1 = -\Omega^2/(\delta + D)`, :math:`s_2 = -(\delta + D)` as there; under-damped
    (:math:`D = i\omega`) the same solution written as
    :math:`e = \mathrm{Re}\,[(e_0 - i b/\omega) e^{(-\delta + i\omega) t}]`,
    :math:`b = -q_0 - \delta e_0`, so that no complex division by :math:`2D` is needed
    (the numpy function's complex pair; equal in exact arithmetic); the double-root form for
    :math:`|D| h < 10^{-5}` and the series for small exponents as there.
    """
    delta = 0.5 * k
    x = delta**2 - om2
    over = x >= 0
    Dr = ca.sqrt(ca.fmax(x, 0.0))
    w = ca.sqrt(ca.fmax(-x, 0.0))
    confluent = (Dr + w) * h < 1e-5  # |D| h (one of Dr, w is zero)
    # over-damped: e = A1 e^{s1 t} + A2 e^{s2 t}
    den = delta + Dr
    s1 = -om2 / ca.if_else(den == 0, 1.0, den)
    s2 = -(delta + Dr)
    A1 = (s1 * e0 - q0) / ca.if_else(ca.logic_or(confluent, ca.logic_not(over)), 1.0, 2 * Dr)
    A2 = e0 - A1
    z0, z1 = s1 * h, s2 * h
    ez0, ez1 = ca.exp(z0), ca.exp(z1)
    e_over = A1 * ez0 + A2 * ez1
    E_over = h * (A1 * _phi(z0, ez0) + A2 * _phi(z1, ez1))
    # under-damped: e = Re[(e0 - i beta) e^{z t}], z = -delta + i w, beta = b / w
    b = -q0 - delta * e0
    beta = b / ca.if_else(ca.logic_or(confluent, over), 1.0, w)
    zr, zi = -delta * h, w * h
    ezr = ca.exp(zr)
    cs, sn = ca.cos(zi), ca.sin(zi)
    e_under = ezr * (e0 * cs + beta * sn)
    # (e^{zh} - 1)/(zh), series for |zh| < 1e-4
    small = zr**2 + zi**2 < 1e-8
    ar, ai = ezr * cs - 1, ezr * sn
    d = ca.if_else(small, 1.0, zr**2 + zi**2)
    p_r = ca.if_else(small, 1 + zr / 2 + (zr**2 - zi**2) / 6, (ar * zr + ai * zi) / d)
    p_i = ca.if_else(small, zi / 2 + zr * zi / 3, (ai * zr - ar * zi) / d)
    E_under = h * (e0 * p_r + beta * p_i)
    # double root s = -delta: e = (e0 + b t) e^{-delta t}
    zc = zr
    phi1 = _phi(zc, ezr)
    psi = ca.if_else(ca.fabs(zc) < 1e-3, 0.5 + zc / 3 + zc**2 / 8 + zc**3 / 30,
                     (ezr * (zc - 1) + 1) / ca.if_else(ca.fabs(zc) < 1e-3, 1.0, zc**2))
    e_c = (e0 + b * h) * ezr
    E_c = h * e0 * phi1 + b * h**2 * psi
    e_h = ca.if_else(confluent, e_c, ca.if_else(over, e_over, e_under))
    E = ca.if_else(confluent, E_c, ca.if_else(over, E_over, E_under))
    return e_h, E


# ---------------------------------------------------------------------------------------------
# parameters


@dataclass(frozen=True, kw_only=True)
class StepLayout:
    """Sizes of the step Functions' inputs for one grid: ``n = N + 1`` nodes."""

    N: int

    @property
    def n(self) -> int:
        return self.N + 1

    @property
    def n_params(self) -> int:
        """Length of the adaptive parameter vector of :func:`adaptive_parameters`."""
        return 6 * self.n + 4 * self.n + 4 + 4 + 4 + 7 + 1


def adaptive_parameters(plant_c: NDArray[np.float64], r: float, ident: PassiveIdentifier
                        ) -> NDArray[np.float64]:
    """The parameter vector of :func:`adaptive_step_function` for the true coefficients
    ``plant_c`` (4, N+1) and ``r`` and the identifier ``ident`` (its options and weights).

    Layout: ``c1..c4`` (4n), ``gamma_i e^{-+gamma_w x}`` (4n), ``e^{-gamma_w x}``,
    ``e^{gamma_w x}`` (2n), ``adapt1..4`` (4), ``cbar1..4`` (4), ``adapt_i/gamma_i`` (4),
    ``r``, ``adapt5``, ``gamma5``, ``rbar``, ``rho_I``, the boundary-condition flag
    (1 = corrected) and ``adapt5 lam / (2 gamma5)``, then 0 (padding).
    """
    opt = ident.options
    adapt = np.array(opt.adapt, dtype=float)
    g = np.array(opt.gains, dtype=float)
    return np.concatenate([
        np.asarray(plant_c, dtype=float).ravel(), ident._gw4.ravel(),
        ident._w_minus, ident._w_plus,
        adapt[:4], np.array(opt.c_bounds, dtype=float), adapt[:4] / g[:4],
        [r, adapt[4], g[4], opt.r_bound, opt.identifier_gain,
         1.0 if opt.identifier_bc == "corrected" else 0.0, adapt[4] * ident.lam / (2 * g[4]),
         0.0]])


@dataclass(frozen=True)
class _Params:
    c: list[ca.SX]
    gw: list[ca.SX]
    w_minus: ca.SX
    w_plus: ca.SX
    adapt: list[ca.SX]
    bounds: list[ca.SX]
    v_c: list[ca.SX]
    r: ca.SX
    adapt5: ca.SX
    g5: ca.SX
    rbar: ca.SX
    rho: ca.SX
    bc_corrected: ca.SX
    v_r: ca.SX


def _unpack(p: ca.SX, n: int) -> _Params:
    def vec(i: int) -> ca.SX:
        return p[i * n:(i + 1) * n]

    o = 10 * n
    return _Params(c=[vec(i) for i in range(4)], gw=[vec(4 + i) for i in range(4)],
                   w_minus=vec(8), w_plus=vec(9),
                   adapt=[p[o + i] for i in range(4)], bounds=[p[o + 4 + i] for i in range(4)],
                   v_c=[p[o + 8 + i] for i in range(4)], r=p[o + 12], adapt5=p[o + 13],
                   g5=p[o + 14], rbar=p[o + 15], rho=p[o + 16], bc_corrected=p[o + 17],
                   v_r=p[o + 18])


# ---------------------------------------------------------------------------------------------
# the plant step


def _plant_parts(lam: float, mu: float, N: int, sch: TransportScheme, c: list[ca.SX], r: ca.SX
                 ) -> tuple[Callable, Callable]:
    """``(reaction, plant_rates)`` of ``simulate``'s ``rhs`` for the plant."""
    dx = 1.0 / N
    n = N + 1

    def reaction(u: ca.SX, m: ca.SX) -> tuple[ca.SX, ca.SX]:
        return c[0] * u + c[1] * m, c[2] * u + c[3] * m

    def rates(u: ca.SX, m: ca.SX, react: tuple[ca.SX, ca.SX]) -> tuple[ca.SX, ca.SX]:
        du = -lam * _d_right(sch, u, dx) + react[0]
        dm = mu * _d_left(sch, m, dx) + react[1]
        du[0] = 0.0
        dm[n - 1] = 0.0
        return du, dm

    return reaction, rates


def plant_step_expressions(lam: float, mu: float, N: int, scheme: str, control: str, *,
                           u: ca.SX, m: ca.SX, c: list[ca.SX], r: ca.SX, dt: ca.SX,
                           U: ca.SX | None = None,
                           gains: tuple[ca.SX, ca.SX] | None = None,
                           solve_boundary: bool = False,
                           stage_inputs: list[ca.SX] | None = None) -> dict[str, ca.SX]:
    """The plant step as SX expressions (see :func:`plant_step_function`).

    With ``solve_boundary`` the law ``U = trapz(Ku u + Km m)`` is solved for ``U`` with
    :math:`u_0 = r m_0` and :math:`m_N = U + v` inside the trapezoid (``U`` is then ``v``, the
    additive input), the algebraic constraint of :func:`linear_loop`; without, ``simulate``'s
    lagged form is used (the trapezoid reads the incoming boundary values :math:`u_0, m_N`),
    plus ``U`` if given.

    ``stage_inputs`` (lagged form only): one SX scalar per evaluation of the law (1 for Euler,
    4 for RK4: the step's start and the three intermediate stages, in order), added to that
    evaluation only; the states the law reads are returned under ``"stage_u"``, ``"stage_m"``
    (lists of SX). This is the structure a gain error has in ``simulate``: it acts through the
    trapezoid at every stage.
    """
    sch = get_scheme(scheme)
    n = N + 1
    dx = 1.0 / N
    reaction, rates = _plant_parts(lam, mu, N, sch, c, r)
    seen: list[dict] = []

    def law(s: dict) -> ca.SX:
        if control == "input":
            return U
        Ku, Km = gains
        if stage_inputs is not None:
            seen.append({"u": ca.SX(s["u"]), "m": ca.SX(s["m"])})
            return _trapz(Ku * s["u"] + Km * s["m"], dx) + stage_inputs[len(seen) - 1]
        if solve_boundary:  # U = rest + w_N Km_N (U + v), with u_0 = r m_0 of this state
            uu = ca.vertcat(r * s["m"][0], s["u"][1:])
            mm = ca.vertcat(s["m"][:n - 1], 0.0)
            rest = _trapz(Ku * uu + Km * mm, dx)
            wN = 0.5 * dx
            return (rest + wN * Km[n - 1] * U) / (1.0 - wN * Km[n - 1]) + U
        law_U = _trapz(Ku * s["u"] + Km * s["m"], dx)
        return law_U if U is None else law_U + U

    def bc(s: dict, Uin: ca.SX) -> None:
        s["m"][n - 1] = Uin
        s["u"][0] = r * s["m"][0]

    def rhs(s: dict) -> dict:
        du, dm = rates(s["u"], s["m"], reaction(s["u"], s["m"]))
        return {"u": du, "m": dm}

    def axpy(s: dict, a: float, d: dict) -> dict:
        return {k: s[k] + a * d[k] for k in ("u", "m")}

    s = {"u": ca.SX(u), "m": ca.SX(m)}
    U_n = law(s)
    bc(s, U_n)
    post = {"u": ca.SX(s["u"]), "m": ca.SX(s["m"])}
    new = explicit_step(s, rhs, axpy, dt, sch.stages, lambda st: bc(st, law(st)))
    out = {"u_post": post["u"], "m_post": post["m"], "U": U_n, "u": new["u"], "m": new["m"]}
    if stage_inputs is not None:
        out["stage_u"] = [z["u"] for z in seen]
        out["stage_m"] = [z["m"] for z in seen]
    return out


def plant_step_function(lam: float, mu: float, N: int, *, scheme: str = "upwind2",
                        control: str = "input") -> ca.Function:
    """One step of the 2x2 plant of :func:`simulate` as a CasADi Function.

    Parameters
    ----------
    lam, mu : float
        Transport speeds (1/s).
    N : int
        Grid intervals; ``n = N + 1`` nodes.
    scheme : {"upwind2", "upwind1"}
    control : {"input", "gains"}
        ``"input"``: the input ``U`` is held over the step (``simulate`` with a delay, an open
        loop, an RL action). ``"gains"``: ``U = trapz(Ku u + Km m)`` at the start and at every
        RK4 stage (``simulate`` without delay).

    Returns
    -------
    casadi.Function
        ``plant_step(u, m, U | Ku, Km, c, r, dt) -> (u_post, m_post, U_applied, u_next, m_next)``:
        ``u, m`` (n,) the state of the previous step; ``Ku, Km`` (n,) the gains
        :math:`K(1, \\xi_j)`; ``c`` (4n,) the coefficients ``c1..c4`` on the grid (1/s), ``r``
        and ``dt`` (s). ``u_post, m_post`` is the state with the step's boundary values (what
        ``simulate`` records at ``t``), ``U`` the input applied at ``t``, ``u_next, m_next``
        the state at ``t + dt``.
    """
    if control not in CONTROLS:
        raise ValueError(f"control must be one of {CONTROLS}; got {control!r}.")
    n = N + 1
    u, m = ca.SX.sym("u", n), ca.SX.sym("m", n)
    c = ca.SX.sym("c", 4 * n)
    r, dt = ca.SX.sym("r"), ca.SX.sym("dt")
    cs = [c[i * n:(i + 1) * n] for i in range(4)]
    if control == "input":
        U = ca.SX.sym("U")
        ins, names = [u, m, U], ["u", "m", "U"]
        ex = plant_step_expressions(lam, mu, N, scheme, control, u=u, m=m, c=cs, r=r, dt=dt,
                                    U=U)
    else:
        Ku, Km = ca.SX.sym("Ku", n), ca.SX.sym("Km", n)
        ins, names = [u, m, Ku, Km], ["u", "m", "Ku", "Km"]
        ex = plant_step_expressions(lam, mu, N, scheme, control, u=u, m=m, c=cs, r=r, dt=dt,
                                    gains=(Ku, Km))
    outs = ["u_post", "m_post", "U", "u", "m"]
    return ca.Function(f"plant_step_{control}", [*ins, c, r, dt], [ex[k] for k in outs],
                       [*names, "c", "r", "dt"],
                       ["u_post", "m_post", "U_applied", "u_next", "m_next"])


# ---------------------------------------------------------------------------------------------
# the adaptive step


def local_flow_sx(u: ca.SX, m: ca.SX, uh: ca.SX, mh: ca.SX, ch: list[ca.SX], h: ca.SX,
                  source: tuple[ca.SX, ca.SX], p: _Params, dx: float
                  ) -> tuple[ca.SX, ca.SX, list[ca.SX], ca.SX, ca.SX]:
    """:meth:`PassiveIdentifier.local_flow` in SX: ``(uh, mh, ch, crossings, violations)``."""
    n = u.numel()
    k = (p.rho * dx) * _sq_norm(u, m)
    e0 = [u - uh, m - mh]
    phi = [u, m]
    gwphi = [p.gw[i] * phi[i % 2] for i in range(4)]
    tau = [gwphi[i] * e0[i // 2] for i in range(4)]
    active = [p.adapt[i] * ca.if_else(_proj(tau[i], ch[i], p.bounds[i]) == tau[i], 1.0, 0.0)
              for i in range(4)]
    rate = [active[i] * gwphi[i] for i in range(4)]
    eh, E = [], []
    for b in range(2):
        om2 = rate[2 * b] * u + rate[2 * b + 1] * m
        q0 = ch[2 * b] * u + ch[2 * b + 1] * m - source[b]
        e_h, E_h = damped_flow_sx(e0[b], q0, k, om2, h)
        # boundary nodes uh(0), mh(1) are algebraic: the error is held there
        j = 0 if b == 0 else n - 1
        e_h[j] = e0[b][j]
        E_h[j] = e0[b][j] * h
        eh.append(e_h)
        E.append(E_h)
    new_ch, cross, viol = [], 0.0, 0.0
    for i in range(4):
        new = ch[i] + rate[i] * E[i // 2]
        outside = ca.fabs(new) > p.bounds[i]
        held = ca.logic_and(ca.fabs(ch[i]) >= p.bounds[i], ch[i] * tau[i] > 0)
        cross = cross + ca.sum1(ca.if_else(ca.logic_and(outside, ca.logic_not(held)), 1.0, 0.0))
        viol = viol + ca.sum1(ca.if_else(ca.logic_and(outside, held), 1.0, 0.0))
        new_ch.append(ca.fmin(ca.fmax(new, -p.bounds[i]), p.bounds[i]))
    return u - eh[0], m - eh[1], new_ch, cross, viol


def adaptive_step_expressions(lam: float, mu: float, N: int, scheme: str, *,
                              x: dict[str, ca.SX], gains: tuple[ca.SX, ca.SX], h: ca.SX,
                              dt: ca.SX, params: ca.SX) -> dict[str, ca.SX]:
    """The adaptive step as SX expressions (see :func:`adaptive_step_function`)."""
    sch = get_scheme(scheme)
    n = N + 1
    dx = 1.0 / N
    p = _unpack(params, n)
    reaction, rates = _plant_parts(lam, mu, N, sch, p.c, p.r)
    Ku, Km = gains

    def control(s: dict) -> ca.SX:
        return _trapz(Ku * s["uh"] + Km * s["mh"], dx)

    def uh0(rh: ca.SX, u: ca.SX, m: ca.SX) -> ca.SX:
        first = p.bc_corrected * m[0] + (1 - p.bc_corrected) * u[0]
        return (rh * first + u[0] * m[0] ** 2) / (1 + m[0] ** 2)

    def bc(s: dict, Uin: ca.SX) -> None:
        s["m"][n - 1] = Uin
        s["u"][0] = p.r * s["m"][0]
        s["uh"][0] = uh0(s["rh"], s["u"], s["m"])
        s["mh"][n - 1] = Uin

    def r_tau(s: dict) -> ca.SX:
        return p.g5 * (s["u"][0] - s["uh"][0]) * s["m"][0]

    def rhs(s: dict) -> dict:
        react = reaction(s["u"], s["m"])
        du, dm = rates(s["u"], s["m"], react)
        duh, dmh = rates(s["uh"], s["mh"], react)  # transport plus the plant's reaction terms
        return {"u": du, "m": dm, "uh": duh, "mh": dmh,
                "rh": p.adapt5 * _proj(r_tau(s), s["rh"], p.rbar)}

    def axpy(s: dict, a: float, d: dict) -> dict:
        return {k: s[k] + a * d[k] for k in ("u", "m", "uh", "mh", "rh")}

    s = {k: ca.SX(x[k]) for k in ("u", "m", "uh", "mh", "rh")}
    ch = [x["ch"][i * n:(i + 1) * n] for i in range(4)]
    U = control(s)
    bc(s, U)
    post = {k: ca.SX(s[k]) for k in ("u", "m", "uh", "mh")}
    e1, e2 = post["u"] - post["uh"], post["m"] - post["mh"]
    V1 = _trapz(p.w_minus * e1**2, dx) + _trapz(p.w_plus * e2**2, dx)
    for i in range(4):
        V1 = V1 + _trapz((p.c[i] - ch[i]) ** 2, dx) * p.v_c[i]
    V1 = V1 + p.v_r * (p.r - s["rh"]) ** 2
    r_start, tau_start = s["rh"], r_tau(s)
    new = explicit_step(s, rhs, axpy, dt, sch.stages, lambda st: bc(st, control(st)))
    fin = ca.dot(new["u"], new["u"]) + ca.dot(new["m"], new["m"])
    # clip r-hat back onto its bound (ClipCount)
    rh = new["rh"]
    out_r = ca.fabs(rh) > p.rbar
    held_r = ca.logic_and(ca.fabs(r_start) >= p.rbar, r_start * tau_start > 0)
    cross = ca.if_else(ca.logic_and(out_r, ca.logic_not(held_r)), 1.0, 0.0)
    viol = ca.if_else(ca.logic_and(out_r, held_r), 1.0, 0.0)
    rh = ca.if_else(out_r, ca.fmin(ca.fmax(rh, -p.rbar), p.rbar), rh)
    u, m = new["u"], new["m"]
    u[0] = p.r * m[0]
    uh = new["uh"]
    uh[0] = uh0(rh, u, m)
    uh_n, mh_n, ch_n, cr, vi = local_flow_sx(u, m, uh, new["mh"], ch, h, reaction(u, m), p, dx)
    return {"u_post": post["u"], "m_post": post["m"], "uh_post": post["uh"],
            "mh_post": post["mh"], "U": U, "V1": V1, "norm": ca.sqrt(dx * _sq_norm(
                post["u"], post["m"])), "fin": fin,
            "u": u, "m": m, "uh": uh_n, "mh": mh_n, "ch": ca.vertcat(*ch_n), "rh": rh,
            "crossings": cross + cr, "violations": viol + vi}


ADAPTIVE_STATE = ("u", "m", "uh", "mh", "ch", "rh")
ADAPTIVE_OUTPUTS = ("u_post", "m_post", "uh_post", "mh_post", "U", "V1", "norm", "fin",
                    "u", "m", "uh", "mh", "ch", "rh", "crossings", "violations")


def adaptive_step_function(lam: float, mu: float, N: int, *, scheme: str = "upwind2"
                           ) -> ca.Function:
    r"""One step of :func:`simulate`'s adaptive loop (no delay) as a CasADi Function.

    ``adaptive_step(u, m, uh, mh, ch, rh, Ku, Km, h, dt, p) -> (u_post, m_post, uh_post,
    mh_post, U, V1, norm, fin, u_next, m_next, uh_next, mh_next, ch_next, rh_next, crossings,
    violations)``.

    Parameters (inputs)
    -------------------
    u, m, uh, mh : (n,)
        Plant and identifier state as the previous step left it (after its local flow).
    ch : (4n,)
        Estimates :math:`\hat c_1 .. \hat c_4` on the grid (1/s); ``rh`` :math:`\hat r`.
    Ku, Km : (n,)
        The gains :math:`K(1, \xi_j)` of this step (from any provider).
    h : scalar
        Length of the local flow after the explicit step (s): ``dt``, or ``dt/2`` in the last
        step of a run.
    dt : scalar
        Time step (s).
    p : (:attr:`StepLayout.n_params`,)
        :func:`adaptive_parameters`.

    Returns (outputs)
    -----------------
    The state at ``t`` with the boundary values set (``*_post``, what ``simulate`` records),
    ``U`` applied at ``t``, the identifier Lyapunov functional ``V1`` and the trapezoidal norm
    there, ``fin`` = ``u.u + m.m`` after the explicit step (finite unless it blew up), the next
    state, and the numbers of projection clips (crossings, violations, see :class:`ClipCount`)
    of this step.
    """
    n = N + 1
    lay = StepLayout(N=N)
    x = {k: ca.SX.sym(k, 4 * n if k == "ch" else (1 if k == "rh" else n))
         for k in ADAPTIVE_STATE}
    Ku, Km = ca.SX.sym("Ku", n), ca.SX.sym("Km", n)
    h, dt = ca.SX.sym("h"), ca.SX.sym("dt")
    params = ca.SX.sym("p", lay.n_params)
    ex = adaptive_step_expressions(lam, mu, N, scheme, x=x, gains=(Ku, Km), h=h, dt=dt,
                                   params=params)
    return ca.Function("adaptive_step", [*x.values(), Ku, Km, h, dt, params],
                       [ex[k] for k in ADAPTIVE_OUTPUTS],
                       [*ADAPTIVE_STATE, "Ku", "Km", "h", "dt", "p"],
                       [k + "_next" if k in ADAPTIVE_STATE else k for k in ADAPTIVE_OUTPUTS])


__all__ = ["CONTROLS", "StepLayout", "adaptive_parameters",
           "adaptive_step_function", "damped_flow_sx", "plant_step_function"]
