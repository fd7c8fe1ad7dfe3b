r"""The backstepping kernel equations (ERRATA item 1) and their time derivative (paper eq. B2a).

Written once as plain arithmetic so that the same expressions serve CasADi symbols (``SX``/``MX``)
and numpy arrays. In characteristic form the kernel system reads

.. math::

    \mu K^u_x - \lambda K^u_\xi = F_u, \qquad \mu K^m_x + \mu K^m_\xi = F_m,

    K^u(x, x) = -\frac{c_3(x)}{\lambda + \mu}, \qquad
    K^m(x, 0) = \frac{\lambda r}{\mu} K^u(x, 0),

with, in the corrected form (the default),

.. math::

    F_u = (c_1(\xi) - c_4(x)) K^u + c_3(\xi) K^m, \qquad
    F_m = c_2(\xi) K^u + (c_4(\xi) - c_4(x)) K^m,

and, as printed in the paper, :math:`F_u = (c_1(\xi) - c_4(\xi)) K^u + c_3(\xi) K^m`,
:math:`F_m = c_2(\xi) K^u`. The two agree only when :math:`c_4` is constant.
"""

from __future__ import annotations

from typing import Any, Literal

import casadi as ca

from hyperno._validation import check_choice

KernelForm = Literal["corrected", "as_printed"]
KERNEL_FORMS: tuple[str, ...] = ("corrected", "as_printed")


def check_kernel_form(form: str) -> KernelForm:
    """Return ``form`` if it names a kernel form, else raise a
    :class:`~hyperno._validation.ParameterError` naming the choices."""
    return check_choice("kernel_form", form, KERNEL_FORMS)  # type: ignore[return-value]


def kernel_rhs(Ku: Any, Km: Any, c_xi: tuple[Any, Any, Any, Any], c4_x: Any, *,
               form: KernelForm = "corrected") -> tuple[Any, Any]:
    r"""Right-hand sides :math:`(F_u, F_m)` of the kernel equations in characteristic form.

    Parameters
    ----------
    Ku, Km : array or CasADi expression
        Kernel values at points :math:`(x, \xi)` of the triangle.
    c_xi : tuple of four arrays or expressions
        :math:`c_1(\xi), c_2(\xi), c_3(\xi), c_4(\xi)` at the same points (1/s).
    c4_x : array, scalar or expression
        :math:`c_4(x)` (1/s), broadcast against the others.
    form : {"corrected", "as_printed"}
        Which kernel system (ERRATA item 1).

    Returns
    -------
    (F_u, F_m)
        Same shape as ``Ku``.
    """
    c1, c2, c3, c4 = c_xi
    if form == "corrected":
        Fu = (c1 - c4_x) * Ku + c3 * Km
        Fm = c2 * Ku + (c4 - c4_x) * Km
    else:
        Fu = (c1 - c4) * Ku + c3 * Km
        Fm = c2 * Ku
    return Fu, Fm


def kernel_rate_rhs(Kt: tuple[Any, Any], K: tuple[Any, Any], c_xi: tuple[Any, Any, Any, Any],
                    c4_x: Any, ct_xi: tuple[Any, Any, Any, Any], c4t_x: Any, *,
                    form: KernelForm = "corrected") -> tuple[Any, Any]:
    r"""Right-hand sides of the time-differentiated kernel system (corrected eq. B2a).

    The kernel right-hand sides are bilinear in (kernel, coefficients), so

    .. math:: \partial_t F = F(K_t; c) + F(K; c_t).

    Returns
    -------
    (F_ut, F_mt)
        Same shape as the kernel arrays.
    """
    a_u, a_m = kernel_rhs(Kt[0], Kt[1], c_xi, c4_x, form=form)
    b_u, b_m = kernel_rhs(K[0], K[1], ct_xi, c4t_x, form=form)
    return a_u + b_u, a_m + b_m


def kernel_equations(form: KernelForm = "corrected") -> ca.Function:
    """The kernel equations at one point of the triangle as a CasADi ``Function``.

    Inputs ``(Ku, Km, c1_xi, c2_xi, c3_xi, c4_xi, c4_x)``, outputs ``(F_u, F_m)``; all scalars.
    """
    check_kernel_form(form)
    names = ["Ku", "Km", "c1_xi", "c2_xi", "c3_xi", "c4_xi", "c4_x"]
    s = [ca.SX.sym(n) for n in names]
    Fu, Fm = kernel_rhs(s[0], s[1], (s[2], s[3], s[4], s[5]), s[6], form=form)
    return ca.Function(f"kernel_rhs_{form}", s, [Fu, Fm], names, ["F_u", "F_m"])


def kernel_rate_equations(form: KernelForm = "corrected") -> ca.Function:
    """Time derivative of :func:`kernel_equations`, obtained by CasADi forward differentiation.

    Inputs are those of :func:`kernel_equations` followed by their time derivatives
    ``(Ku_t, Km_t, c1_xi_t, ..., c4_x_t)``; outputs ``(F_u_t, F_m_t)``. Tests compare it with the
    hand-written :func:`kernel_rate_rhs`, which is what the solvers use.
    """
    f = kernel_equations(form)
    x = [ca.SX.sym(n) for n in f.name_in()]
    xt = [ca.SX.sym(n + "_t") for n in f.name_in()]
    out = f(*x)
    rates = [ca.jtimes(o, ca.vertcat(*x), ca.vertcat(*xt)) for o in out]
    return ca.Function(f"kernel_rate_rhs_{form}", x + xt, rates,
                       f.name_in() + [n + "_t" for n in f.name_in()], ["F_u_t", "F_m_t"])
