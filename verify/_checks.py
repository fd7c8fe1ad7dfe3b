"""Checks that would catch the paper's printing errors on their own (ERRATA items 1-3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hyperno.discretize import SCHEMES, AdaptationOptions, KernelSolution, PassiveIdentifier
from hyperno.symbolic import KernelForm, kernel_rhs


def kernel_pde_residual(sol: KernelSolution, *, kernel_form: KernelForm = "corrected"
                        ) -> tuple[float, float]:
    r"""Residual of the kernel PDEs on a computed solution, by centred differences.

    Independent of how ``sol`` was computed: the derivatives are second-order centred differences
    of the grid values at interior points, and the right-hand side is evaluated with
    :func:`hyperno.symbolic.kernel_rhs` in the form asked for. A solution of that form has a
    residual of order :math:`h^2`; a solution of the other form, when :math:`c_4` varies, an
    :math:`O(1)` residual. This is the check that catches ERRATA item 1.

    Returns
    -------
    (res_u, res_m) : float
        Max-norm residuals of :math:`\mu K^u_x - \lambda K^u_\xi - F_u` and
        :math:`\mu K^m_x + \mu K^m_\xi - F_m` over points at least two cells from the boundary.
    """
    N, plant = sol.N, sol.plant
    h = 1.0 / N
    x = sol.x
    c = plant.sample(x)
    i, j = np.nonzero(np.tri(N + 1, k=-4, dtype=bool))
    keep = (j >= 2) & (i <= N - 2)
    i, j = i[keep], j[keep]

    def d_x(K: NDArray[np.float64]) -> NDArray[np.float64]:
        return (K[i + 1, j] - K[i - 1, j]) / (2 * h)

    def d_xi(K: NDArray[np.float64]) -> NDArray[np.float64]:
        return (K[i, j + 1] - K[i, j - 1]) / (2 * h)

    Ku, Km = sol.Ku[i, j], sol.Km[i, j]
    Fu, Fm = kernel_rhs(Ku, Km, tuple(c[:, j]), c[3, i], form=kernel_form)
    lam, mu = plant.lam, plant.mu
    res_u = mu * d_x(sol.Ku) - lam * d_xi(sol.Ku) - Fu
    res_m = mu * d_x(sol.Km) + mu * d_xi(sol.Km) - Fm
    return float(np.abs(res_u).max()), float(np.abs(res_m).max())


def identifier_boundary_residual(identifier_bc: str = "corrected", *, samples: int = 200,
                                 seed: int = 0) -> float:
    r"""How far the identifier's boundary value is from the one its proof needs (ERRATA item 2).

    The proof of the identifier lemma uses :math:`e_1(0) = \tilde r m(0)/(1 + m(0)^2)`. For random
    :math:`r, \hat r, m(0)` with :math:`u(0) = r m(0)`, this returns
    :math:`\max |e_1(0) - \tilde r m(0)/(1 + m(0)^2)|` for the given boundary form: zero (to
    round-off) for the corrected form, of order one for the printed one.
    """
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 1.0, 5)
    ident = PassiveIdentifier(1.0, 1.0, x, SCHEMES["upwind1"],
                              AdaptationOptions(identifier_bc=identifier_bc))
    worst = 0.0
    for _ in range(samples):
        r, r_hat, m0 = rng.uniform(-5, 5, size=3)
        m = np.full(5, m0)
        u = np.full(5, r * m0)
        s = {"uh": np.zeros(5), "mh": np.zeros(5), "rh": r_hat}
        ident.apply_bc(s, u, m, 0.0)
        e1 = u[0] - s["uh"][0]
        worst = max(worst, abs(e1 - (r - r_hat) * m0 / (1 + m0**2)))
    return worst


def arz_boundary_coefficient(arz, *, delta: float = 1e-6) -> tuple[float, float, float]:
    r"""The ARZ boundary coefficient three ways (ERRATA item 3).

    Returns ``(r0, r0_numerical, r0_printed)``: :attr:`ARZ.r0`; the ratio
    :math:`u_1(0)/m_1(0)` obtained by perturbing the nonlinear inflow condition
    :math:`\rho(0) = q^*/v(0)` by a central difference; and the printed
    :math:`(\rho^* V(\rho^*) + v^*)/v^*`. The first two agree; the printed value does not.
    """
    def u1_of(dv: float) -> float:
        v = arz.v_star + dv
        rho = arz.q_star / v
        u1, _ = arz.to_characteristic(np.array([rho]), np.array([v]), np.zeros(1))
        return float(u1[0])

    numerical = (u1_of(delta) - u1_of(-delta)) / (2 * delta)
    printed = (arz.rho_star * float(arz.V(arz.rho_star)) + arz.v_star) / arz.v_star
    return arz.r0, numerical, printed
