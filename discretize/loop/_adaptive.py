r"""The adaptive backstepping controller: passive identifier, projection update laws and kernels
recomputed from the estimates (paper eq. U_exact).

.. math::

    U = \int_0^1 \breve K^u(1, \xi) \hat u + \breve K^m(1, \xi) \hat m \, d\xi,

with the kernels :math:`\breve K` from the current estimates :math:`\hat c, \hat r` by any
:class:`~._controllers.KernelProvider`, every ``kernel_every`` samples. The identifier and the
update laws (:class:`~._identifier.PassiveIdentifier`) live inside the controller.

What it reads. The controller knows the transport speeds ``lam, mu`` of the design model and
nothing else of the plant: full-state measurement :math:`u, m` (the passive identifier's
assumption) and, on a stage-coupled plant, the plant's time derivative :math:`u_t, m_t` at each
Runge-Kutta stage and sample, from which it recovers the reaction term with its **own**
difference operator :math:`D` of the scheme: :math:`f_u = u_t + \lambda D^+ u`,
:math:`f_m = m_t - \mu D^- m` (for the method-of-lines plant this is :math:`c_1 u + c_2 m`,
:math:`c_3 u + c_4 m` up to round-off; the true parameters are never read).

Time stepping, two mechanisms chosen by the plant:

* **Stage-coupled plant** (the 2x2 method of lines): a Strang splitting of the identifier
  (see :mod:`._identifier`). The exact local flow of errors and estimates over ``dt/2`` with
  the measurement held, an explicit step of the transport of :math:`\hat u, \hat m` plus
  :math:`f` and the :math:`\hat r` law **integrated with the plant's stages**
  (:meth:`~._plant_2x2.Linear2x2Plant.step_with`; the transport with :math:`f` substituted,
  :math:`\hat u_t = u_t + \lambda D^+(u - \hat u)`, :math:`\hat m_t = m_t + \mu D^-(\hat m - m)`),
  and the local flow over ``dt/2`` again, with ``f`` measured at the new time; the two half
  flows between consecutive steps are taken as one flow over ``dt``. Without actuation delay
  ``U`` is recomputed from the identifier state at every stage.
* **Sampled plant** (the ARZ finite volumes, measured at sample times only): with the
  measurement held over the step, an explicit step (forward Euler or RK4) of the identifier's
  transport and :math:`\hat r` law, then its exact local flow over ``dt`` (a Lie splitting,
  :math:`f = 0`: the identifier's own equations).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from time import perf_counter as _clock
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import check_int

from ..plants._transport import explicit_step
from ._controllers import KernelProvider, checked_gains, feedback, resolve_provider
from ._identifier import AdaptationOptions, ClipCount, PassiveIdentifier
from ._loop_api import Controller, ControllerRecord, LoopContext, Measurement


def _copy_state(s: dict) -> dict:
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in s.items()}


def _axpy(s: dict, a: float, d: dict) -> dict:
    """``s + a d`` for the identifier state; the estimates ``ch`` are constant in the explicit
    part."""
    return {"uh": s["uh"] + a * d["uh"], "mh": s["mh"] + a * d["mh"], "rh": s["rh"] + a * d["rh"],
            "ch": s["ch"]}


@dataclass(eq=False)
class AdaptiveBackstepping(Controller):
    """Adaptive backstepping (paper eq. U_exact): kernels from the estimates at every step.

    Parameters
    ----------
    provider : KernelProvider, optional
        Gains from estimates; default the exact compiled solver on the grid.
    options : AdaptationOptions
        Gains, bounds and initial estimates of the identifier and the update laws.
    kernel_every : int
        Recompute the kernels every this many samples (>= 1).
    name : str

    Attributes
    ----------
    clips : ClipCount
        How often the projection's clip acted in the last run.
    """

    provider: KernelProvider | None = None
    options: AdaptationOptions = field(default_factory=AdaptationOptions)
    kernel_every: int = 1
    """Recompute the kernels every this many time steps."""
    name: str = "adaptive"
    dynamic: ClassVar[bool] = True
    clips: ClipCount = field(default_factory=ClipCount, init=False, repr=False)
    _ident: PassiveIdentifier | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        check_int("kernel_every", self.kernel_every, low=1)
        if not isinstance(self.options, AdaptationOptions):
            raise TypeError("options must be an AdaptationOptions.")

    # -- set-up ------------------------------------------------------------------------------
    def _identifier(self, context: LoopContext) -> PassiveIdentifier:
        m = context.model
        return PassiveIdentifier(m.lam, m.mu, context.x, context.scheme, self.options)

    def check_step(self, context: LoopContext) -> None:
        """The identifier's transport CFL condition (the speeds of the design model on the
        nodes) and its :math:`\\hat r` law's step limit
        (:meth:`PassiveIdentifier.check_step`)."""
        m = context.model
        context.scheme.check_cfl(max(m.lam, m.mu), context.dt, context.dx)
        self._identifier(context).check_step(context.dt)

    def reset(self, y0: Measurement, context: LoopContext) -> None:
        self._provider = resolve_provider(self.provider, context)
        ident = self._identifier(context)
        self._ident = ident
        self._dx = context.dx
        self._dt = context.dt
        self._held = context.held
        self._staged = context.stage_coupled
        self._tm = context.timings
        s = ident.initial_state(y0.u, y0.m)
        self._initial = _copy_state(s)
        self._s = s
        self._n = 0
        self._U = 0.0
        self._gain: tuple | None = None
        self._y: Measurement | None = None
        self.clips = ClipCount()
        if self._staged:
            # Strang splitting, with the local half steps of consecutive steps merged: a half
            # step here, a full one after each explicit step, a half one after the last
            self._local_flow(s, y0, 0.5 * context.dt)

    def _local_flow(self, s: dict, y: Measurement, h: float) -> None:
        t0 = _clock()
        source = self._ident.measured_source(y.u, y.m, y.u_t, y.m_t) if self._staged else None
        self.clips += self._ident.local_flow(s, y.u, y.m, h, source)
        self._add("update", t0)

    def _add(self, key: str, t0: float) -> None:
        self._tm[key] = self._tm.get(key, 0.0) + _clock() - t0

    # -- the sample ----------------------------------------------------------------------------
    def control(self, y: Measurement) -> float:
        """``U`` from the identifier state; the kernels first if this is a kernel sample (at
        ``t = 0`` from the initial estimates, so that every recorded ``(c_hat, r_hat)`` is the
        one its recorded gain was computed from)."""
        if self._n % self.kernel_every == 0:
            t0 = _clock()
            est = self._initial if self._n == 0 else self._s
            self._gain = checked_gains(self._provider, est["ch"], est["rh"])
            self._add("kernel", t0)
        s = self._s
        self._U = feedback(self._gain, s["uh"], s["mh"], self._dx)  # type: ignore[arg-type]
        return self._U

    def observe(self, y: Measurement, U_applied: float) -> None:
        """The identifier's boundary values :math:`\\hat u(0), \\hat m(1) = U`; the start of
        the :math:`\\hat r` law's step (for the clip of :meth:`PassiveIdentifier.clip_r`)."""
        s = self._s
        self._ident.apply_bc(s, y.u, y.m, U_applied)
        self._y = y
        self._U_applied = U_applied
        self._r_start = s["rh"]
        self._tau_start = self._ident.r_tau(s, y.u, y.m)

    def record(self, y: Measurement, *, truth: tuple[NDArray[np.float64], float],
               y_state: Measurement) -> ControllerRecord:
        """The identifier state at this sample (at t = 0 the initial one, exact), its
        boundary values for this sample's measurement and ``U``, and :math:`V_1` for ``truth``.
        """
        rec = _copy_state(self._initial if self._n == 0 else self._s)
        self._ident.apply_bc(rec, y.u, y.m, self._U)
        V1 = self._ident.lyapunov(rec, y_state.u, y_state.m, truth[0], truth[1])
        return ControllerRecord(gain=self._gain, u_hat=rec["uh"], m_hat=rec["mh"],
                                c_hat=rec["ch"], r_hat=rec["rh"], V1=V1)

    # -- the step ------------------------------------------------------------------------------
    def coupling(self) -> tuple[AdaptiveBackstepping, dict] | None:
        """Itself as the :class:`~._loop_api.StageCoupling` of a stage-coupled plant."""
        return (self, self._s) if self._staged else None

    def stage_input(self, z: dict, y: Measurement) -> float | None:
        return None if self._held else feedback(self._gain, z["uh"], z["mh"],  # type: ignore
                                                self._dx)

    def boundary(self, z: dict, y: Measurement, U: float) -> None:
        self._ident.apply_bc(z, y.u, y.m, U)

    def rates(self, z: dict, y: Measurement) -> dict:
        return self._ident.transport_rates_measured(z, y.u, y.m, y.u_t, y.m_t)

    def axpy(self, z: dict, a: float, dz: dict) -> dict:
        return _axpy(z, a, dz)

    def advance(self, y: Measurement, z: Any, *, last: bool) -> None:
        """After the plant's step: the rest of the identifier's step (see the module doc)."""
        ident = self._ident
        if self._staged:
            s = z
            t0 = _clock()
            self.clips += ident.clip_r(s, self._r_start, self._tau_start)
            # boundary values that do not need U(t + dt), for the boundary nodes of the flow
            ident.apply_bc(s, y.u, y.m, s["mh"][-1])
            self._add("update", t0)
            self._local_flow(s, y, 0.5 * self._dt if last else self._dt)
        else:
            y0, U = self._y, self._U_applied
            t0 = _clock()
            s = explicit_step(
                self._s, lambda s_: ident.transport_rates(s_, y0.u, y0.m), _axpy,
                self._dt, ident.scheme.stages, lambda s_: ident.apply_bc(s_, y0.u, y0.m, U))
            self._add("identifier", t0)
            t0 = _clock()
            self.clips += ident.clip_r(s, self._r_start, self._tau_start)
            self._add("update", t0)
            self._local_flow(s, y0, self._dt)
        self._s = s
        self._n += 1
