r"""Finite-volume steps of the nonlinear ARZ model on [0, L] (one job: advance the cells by dt).

Conservative variables :math:`(\rho, y = \rho w)`, :math:`w = v + p(\rho)`, flux
:math:`(\rho v, y v)`, the relaxation :math:`w_t = (v_m - w)/\tau` applied by its exact flow
:math:`w \mapsto v_m + (w - v_m) e^{-\delta t/\tau}` (it leaves :math:`\rho` unchanged).
Boundaries by ghost cells: at x = 0 the outgoing speed ``v`` is copied from the first cell and
:math:`\rho = q^*/v` (constant inflow flux); at x = L the outgoing ``w`` is copied from the last
cell and :math:`v = v^* + U` (the speed limit).

Schemes (``ARZ_SCHEMES``; the CFL number is :math:`a_{\max} \delta t / \delta x` with
:math:`a = \max(|v|, |v - \gamma p(\rho)|)`, the larger characteristic speed):

``"rusanov"``
    The Rusanov (local Lax-Friedrichs) flux on the cell averages, forward Euler, the source by
    a Lie splitting: first order, density-positive for CFL <= 1 (``CFLError`` above).

``"muscl"``
    Second order: a limited linear reconstruction, the same Rusanov flux at the faces, Heun's
    SSP-RK2 in time, the source by a Strang splitting (exact flow over dt/2, transport over dt,
    exact flow over dt/2). The boundary conditions above are applied to the reconstructed face
    values of the first and last cells (not the cell averages), so they are second order too;
    those two cells take one-sided slopes (see :func:`mc_half_slopes`), the density slope
    capped at half the cell's density. Should the reconstructed inflow speed not be positive, or
    the outlet ``w`` not exceed ``v* + U``, the end cell's average is used instead.
    ``CFLError`` for CFL > 1/2, the bound under which the properties below are proved; the
    speed is taken over the reconstructed face states of each of the two stages.

    Reconstruction in :math:`\rho` and :math:`w` (reconstructing :math:`(\rho, y)` or
    :math:`(\rho, v)` instead makes new extrema of 1e-8 to 1e-7 at a pure shock, measured in
    ``docs/arz_schemes.md``; this one stays at round-off): half-slopes
    :math:`\delta\rho_i, \delta w_i` by the monotonized-central limiter
    :math:`\tfrac12 \operatorname{minmod}(2\Delta_-, (\Delta_- + \Delta_+)/2, 2\Delta_+)`, so
    each face value lies between the cell average and its neighbour's, and

    .. math::

        \rho_i^\pm = \rho_i \pm \delta\rho_i, \qquad
        y_i^\pm = y_i \pm (w_i \delta\rho_i + \rho_i s_i \delta w_i), \qquad
        s_i = 1 - |\delta\rho_i|/\rho_i,

    i.e. the product rule for :math:`y = \rho w` with the w-slope shrunk by
    :math:`s_i = 1 - O(\delta x)` (second order is kept). Then :math:`(\rho_i^+ + \rho_i^-)/2 =
    \rho_i`, :math:`(y_i^+ + y_i^-)/2 = y_i` and the face values
    :math:`w_i^\pm = w_i \pm (\rho_i s_i/\rho_i^\pm) \delta w_i` lie within
    :math:`w_i \pm |\delta w_i|`. By the decomposition of Perthame and Shu, one Euler stage is
    then the mean of two first-order Rusanov steps of step :math:`2\delta t` on the face
    values; a Rusanov step writes :math:`(\rho, y)_i^{new}` as one non-negative combination of
    :math:`\rho_k (1, w_k)` over its stencil when :math:`2 a \delta t/\delta x \le 1` and
    :math:`a \ge |v|`. So for CFL <= 1/2:

    * the density stays positive;
    * :math:`w` obeys a discrete maximum principle: each new :math:`w_i` is a mean of old face
      values, so within the range of :math:`w` over the nine cells around it, for the cells
      whose stencil avoids the one-sided end cells (the exact relaxation flow only pulls
      :math:`w` towards :math:`v_m`);
    * for a scalar law the step is TVD.

    Speed positivity and :math:`\rho < \rho_m` are not implied for every state (they follow
    from the invariant region of ARZ while :math:`v` keeps its own bounds); the tests check them
    on Riemann problems with shocks, contacts, rarefactions, near-vacuum and near-jam states.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_choice, check_positive
from hyperno.symbolic import ARZ

from ..loop._failures import PositivityLoss
from ._transport import CFLError

ARZ_SCHEMES: tuple[str, ...] = ("rusanov", "muscl")
"""The finite-volume schemes of :func:`arz_fv_step`."""

ARZ_CFL_LIMITS: dict[str, float] = {"rusanov": 1.0, "muscl": 0.5}
"""Largest allowed CFL number :math:`a_{\\max} \\delta t/\\delta x` of each scheme."""

ARZ_SCHEME_ORDERS: dict[str, int] = {"rusanov": 1, "muscl": 2}
"""Formal order of accuracy of each scheme on smooth solutions."""

DEFAULT_ARZ_SCHEME: str = "muscl"
"""The scheme the ARZ scenarios use unless told otherwise: measured on ``paper-arz`` its error
at 100 cells is 1/12 of Rusanov's (``benchmarks/arz_schemes.py``, ``docs/arz_schemes.md``).
It needs CFL <= 1/2: on ``paper-arz`` at 100 cells dt <= 0.13 s, so dt = 0.1 s where Rusanov
ran at 0.2 s."""

Arr = NDArray[np.float64]


class ARZSchemeError(ParameterError):
    """Input an ARZ finite-volume scheme cannot take: an unknown scheme, too few cells."""


def arz_flux(arz: ARZ, rho: Arr, y: Arr) -> tuple[Arr, Arr, Arr]:
    """Physical flux ``(rho v, y v)`` and the largest characteristic speed, each shape (n,)."""
    p = arz.p(rho)
    v = y / rho - p
    speed = np.maximum(np.abs(v), np.abs(v - arz.gamma * p))
    return rho * v, y * v, speed


def boundary_states(arz: ARZ, v_first: float, rho_last: float, w_last: float, U: float
                    ) -> tuple[float, float, float, float]:
    """Ghost states ``(rho_l, y_l, rho_r, y_r)`` from the outgoing quantities at the two ends.

    Parameters
    ----------
    v_first : float
        Speed (m/s) of the interior state next to x = 0 (the outgoing invariant there).
    rho_last, w_last : float
        Density (veh/m) and ``w`` (m/s) of the interior state next to x = L.
    U : float
        Outlet speed offset (m/s).
    """
    rho_l = arz.q_star / v_first
    v_r = arz.v_star + U
    rho_r = arz.rho_of_p(w_last - v_r)
    return rho_l, rho_l * (v_first + arz.p(rho_l)), rho_r, rho_r * w_last


def ghost_cells(arz: ARZ, rho: Arr, y: Arr, v: Arr, U: float) -> tuple[Arr, Arr]:
    """The cells with one ghost cell at each end, shape (N + 2,) each (see the module doc)."""
    rho_l, y_l, rho_r, y_r = boundary_states(arz, v[0], rho[-1], v[-1] + arz.p(rho[-1]), U)
    return np.concatenate([[rho_l], rho, [rho_r]]), np.concatenate([[y_l], y, [y_r]])


def rusanov_flux(arz: ARZ, rho_a: Arr, y_a: Arr, rho_b: Arr, y_b: Arr
                 ) -> tuple[Arr, Arr, float]:
    """Rusanov fluxes between left states ``a`` and right states ``b`` (each (n,)), and the
    largest characteristic speed among those states (m/s)."""
    return _rusanov(rho_a, y_a, arz_flux(arz, rho_a, y_a), rho_b, y_b, arz_flux(arz, rho_b, y_b))


def _rusanov(rho_a: Arr, y_a: Arr, fa: tuple[Arr, Arr, Arr], rho_b: Arr, y_b: Arr,
             fb: tuple[Arr, Arr, Arr]) -> tuple[Arr, Arr, float]:
    amax = np.maximum(fa[2], fb[2])
    F1 = 0.5 * (fa[0] + fb[0]) - 0.5 * amax * (rho_b - rho_a)
    F2 = 0.5 * (fa[1] + fb[1]) - 0.5 * amax * (y_b - y_a)
    return F1, F2, float(amax.max())


def mc_half_slopes(u: Arr) -> Arr:
    r"""Monotonized-central half-slopes of the cells ``u`` along its last axis (n >= 3 cells).

    Inside, :math:`\tfrac12 \operatorname{minmod}(2\Delta_-, (\Delta_- + \Delta_+)/2,
    2\Delta_+)`: zero at a local extremum and never more than either one-sided difference, so
    each face value lies between the cell average and its neighbour's. In the first and last
    cell the missing difference is replaced by the next one inward (the same formula with
    :math:`\Delta_{5/2}` for :math:`\Delta_{1/2}`): a one-sided slope, first-order accurate
    as the face values need, and zero where the two inner differences change sign.
    """
    d = u[..., 1:] - u[..., :-1]
    dm = np.empty_like(u)
    dm[..., 1:] = d
    dm[..., 0] = d[..., 1]
    dp = np.empty_like(u)
    dp[..., :-1] = d
    dp[..., -1] = d[..., -2]
    mag = np.minimum(np.minimum(np.abs(dm), np.abs(dp)), 0.25 * np.abs(dm + dp))
    return 0.5 * (np.sign(dm) + np.sign(dp)) * mag


def muscl_faces(arz: ARZ, q: Arr, U: float) -> Arr:
    """Reconstructed face states of the MUSCL scheme (see the module doc).

    Parameters
    ----------
    q : (2, N) array
        Cell averages ``(rho, y)`` (veh/m, veh/s).
    U : float
        Outlet speed offset (m/s).

    Returns
    -------
    (2, 2, N + 1) array
        ``[0]`` the states ``(rho, y)`` left of the faces x_{1/2}, ..., x_{N+1/2}, ``[1]`` those
        right of them; the first and last faces are the boundaries, with the ghost states of
        :func:`boundary_states` built from the reconstructed values of the end cells.
    """
    rho, y = q
    w = y / rho
    d = mc_half_slopes(np.stack([rho, w]))
    drho = d[0]
    # the first and last cells' one-sided slopes are capped so that their faces keep rho >= rho/2
    for i in (0, -1):
        drho[i] = min(max(drho[i], -0.5 * rho[i]), 0.5 * rho[i])
    d[1] = w * drho + (rho - np.abs(drho)) * d[1]  # the y-slope: rho s dw, s = 1 - |drho|/rho
    faces = np.empty((2, 2, rho.size + 1))
    np.add(q, d, out=faces[0, :, 1:])
    np.subtract(q, d, out=faces[1, :, :-1])
    (rho_p, y_p), (rho_m, y_m) = faces[0, :, -1], faces[1, :, 0]
    v_in = float(y_m / rho_m - arz.p(rho_m))
    w_out = float(y_p / rho_p)
    faces[0, 0, 0], faces[0, 1, 0], faces[1, 0, -1], faces[1, 1, -1] = boundary_states(
        arz, v_in if v_in > 0 else float(w[0] - arz.p(rho[0])), float(rho_p),
        w_out if w_out > arz.v_star + U else float(w[-1]), U)
    return faces


def _cfl_check(scheme: str, speed: float, dt: float, dx: float, t: float) -> None:
    if not np.isfinite(speed):  # e.g. an outlet speed that needs a ghost density <= 0
        raise PositivityLoss(f"density lost positivity at t = {t:.4g} s: a cell or ghost-cell "
                           f"state is not physical (characteristic speed {speed}).")
    limit = ARZ_CFL_LIMITS[scheme]
    cfl = speed * dt / dx
    if not cfl <= limit:
        raise CFLError(f"CFL = {cfl:.3g} > {limit:g} for the ARZ finite-volume scheme "
                       f"{scheme!r} at t = {t:.4g} s; use dt <= {limit * dx / speed:.3g} s.")


def _relax(arz: ARZ, rho: Arr, y: Arr, dt: float) -> Arr:
    """``y`` after the exact relaxation flow over ``dt`` (rho is unchanged)."""
    return rho * (arz.v_max + (y / rho - arz.v_max) * np.exp(-dt / arz.tau))


def _muscl_transport(arz: ARZ, q: Arr, U: float, dt: float, dx: float, t: float) -> Arr:
    """Heun's SSP-RK2 over dt of the reconstructed Rusanov fluxes (no source); q is (2, N)."""
    def euler(qs: Arr) -> Arr:
        faces = muscl_faces(arz, qs, U)
        f1, f2, a = arz_flux(arz, faces[:, 0], faces[:, 1])
        F1, F2, speed = _rusanov(faces[0, 0], faces[0, 1], (f1[0], f2[0], a[0]),
                                 faces[1, 0], faces[1, 1], (f1[1], f2[1], a[1]))
        _cfl_check("muscl", speed, dt, dx, t)
        F = np.stack([F1, F2])
        return qs - dt / dx * (F[:, 1:] - F[:, :-1])

    q1 = euler(q)
    if np.any(q1[0] <= 0) or not np.all(np.isfinite(q1[0])):
        raise PositivityLoss(f"density lost positivity at t = {t + dt:.4g} s (first stage).")
    return 0.5 * (q + euler(q1))


def arz_fv_step(arz: ARZ, rho: Arr, y: Arr, v: Arr, U: float, dt: float, dx: float, *,
                scheme: str = "rusanov", t: float = 0.0) -> tuple[Arr, Arr, Arr]:
    """One step of the ARZ finite volumes with the outlet speed offset ``U`` held.

    Parameters
    ----------
    arz : ARZ
    rho, y, v : (N,) arrays
        Cell averages of density (veh/m), ``y = rho (v + p(rho))`` and speed (m/s). ``v``
        must be ``y / rho - p(rho)`` (as returned by the previous step); ``"muscl"``
        recomputes it from ``rho`` and ``y``.
    U : float
        Outlet speed offset (m/s): the outlet speed is ``v* + U``.
    dt, dx : float
        Time step (s) and cell width (m).
    scheme : str
        One of ``ARZ_SCHEMES`` (see the module doc); CFL limits in ``ARZ_CFL_LIMITS``.
    t : float
        Time at the start of the step (s), for messages only.

    Returns
    -------
    rho, y, v : (N,) arrays at ``t + dt``.

    Raises
    ------
    ARZSchemeError
        If ``scheme`` is not one of ``ARZ_SCHEMES``, ``dt`` or ``dx`` is not a positive number,
        or ``"muscl"`` gets fewer than 3 cells.
    CFLError
        If the step violates the scheme's CFL condition.
    PositivityLoss
        If the density loses positivity (a :class:`~._failures.SimulationError`).
    """
    check_choice("scheme", scheme, ARZ_SCHEMES, error=ARZSchemeError)
    if not (dt > 0 and dx > 0 and np.isfinite(dt) and np.isfinite(dx)):  # cheap: every step
        check_positive("dt", dt, error=ARZSchemeError)
        check_positive("dx", dx, error=ARZSchemeError)
    if scheme == "muscl":
        if rho.size < 3:
            raise ARZSchemeError(name="number of cells", value=rho.size,
                                 allowed="at least 3 cells for scheme 'muscl'")
        y = _relax(arz, rho, y, 0.5 * dt)
        rho, y = _muscl_transport(arz, np.stack([rho, y]), U, dt, dx, t)
        if np.any(rho <= 0) or not np.all(np.isfinite(rho)):
            raise PositivityLoss(f"density lost positivity at t = {t + dt:.4g} s.")
        y = _relax(arz, rho, y, 0.5 * dt)
        return rho, y, y / rho - arz.p(rho)
    R, Y = ghost_cells(arz, rho, y, v, U)
    f1, f2, a = arz_flux(arz, R, Y)  # once per cell, shared by its two faces
    F1, F2, speed = _rusanov(R[:-1], Y[:-1], (f1[:-1], f2[:-1], a[:-1]),
                             R[1:], Y[1:], (f1[1:], f2[1:], a[1:]))
    _cfl_check("rusanov", speed, dt, dx, t)
    rho = rho - dt / dx * (F1[1:] - F1[:-1])
    y = y - dt / dx * (F2[1:] - F2[:-1])
    if np.any(rho <= 0) or not np.all(np.isfinite(rho)):
        raise PositivityLoss(f"density lost positivity at t = {t + dt:.4g} s.")
    w = arz.v_max + (y / rho - arz.v_max) * np.exp(-dt / arz.tau)
    return rho, rho * w, w - arz.p(rho)
