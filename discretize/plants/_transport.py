"""Schemes for the 2x2 transport system on the node grid ``x_i = i/N``, and time steppers.

A scheme declares its ``order`` and ``cfl_limit`` and provides the upwind derivative of a field
moving right (inflow at x = 0) and of one moving left (inflow at x = 1). Boundary nodes are
algebraic (set by boundary conditions), so the derivatives there are returned as zero.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_positive


class CFLError(ParameterError):
    """The time step violates the scheme's CFL condition."""


@dataclass(frozen=True)
class TransportScheme:
    """A method-of-lines scheme: spatial order, stable CFL number and Runge-Kutta stages.

    Attributes
    ----------
    name : str
    order : int
        Spatial order of accuracy of the upwind differences.
    cfl_limit : float
        Largest stable ``max(lam, mu) * dt / dx``.
    stages : int
        1 = forward Euler, 4 = classical RK4.
    """

    name: str
    order: int
    cfl_limit: float
    stages: int

    def d_right(self, v: NDArray[np.float64], dx: float) -> NDArray[np.float64]:
        """Upwind :math:`v_x` for a field moving right; zero at node 0.

        A float vector of up to ``DENSE_MAX`` nodes is differentiated by one product with the
        operator's matrix (the same stencil; one numpy call instead of eight), anything else
        (longer vectors, CasADi object arrays) by slices.
        """
        if v.dtype == np.float64 and v.ndim == 1 and v.size <= DENSE_MAX:
            return _matrix(self, True, v.size, dx) @ v
        return self._d_right(v, dx)

    def _d_right(self, v: NDArray[np.float64], dx: float) -> NDArray[np.float64]:
        out = np.zeros_like(v)
        if self.order == 1:
            out[1:] = (v[1:] - v[:-1]) / dx
        else:
            out[1] = (v[1] - v[0]) / dx
            out[2:] = (3 * v[2:] - 4 * v[1:-1] + v[:-2]) / (2 * dx)
        return out

    def d_left(self, v: NDArray[np.float64], dx: float) -> NDArray[np.float64]:
        """Upwind :math:`v_x` for a field moving left; zero at the last node (see
        :meth:`d_right` for the evaluation)."""
        if v.dtype == np.float64 and v.ndim == 1 and v.size <= DENSE_MAX:
            return _matrix(self, False, v.size, dx) @ v
        return self._d_left(v, dx)

    def _d_left(self, v: NDArray[np.float64], dx: float) -> NDArray[np.float64]:
        out = np.zeros_like(v)
        if self.order == 1:
            out[:-1] = (v[1:] - v[:-1]) / dx
        else:
            out[-2] = (v[-1] - v[-2]) / dx
            out[:-2] = (-3 * v[:-2] + 4 * v[1:-1] - v[2:]) / (2 * dx)
        return out

    def check_cfl(self, speed: float, dt: float, dx: float) -> float:
        """Return the CFL number, or raise :class:`CFLError` with the largest stable ``dt``
        (a :class:`ParameterError` if ``dt`` is not a finite number > 0)."""
        check_positive("dt", dt)
        cfl = speed * dt / dx
        if cfl > self.cfl_limit:
            raise CFLError(
                f"CFL = {cfl:.3g} > {self.cfl_limit:g} for the {self.name} scheme "
                f"(max speed {speed:g}, dx = {dx:.3g}); use dt <= "
                f"{self.cfl_limit * dx / speed:.3g} or a coarser grid."
            )
        return cfl


DENSE_MAX = 200
"""Longest float vector that :meth:`TransportScheme.d_right` / ``d_left`` differentiate by a
dense matrix product (measured break-even against slices: a few hundred nodes)."""


@functools.lru_cache(maxsize=64)
def _matrix(scheme: TransportScheme, right: bool, n: int, dx: float) -> NDArray[np.float64]:
    """The (n, n) matrix of the scheme's upwind difference, built column by column from the
    sliced stencil (so both evaluations are the same operator)."""
    eye = np.eye(n)
    f = scheme._d_right if right else scheme._d_left
    out = np.stack([f(eye[j], dx) for j in range(n)], axis=1)
    out.setflags(write=False)
    return out


SCHEMES: dict[str, TransportScheme] = {
    # The paper's "first order finite difference scheme": upwind differences, forward Euler.
    "upwind1": TransportScheme("upwind1", order=1, cfl_limit=1.0, stages=1),
    # Second-order upwind differences with RK4; stable for CFL below ~0.69 (the RK4 region
    # against the symbol (3 - 4 e^{-i t} + e^{-2 i t})/2), kept at 0.6.
    "upwind2": TransportScheme("upwind2", order=2, cfl_limit=0.6, stages=4),
}


def get_scheme(name: str) -> TransportScheme:
    """The scheme called ``name``; raises a :class:`ParameterError` listing the choices."""
    if name not in SCHEMES:
        raise ParameterError(f"scheme must be one of {tuple(SCHEMES)}; got {name!r}.",
                             name="scheme", value=name, allowed=f"one of {tuple(SCHEMES)}")
    return SCHEMES[name]


def trapezoid(f: NDArray[np.float64], dx: float) -> float:
    """Trapezoidal integral over the grid (last axis)."""
    return float(dx * (f.sum(axis=-1) - 0.5 * (f[..., 0] + f[..., -1])))


def explicit_step(state: Any, rhs: Callable[[Any], Any], axpy: Callable[[Any, float, Any], Any],
                  dt: float, stages: int, stage_bc: Callable[[Any], None] | None = None) -> Any:
    """One forward-Euler (``stages == 1``) or classical RK4 (``stages == 4``) step.

    ``rhs(state)`` gives the time derivative, ``axpy(state, a, d)`` returns ``state + a d`` (a new
    object), and ``stage_bc(s)`` sets the boundary values of an intermediate RK4 stage in place.
    """
    if stages == 1:
        return axpy(state, dt, rhs(state))
    ks = [rhs(state)]
    for a in (0.5, 0.5, 1.0):
        s = axpy(state, a * dt, ks[-1])
        if stage_bc is not None:
            stage_bc(s)
        ks.append(rhs(s))
    for k, w in zip(ks, (1, 2, 2, 1), strict=True):
        state = axpy(state, w * dt / 6, k)
    return state
