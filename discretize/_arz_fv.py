r"""Nonlinear ARZ on [0, L]: a conservative finite-volume scheme and its closed loop.

The finite-volume step itself is :func:`hyperno.discretize._arz_schemes.arz_fv_step`.

The controller measures (rho, v) in every cell, maps them to :math:`(u_1, m_1)` (ERRATA item 3),
interpolates to the nodes of the unit interval and acts through ``U``.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import ARZ, Coefficient, sample_coefficient

from ._arz_plant import ARZResult, cells_to_nodes, relative_deviation
from ._arz_schemes import arz_fv_step
from ._closed_loop import (
    AdaptiveBackstepping,
    Backstepping,
    Controller,
    OpenLoop,
    Recorder,
    SimulationBlowUp,
    check_blowup,
    check_controller,
    check_run,
    resolve_provider,
)
from ._identifier import AdaptationOptions, ClipCount, PassiveIdentifier
from ._transport import explicit_step, trapezoid


def arz_adaptation(arz: ARZ, tau_guess: float, **kw: object) -> AdaptationOptions:
    """Options that estimate only :math:`c(x)` (eq. lawc), starting from the kernel of a guessed
    relaxation time; ``r = r0`` is known. Extra keywords go to :class:`AdaptationOptions`."""
    L = arz.length
    c_guess = arz.c(L * np.linspace(0, 1, 201), tau_guess)
    bound = 2.0 * max(np.abs(c_guess).max(), abs(arz.c(np.zeros(1))[0]))
    opts: dict = dict(adapt=(False, False, True, False, False), r_hat0=arz.r0,
                      r_bound=abs(arz.r0) + 1.0, c_bounds=(1.0, 1.0, bound, 1.0),
                      c_hat0=(0.0, 0.0, c_guess, 0.0), gains=(1.0, 1.0, 1e-3, 1.0, 1.0))
    opts.update(kw)
    return AdaptationOptions(**opts)


def simulate_arz(arz: ARZ, controller: Controller, *, T: float, dt: float, N: int,
                 rho0: Coefficient, v0: Coefficient, record_every: int = 1,
                 identifier_scheme: str = "upwind1", blowup: float = 1e3,
                 timings: dict | None = None) -> ARZResult:
    """Simulate the nonlinear ARZ model under a boundary controller.

    Parameters
    ----------
    arz : ARZ
        The true model (its ``tau`` is unknown to an adaptive controller).
    controller : OpenLoop, Backstepping or AdaptiveBackstepping
        Backstepping uses the true kernels; AdaptiveBackstepping should estimate only ``c``
        (see :func:`arz_adaptation`).
    T, dt : float
        Horizon and time step (s); ``dt`` must satisfy the CFL condition of the scheme.
    N : int
        Number of cells; the controller works on the ``N + 1`` cell faces.
    rho0, v0 : Coefficient
        Initial density (veh/m) and speed (m/s) as functions of ``x / L`` in [0, 1].
    record_every : int
    identifier_scheme : {"upwind1", "upwind2"}
        Scheme of the identifier on the nodes (forward Euler / RK4 with the measurement held).
    blowup : float
        Stop with :class:`SimulationBlowUp` when the relative deviation from equilibrium
        (:func:`relative_deviation`) exceeds ``blowup`` times (1 + its value at t = 0), the
        same rule as :func:`simulate`.
    timings : dict, optional
        If given, seconds spent are accumulated under "plant" (finite volumes and the
        measurement), "identifier" (its transport), "update" (the exact local flow of
        identifier errors and estimates), "kernel", "control" and "total".

    Returns
    -------
    ARZResult
    """
    clock = time.perf_counter
    t_start = clock()
    tm: dict = timings if timings is not None else {}

    def add(key: str, t0: float) -> None:
        tm[key] = tm.get(key, 0.0) + clock() - t0

    N, sch, n_steps, _ = check_run(N, identifier_scheme, T, dt, record_every, 0.0)
    check_controller(controller)
    if not isinstance(arz, ARZ):
        raise TypeError(f"arz must be an ARZ; got {type(arz).__name__}.")
    L = arz.length
    dxc = L / N
    xc = (np.arange(N) + 0.5) * dxc
    xn = np.arange(N + 1) / N  # nodes of the unit interval
    plant = arz.to_plant2x2()
    c_true = plant.sample(xn)
    rho = sample_coefficient("rho0", rho0, xc / L).copy()
    v = sample_coefficient("v0", v0, xc / L).copy()
    if np.any(rho <= 0) or np.any(rho >= arz.rho_max):
        raise ValueError(f"rho0 must lie in (0, rho_max = {arz.rho_max:g} veh/m) everywhere.")
    if np.any(v <= 0):
        raise ValueError("v0 must be > 0 everywhere (the inflow density is q*/v(0)).")
    y = rho * (v + arz.p(rho))

    def measure() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(u1, m1) of the current cells, on the unit-interval nodes."""
        u1c, m1c = arz.to_characteristic(rho, v, xc)
        return cells_to_nodes(u1c), cells_to_nodes(m1c)

    adaptive = isinstance(controller, AdaptiveBackstepping)
    provider = resolve_provider(controller, plant.lam, plant.mu, N)
    ident = (PassiveIdentifier(plant.lam, plant.mu, xn, sch, controller.options)
             if adaptive else None)
    ist = ident.initial_state(*measure()) if ident else None
    if ident is not None:
        ident.check_step(dt)
    clips = ClipCount()
    loop_kind = "open" if isinstance(controller, OpenLoop) else "closed"
    dev0 = float(relative_deviation(arz, rho, v))
    gain = provider.gains(c_true, plant.r) if isinstance(controller, Backstepping) else None
    rec = Recorder(adaptive)
    rec_rho, rec_v = [], []

    for n in range(n_steps + 1):
        t = n * dt
        t0 = clock()
        u1, m1 = measure()
        add("plant", t0)
        if ident is not None and n % controller.kernel_every == 0:
            t0 = clock()
            gain = provider.gains(ist["ch"], ist["rh"])
            add("kernel", t0)
        t0 = clock()
        if gain is None:
            U = 0.0
        elif ident is not None:
            U = trapezoid(gain[0] * ist["uh"] + gain[1] * ist["mh"], 1.0 / N)
        else:
            U = trapezoid(gain[0] * u1 + gain[1] * m1, 1.0 / N)
        add("control", t0)
        if ident is not None:
            ident.apply_bc(ist, u1, m1, U)
        if n % record_every == 0 or n == n_steps:
            V1 = ident.lyapunov(ist, u1, m1, c_true, plant.r) if ident else None
            rec.add(t, u1, m1, U, gain, ist, V1)
            rec_rho.append(rho.copy())
            rec_v.append(v.copy())
        if n == n_steps:
            break
        t0 = clock()
        rho, y, v = arz_fv_step(arz, rho, y, v, U, dt, dxc, t=t)
        add("plant", t0)
        if ident is not None:
            # the measurement is held over the step (first order in dt), so a Lie splitting:
            # the explicit step (transport, r-hat law), then the exact local flow over dt
            t0 = clock()
            r_start, tau_start = ist["rh"], ident.r_tau(ist, u1, m1)
            ist = explicit_step(
                ist, lambda s, u_=u1, m_=m1: ident.transport_rates(s, u_, m_),
                lambda s, a_, d: {**{k: s[k] + a_ * d[k] for k in d}, "ch": s["ch"]},
                dt, sch.stages, lambda s, u_=u1, m_=m1, U_=U: ident.apply_bc(s, u_, m_, U_))
            add("identifier", t0)
            t0 = clock()
            clips += ident.clip_r(ist, r_start, tau_start)
            clips += ident.local_flow(ist, u1, m1, dt)
            add("update", t0)
        dev = float(relative_deviation(arz, rho, v))
        try:
            check_blowup(dev, dev0, blowup, t + dt, loop=loop_kind,
                         quantity="relative deviation from (rho*, v*)")
        except SimulationBlowUp as exc:
            loop = rec.result(xn, controller.name, f"arz-rusanov/{identifier_scheme}",
                              clips if ident else None)
            exc.result = ARZResult(t=loop.t, x=xc, rho=np.array(rec_rho), v=np.array(rec_v),
                                   loop=loop)
            raise
    loop = rec.result(xn, controller.name, f"arz-rusanov/{identifier_scheme}",
                      clips if ident else None)
    add("total", t_start)
    return ARZResult(t=loop.t, x=xc, rho=np.array(rec_rho), v=np.array(rec_v), loop=loop)
