r"""Nonlinear ARZ on [0, L] in closed loop: :func:`simulate_arz` and :func:`arz_adaptation`.

The plant is :class:`~._arz_plant.ARZPlant` (finite volumes of
:func:`~._arz_schemes.arz_fv_step`, the measurement map to :math:`(u_1, m_1)` on the nodes of
the unit interval); the loop is :func:`~._driver.run_loop`.
"""

from __future__ import annotations

import numpy as np

from hyperno._validation import ParameterError
from hyperno.symbolic import ARZ, Coefficient

from ..plants._arz_plant import ARZPlant
from ..plants._arz_plant import ARZResult as ARZResult
from ..plants._arz_plant import relative_deviation as relative_deviation
from ..plants._transport import SCHEMES
from ._driver import run_loop
from ._identifier import AdaptationOptions
from ._loop_api import Controller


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
                 timings: dict | None = None, fv_scheme: str = "rusanov") -> ARZResult:
    """Simulate the nonlinear ARZ model under a boundary controller.

    Parameters
    ----------
    arz : ARZ
        The true model (its ``tau`` is unknown to an adaptive controller).
    controller : Controller
        Backstepping uses the true kernels; AdaptiveBackstepping should estimate only ``c``
        (see :func:`arz_adaptation`).
    T, dt : float
        Horizon and time step (s); ``T`` must be a whole number of steps, ``dt`` must satisfy
        the CFL condition of the finite volumes and of the identifier.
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
        If given, seconds spent are accumulated under "plant" (finite volumes), "identifier"
        (its transport), "update" (the exact local flow of identifier errors and estimates),
        "kernel", "control" and "total".
    fv_scheme : str
        The finite-volume scheme, one of ``ARZ_SCHEMES``. The default stays ``"rusanov"``
        (this function's scheme before MUSCL existed, with CFL limit 1); the ``paper-arz``
        scenario, the ARZ dataset and ``ARZ-v0`` run ``DEFAULT_ARZ_SCHEME = "muscl"`` (second
        order, CFL limit 1/2, so half the time step: ``docs/arz_schemes.md``).

    Returns
    -------
    ARZResult
    """
    plant = ARZPlant(arz=arz, N=N, scheme=fv_scheme)
    if identifier_scheme not in SCHEMES:
        raise ParameterError(f"identifier_scheme must be one of {tuple(SCHEMES)}; got "
                             f"{identifier_scheme!r}.", name="identifier_scheme",
                             value=identifier_scheme,
                             allowed="one of " + ", ".join(map(repr, SCHEMES)))
    return run_loop(plant, controller, plant.reset(rho0, v0), T=T, dt=dt,
                    record_every=record_every, blowup=blowup,
                    scheme=SCHEMES[identifier_scheme], timings=timings)
