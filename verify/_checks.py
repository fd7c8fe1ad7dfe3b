"""Checks that would catch the paper's printing errors on their own (ERRATA items 1-3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hyperno.discretize import KernelSolution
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
