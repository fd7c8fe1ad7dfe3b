r"""The thin plant adapter of the environments: one step of the 2x2 transport plant.

This is the one place the environments touch the plant's discretization; it uses the
schemes of :mod:`hyperno.discretize._transport` (``d_right``, ``d_left``, ``explicit_step``),
the same arithmetic as :func:`hyperno.simulate`, with the input held over the step:

.. math::

    u_t + \lambda u_x = c_1 u + c_2 m, \quad m_t - \mu m_x = c_3 u + c_4 m, \quad
    u(0) = r m(0), \quad m(1) = U.

The ARZ environment steps :func:`hyperno.discretize._arz_schemes.arz_fv_step` directly (it is
already a pure function of the cells).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hyperno.discretize._transport import TransportScheme, explicit_step
from hyperno.symbolic import Plant2x2


@dataclass(frozen=True, eq=False)
class Transport2x2:
    """The discretized 2x2 plant on the grid ``x_i = i/N``.

    Attributes
    ----------
    plant : Plant2x2
    scheme : TransportScheme
    N : int
        Grid intervals.
    """

    plant: Plant2x2
    scheme: TransportScheme
    N: int

    def __post_init__(self) -> None:
        x = np.arange(self.N + 1) / self.N
        c = self.plant.sample(x)
        object.__setattr__(self, "_c_u", c[[0, 2]].copy())  # coefficients of u in (u_t, m_t)
        object.__setattr__(self, "_c_m", c[[1, 3]].copy())  # coefficients of m

    def step(self, z: NDArray[np.float64], U: float, dt: float) -> NDArray[np.float64]:
        """Advance ``z = (u, m)`` (shape (2, N+1)) by ``dt`` (s) with ``m(1) = U`` held.

        Returns a new array; its boundary values satisfy ``u(0) = r m(0)`` and ``m(1) = U``.
        """
        sch, dx = self.scheme, 1.0 / self.N
        lam, mu, r = self.plant.lam, self.plant.mu, self.plant.r
        c_u, c_m = self._c_u, self._c_m  # type: ignore[attr-defined]

        def bc(s: NDArray[np.float64]) -> None:
            s[1, -1] = U
            s[0, 0] = r * s[1, 0]

        def rhs(s: NDArray[np.float64]) -> NDArray[np.float64]:
            d = c_u * s[0] + c_m * s[1]
            d[0] -= lam * sch.d_right(s[0], dx)
            d[1] += mu * sch.d_left(s[1], dx)
            d[0, 0] = 0.0
            d[1, -1] = 0.0
            return d

        z = z.copy()
        bc(z)
        z = explicit_step(z, rhs, lambda s, a, d: s + a * d, dt, sch.stages, bc)
        z[0, 0] = r * z[1, 0]  # the algebraic boundary value at the end of the step
        return z

    def matrices(self, dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The step as a linear map: ``step(z, U, dt).ravel() == A @ z.ravel() + B * U``.

        The scheme, the reaction terms and the boundary conditions are linear in ``(z, U)``, so
        ``A`` (shape (2(N+1), 2(N+1))) and ``B`` (shape (2(N+1),)) are built by stepping the
        unit vectors through :meth:`step`: the same arithmetic, one matrix-vector product per
        step afterwards (equal to :meth:`step` to round-off; tests/test_envs.py checks it).
        """
        n = 2 * (self.N + 1)
        eye = np.eye(n)
        A = np.stack([self.step(eye[k].reshape(2, -1), 0.0, dt).ravel() for k in range(n)],
                     axis=1)
        B = self.step(np.zeros((2, self.N + 1)), 1.0, dt).ravel()
        return A, B
