r"""The environments' plant adapter: the library's steppable plants, one env step each.

``Hyperbolic2x2-v0`` steps :class:`hyperno.discretize.Linear2x2Plant` (the 2x2 upwind schemes
of :func:`hyperno.simulate`) and ``ARZ-v0`` steps :class:`hyperno.discretize.ARZPlant` (the
finite volumes of :func:`hyperno.simulate_arz`); the input is held over each step. This module
is the one place the environments touch the plants.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hyperno.discretize import Linear2x2Plant, PlantState


def step_2x2(plant: Linear2x2Plant, z: NDArray[np.float64], U: float, dt: float
             ) -> NDArray[np.float64]:
    """Advance ``z = (u, m)`` (shape (2, N+1)) by ``dt`` (s) with ``m(1) = U`` held.

    Returns a new array whose boundary values hold at the new time: :math:`m(1) = U` and
    :math:`u(0) = r m(0)` (the plant's :meth:`~Linear2x2Plant.settle`).
    """
    s = plant.settle(plant.step(PlantState(z[0], z[1]), U, dt))
    return np.stack([s.u, s.m])


def linear_map_2x2(plant: Linear2x2Plant, dt: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The step of :func:`step_2x2` as a linear map: ``A @ z.ravel() + B * U``.

    The scheme, the reaction terms and the boundary conditions are linear in ``(z, U)``, so
    ``A`` (shape (2(N+1), 2(N+1))) and ``B`` (shape (2(N+1),)) are built by stepping the
    unit vectors through :func:`step_2x2`: the same arithmetic, then one matrix-vector
    product per env step (equal to :func:`step_2x2` to round-off; tests/test_envs.py).
    """
    n = 2 * (plant.N + 1)
    eye = np.eye(n)
    A = np.stack([step_2x2(plant, eye[k].reshape(2, -1), 0.0, dt).ravel() for k in range(n)],
                 axis=1)
    B = step_2x2(plant, np.zeros((2, plant.N + 1)), 1.0, dt).ravel()
    return A, B
