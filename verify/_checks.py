"""Checks that would catch the paper's printing errors on their own (ERRATA items 1-3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_int
from hyperno.discretize import SCHEMES, AdaptationOptions, KernelSolution, PassiveIdentifier
from hyperno.symbolic import KernelForm, kernel_rhs

RESIDUAL_MIN_N = 8
"""The smallest grid with interior points for :func:`kernel_pde_residual`."""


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

    Raises
    ------
    ParameterError
        If the grid has no such points (``N < RESIDUAL_MIN_N``).
    """
    N, plant = sol.N, sol.plant
    if N < RESIDUAL_MIN_N:
        raise ParameterError(f"N = {N} is out of range for the residual check; allowed: "
                             f">= {RESIDUAL_MIN_N} (points two cells from every boundary "
                             "of the triangle).", name="N", value=N,
                             allowed=f">= {RESIDUAL_MIN_N}")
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


def _manufactured_state(x: NDArray[np.float64], r: float, rng: np.random.Generator
                        ) -> tuple[NDArray[np.float64], ...]:
    """A smooth plant state with ``u(0) = r m(0)``, and its x-derivatives (by hand)."""
    a = rng.uniform(-1.0, 1.0, size=4)
    b = rng.uniform(-1.0, 1.0, size=3)
    pi = np.pi
    m = a[0] + a[1] * np.cos(pi * x) + a[2] * np.sin(2 * pi * x) + a[3] * x**2
    m_x = -pi * a[1] * np.sin(pi * x) + 2 * pi * a[2] * np.cos(2 * pi * x) + 2 * a[3] * x
    m0 = a[0] + a[1]
    u = r * m0 + b[0] * np.sin(pi * x / 2) + b[1] * (1 - np.cos(3 * x)) + b[2] * x
    u_x = pi / 2 * b[0] * np.cos(pi * x / 2) + 3 * b[1] * np.sin(3 * x) + b[2]
    return u, u_x, m, m_x


def transformation_matrices(sol: KernelSolution
                            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""The backstepping transformation on the grid as two matrices.

    ``z = m - Au @ u - Am @ m`` is :math:`z(x_i) = m(x_i) - \int_0^{x_i} K^u(x_i, \xi) u(\xi)
    d\xi - \int_0^{x_i} K^m(x_i, \xi) m(\xi) d\xi` by the trapezoidal rule on each row.

    Returns
    -------
    (Au, Am) : ndarray, shape (N+1, N+1)
        Trapezoid weights times the kernels, zero above the diagonal (and in row 0).
    """
    N = sol.N
    h = 1.0 / N
    lower = np.tri(N + 1, dtype=bool)
    # trapezoid weights of each row i over xi_0 .. xi_i (row 0 has zero length)
    W = np.where(lower, h, 0.0)
    W[np.arange(N + 1), np.arange(N + 1)] *= 0.5
    W[:, 0] *= 0.5
    W[0, 0] = 0.0
    return W * np.where(lower, sol.Ku, 0.0), W * np.where(lower, sol.Km, 0.0)


def target_system_residual(sol: KernelSolution, *, samples: int = 4, seed: int = 0) -> float:
    r"""Relative residual of the target system :math:`z_t = \mu z_x + c_4(x) z` under the
    backstepping transformation built from ``sol`` (ERRATA item 1, independently of the kernel
    equations).

    The transformation of the paper,

    .. math::

        z(x) = m(x) - \int_0^x K^u(x, \xi) u(\xi) \, d\xi - \int_0^x K^m(x, \xi) m(\xi) \, d\xi,

    maps every solution of the plant
    :math:`u_t = -\lambda u_x + c_1 u + c_2 m`, :math:`m_t = \mu m_x + c_3 u + c_4 m`,
    :math:`u(0) = r m(0)` to one of :math:`z_t = \mu z_x + c_4(x) z` exactly when the kernels
    solve the corrected kernel system with its two boundary conditions. Since the
    transformation is linear and time-invariant, one instant suffices: for smooth manufactured
    states :math:`(u, m)` with :math:`u(0) = r m(0)` (random, from ``seed``), :math:`u_t, m_t`
    are taken from the plant equations, :math:`z_t` is the transformation of :math:`m_t` (and
    :math:`u_t`), :math:`z_x` a centred difference of :math:`z` on the grid, and the integrals
    trapezoidal sums. Nothing here uses :func:`hyperno.symbolic.kernel_rhs` or the solver: only
    the plant, the grid values of the kernels, and the target system.

    For kernels of the corrected system the residual is of order :math:`h^2`; kernels of the
    printed form (when :math:`c_4` varies), or any error in a kernel equation or boundary
    condition, leave an :math:`O(1)` residual.

    Parameters
    ----------
    sol : KernelSolution
        Kernels on the grid ``x_i = i/N`` (any ``kernel_form``, any backend).
    samples : int
        Number of manufactured states.
    seed : int
        Seed of the ``numpy.random.Generator`` that draws them.

    Returns
    -------
    float
        :math:`\max_x |z_t - \mu z_x - c_4(x) z| \,/\, \max_x |z_t|`, worst over the samples,
        over the interior nodes ``x_1 .. x_{N-1}``.
    """
    check_int("samples", samples, low=1)
    plant, x, N = sol.plant, sol.x, sol.N
    h = 1.0 / N
    c1, c2, c3, c4 = plant.sample(x)
    Au, Am = transformation_matrices(sol)

    def transform(u: NDArray[np.float64], m: NDArray[np.float64]) -> NDArray[np.float64]:
        return m - Au @ u - Am @ m

    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(samples):
        u, u_x, m, m_x = _manufactured_state(x, plant.r, rng)
        u_t = -plant.lam * u_x + c1 * u + c2 * m
        m_t = plant.mu * m_x + c3 * u + c4 * m
        z = transform(u, m)
        z_t = transform(u_t, m_t)
        z_x = (z[2:] - z[:-2]) / (2 * h)
        res = z_t[1:-1] - plant.mu * z_x - c4[1:-1] * z[1:-1]
        worst = max(worst, float(np.abs(res).max() / np.abs(z_t[1:-1]).max()))
    return worst
