r"""The 2x2 plant in closed loop: passive identifier, projection update laws, backstepping.

Plant (paper eq. 3) on :math:`x \in [0, 1]`:

.. math::

    u_t + \lambda u_x = c_1 u + c_2 m, \quad m_t - \mu m_x = c_3 u + c_4 m, \quad
    u(0) = r m(0), \quad m(1) = U.

Passive identifier with the corrected boundary condition (ERRATA item 2):

.. math::

    \hat u_t = -\lambda \hat u_x + \hat c_1 u + \hat c_2 m + \rho_I e_1 \|\varpi\|^2, \quad
    \hat m_t = \mu \hat m_x + \hat c_3 u + \hat c_4 m + \rho_I e_2 \|\varpi\|^2,

    \hat u(0) = \frac{\hat r m(0) + u(0) m(0)^2}{1 + m(0)^2}, \quad \hat m(1) = U,

with :math:`e_1 = u - \hat u`, :math:`e_2 = m - \hat m`, :math:`\|\varpi\|^2 = \int_0^1 u^2 + m^2`
(the squared norm, ERRATA item 6), and the projection laws (paper eq. lawc12) with Lyapunov weight
:math:`e^{\mp \gamma_w x}`. The adaptive law is
:math:`U = \int_0^1 \breve K^u(1, \xi) \hat u + \breve K^m(1, \xi) \hat m \, d\xi` with the kernels
recomputed from the current estimates by a :class:`KernelProvider`.
"""

from __future__ import annotations

from hyperno._validation import check_choice
from hyperno.symbolic import Coefficient, Plant2x2

from .compiled._compiled_loop import simulate_compiled
from .loop._adaptive import AdaptiveBackstepping as AdaptiveBackstepping
from .loop._controllers import Backstepping as Backstepping
from .loop._controllers import ExactKernels as ExactKernels
from .loop._controllers import KernelProvider as KernelProvider
from .loop._controllers import OpenLoop as OpenLoop
from .loop._driver import run_loop
from .loop._failures import SimulationBlowUp as SimulationBlowUp
from .loop._loop_api import Controller
from .loop._results import SimulationResult as SimulationResult
from .plants._plant_2x2 import Linear2x2Plant

LOOP_BACKENDS: tuple[str, ...] = ("numpy", "compiled")
"""The backends of :func:`simulate`: the Python driver, or the whole step in generated C."""


def simulate(plant: Plant2x2, controller: Controller, *, T: float, dt: float, N: int,
             u0: Coefficient, m0: Coefficient, scheme: str = "upwind2",
             record_every: int = 1, delay: float = 0.0, blowup: float = 1e6,
             timings: dict | None = None, backend: str = "numpy") -> SimulationResult:
    """Simulate the 2x2 plant in closed loop (:class:`~._plant_2x2.Linear2x2Plant` under
    :func:`~._driver.run_loop`, or the same loop as generated C).

    Parameters
    ----------
    plant : Plant2x2
        The true plant (its parameters are unknown to an adaptive controller).
    controller : Controller
        :class:`OpenLoop`, :class:`Backstepping`, :class:`AdaptiveBackstepping`,
        :class:`~._controllers.HeldPolicy` or any subclass of
        :class:`~._loop_api.Controller`.
    T, dt : float
        Horizon and time step (s); ``T`` must be a whole number of steps.
    N : int
        Grid intervals, ``dx = 1/N``; the kernels use the same grid.
    u0, m0 : Coefficient
        Initial states on [0, 1] (callables, constants or samples).
    scheme : {"upwind2", "upwind1"}
        Second-order upwind with RK4, or the paper's first-order upwind with forward Euler.
    record_every : int
        Record every this many steps.
    delay : float
        Actuation delay (s), a multiple of ``dt``: the plant receives ``U(t - delay)``.
    blowup : float
        Stop with :class:`SimulationBlowUp` when the state norm (as in
        :meth:`SimulationResult.norm`) exceeds ``blowup`` times (1 + its value at t = 0).
    timings : dict, optional
        If given, seconds spent are accumulated under "plant", "identifier" (transport of the
        identifier), "update" (the exact local flow of identifier errors and estimates, see
        :mod:`._identifier`), "kernel", "control" and "total" (numpy backend), or "build",
        "compiled", "kernel" and "total" (compiled backend).
    backend : {"numpy", "compiled"}
        One of :data:`LOOP_BACKENDS`. ``"numpy"``: the Python driver
        :func:`~._driver.run_loop`, for every controller and any ``delay``. ``"compiled"``:
        :func:`~._compiled_loop.simulate_compiled`, the whole step (plant, identifier, update
        laws with projection and, for :class:`ExactKernels` on the run's grid, the kernel
        scheme, and for a provider offering ``gain_network()``, its network) as generated C,
        many steps per call (compiled once per ``lam, mu, N, scheme`` and cached on disk; a
        few seconds the first time). It runs exactly
        :class:`OpenLoop`, :class:`Backstepping` and :class:`AdaptiveBackstepping` (another
        kernel provider is called from Python at each kernel update) with ``delay = 0``; any
        other controller (e.g. :class:`~._controllers.HeldPolicy`, a subclass) or a delay
        raises :class:`~._compiled_loop.CompiledLoopError` before any work. Both backends
        return the same samples and blow-ups, agreeing to 1e-10
        (``tests/test_compiled_loop.py``; measured <= 6e-13). The projection's clip counts
        (``result.clips``) are event counts decided by round-off where an estimate sits on its
        bound, so on long runs they can differ by a few events (e.g. 23 against 26 crossings
        at N = 20, T = 5 s); the samples still agree.

    Returns
    -------
    SimulationResult

    Notes
    -----
    An adaptive step is a Strang splitting (see :mod:`._adaptive`): the exact local flow of
    the identifier errors and estimates over ``dt/2`` (measurement held), an explicit step
    (forward Euler or RK4) of the plant, the identifier transport and the :math:`\\hat r` law,
    and the local flow over ``dt/2`` again; the two half flows between consecutive explicit
    steps use the same measurement and are taken as one flow over ``dt``. The kernels and ``U``
    of a step are computed from the estimates the explicit step uses. Its stability limit is
    the transport CFL condition and :meth:`PassiveIdentifier.check_step`; the stiff identifier
    damping and update laws set none. Measured self-convergence:
    ``benchmarks/adaptive_convergence.py``.
    """
    check_choice("backend", backend, LOOP_BACKENDS)
    if backend == "compiled":
        return simulate_compiled(plant, controller, T=T, dt=dt, N=N, u0=u0, m0=m0,
                                 scheme=scheme, record_every=record_every, delay=delay,
                                 blowup=blowup, timings=timings)
    p = Linear2x2Plant(model=plant, N=N, scheme=scheme)
    return run_loop(p, controller, p.reset(u0, m0), T=T, dt=dt, record_every=record_every,
                    delay=delay, blowup=blowup, timings=timings)
