r"""Finite-volume steps of the nonlinear ARZ model on [0, L] (one job: advance the cells by dt).

Conservative variables :math:`(\rho, y = \rho w)`, :math:`w = v + p(\rho)`, flux
:math:`(\rho v, y v)`, the relaxation :math:`w_t = (v_m - w)/\tau` applied by its exact flow
(Lie splitting). Boundaries by ghost cells: at x = 0 the outgoing speed ``v`` is copied from the
first cell and :math:`\rho = q^*/v` (constant inflow flux); at x = L the outgoing ``w`` is copied
from the last cell and :math:`v = v^* + U` (the speed limit).

Schemes (``ARZ_SCHEMES``):

``"rusanov"``
    The Rusanov (local Lax-Friedrichs) flux with forward Euler: first order, density-positive
    for CFL <= 1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError
from hyperno.symbolic import ARZ

from ._transport import CFLError

ARZ_SCHEMES: tuple[str, ...] = ("rusanov",)
"""The finite-volume schemes of :func:`arz_fv_step`."""


def arz_flux(arz: ARZ, rho: NDArray[np.float64], y: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Physical flux ``(rho v, y v)`` and the largest characteristic speed, each shape (n,)."""
    v = y / rho - arz.p(rho)
    speed = np.maximum(np.abs(v), np.abs(v - arz.gamma * arz.p(rho)))
    return rho * v, y * v, speed


def ghost_cells(arz: ARZ, rho: NDArray[np.float64], y: NDArray[np.float64],
                v: NDArray[np.float64], U: float
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The cells with one ghost cell at each end, shape (N + 2,) each (see the module doc)."""
    v_l = v[0]
    rho_l = arz.q_star / v_l
    w_r = v[-1] + arz.p(rho[-1])
    v_r = arz.v_star + U
    rho_r = arz.rho_of_p(w_r - v_r)
    R = np.concatenate([[rho_l], rho, [rho_r]])
    Y = np.concatenate([[rho_l * (v_l + arz.p(rho_l))], y, [rho_r * w_r]])
    return R, Y


def arz_fv_step(arz: ARZ, rho: NDArray[np.float64], y: NDArray[np.float64],
                v: NDArray[np.float64], U: float, dt: float, dx: float, *,
                scheme: str = "rusanov", t: float = 0.0
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One step of the ARZ finite volumes with the outlet speed offset ``U`` held.

    Parameters
    ----------
    arz : ARZ
    rho, y, v : (N,) arrays
        Cell averages of density (veh/m), ``y = rho (v + p(rho))`` and speed (m/s).
    U : float
        Outlet speed offset (m/s): the outlet speed is ``v* + U``.
    dt, dx : float
        Time step (s) and cell width (m).
    scheme : str
        One of ``ARZ_SCHEMES``.
    t : float
        Time at the start of the step (s), for messages only.

    Returns
    -------
    rho, y, v : (N,) arrays at ``t + dt``.

    Raises
    ------
    CFLError
        If the step violates the scheme's CFL condition.
    RuntimeError
        If the density loses positivity.
    """
    if scheme != "rusanov":
        raise ParameterError(f"scheme = {scheme!r} is not an ARZ scheme; allowed: one of "
                         + ", ".join(repr(s) for s in ARZ_SCHEMES) + ".")
    R, Y = ghost_cells(arz, rho, y, v, U)
    f1, f2, a = arz_flux(arz, R, Y)
    amax = np.maximum(a[:-1], a[1:])
    cfl = float(amax.max()) * dt / dx
    if cfl > 1.0:
        raise CFLError(f"CFL = {cfl:.3g} > 1 for the ARZ finite-volume scheme at t = {t:.4g}"
                       f" s; use dt <= {dx / float(amax.max()):.3g} s.")
    F1 = 0.5 * (f1[:-1] + f1[1:]) - 0.5 * amax * (R[1:] - R[:-1])
    F2 = 0.5 * (f2[:-1] + f2[1:]) - 0.5 * amax * (Y[1:] - Y[:-1])
    rho = rho - dt / dx * (F1[1:] - F1[:-1])
    y = y - dt / dx * (F2[1:] - F2[:-1])
    if np.any(rho <= 0) or not np.all(np.isfinite(rho)):
        raise RuntimeError(f"density lost positivity at t = {t + dt:.4g} s.")
    w = arz.v_max + (y / rho - arz.v_max) * np.exp(-dt / arz.tau)
    return rho, rho * w, w - arz.p(rho)
