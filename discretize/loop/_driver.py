r"""One driver for every closed loop: any :class:`~._loop_api.Plant` with any
:class:`~._loop_api.Controller`.

One set of checks before any work (``T`` a whole number of steps, ``record_every``, ``delay``
a multiple of ``dt``, the plant's CFL condition and the controller's own, e.g. the
identifier's), one blow-up rule and one exception family (:mod:`._failures`), one result type
recording ``dt``.

A sample at :math:`t_n = n\,dt`, :math:`n = 0..T/dt`:

1. ``U(t_n) = controller.control(y)``, ``y`` the measurement before the boundary update;
2. the plant receives ``U(t_n - delay)`` (:meth:`Plant.actuate`), the controller the new
   measurement (:meth:`Controller.observe`);
3. the blow-up rule (``n > 0``): stop with :class:`SimulationBlowUp` when the plant's size
   (:meth:`Plant.size`: the L2 norm for the 2x2 plant, the relative deviation for ARZ) is not
   finite or exceeds ``blowup * (1 + size at t = 0)``; the same check of finiteness after every
   step;
4. the record (every ``record_every`` samples and the last);
5. the step: :meth:`Plant.step_with` if the controller couples a part to a stage-coupled
   plant, else :meth:`Plant.step` with ``U`` held; then :meth:`Controller.advance` with the
   measurement at :math:`t_{n+1}` for a controller with a state of its own.
"""

from __future__ import annotations

import math
import numbers
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from hyperno._validation import ParameterError, ParameterTypeError, check_int, check_positive

from ..plants._transport import TransportScheme
from ._failures import ControllerOutputError, SimulationBlowUp, SimulationError
from ._loop_api import Controller, LoopContext, Plant
from ._results import Recorder


def check_timing(T: float, dt: float, record_every: int, delay: float) -> tuple[int, int]:
    """Validate the run's times; return ``(n_steps, n_delay)``."""
    for name, v in (("T", T), ("dt", dt), ("delay", delay)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ParameterTypeError(f"{name} = {v!r} must be a number (int or float), "
                                     f"not {type(v).__name__}.", name=name, value=v,
                                     allowed="a real number")
    check_positive("T", T)
    check_positive("dt", dt)
    if dt > T:
        raise ParameterError(f"dt = {dt} is larger than T = {T}.", name="dt", value=dt,
                             allowed=f"<= T = {T}")
    n_steps = int(round(T / dt))
    if abs(n_steps * dt - T) > 1e-9 * T:
        lo, hi = max(1, int(np.floor(T / dt))), int(np.ceil(T / dt))
        raise ParameterError(f"T = {T} is not a whole number of steps dt = {dt} (T/dt = "
                         f"{T / dt:.6g}); use T = {lo * dt:.6g} or {hi * dt:.6g}, or a dt "
                             "that divides T.", name="T", value=T,
                             allowed=f"a multiple of dt = {dt}")
    check_int("record_every", record_every, low=1)
    check_positive("delay", delay, allow_zero=True)
    n_delay = int(round(delay / dt))
    if abs(n_delay * dt - delay) > 1e-9 * max(1.0, delay):
        raise ParameterError(f"delay = {delay} must be a multiple of dt = {dt}.", name="delay",
                             value=delay, allowed=f"a multiple of dt = {dt}")
    return n_steps, n_delay


def check_controller(controller: object) -> None:
    """Raise :class:`ParameterTypeError` (a ``TypeError``) unless ``controller`` is a
    :class:`Controller`."""
    if not isinstance(controller, Controller):
        raise ParameterTypeError("controller must be a Controller (OpenLoop, Backstepping, "
                                 "AdaptiveBackstepping, HeldPolicy or a subclass of "
                                 f"Controller); got {controller!r} of type "
                                 f"{type(controller).__name__}.", name="controller",
                                 value=controller, allowed="a Controller instance")


def blowup_message(size: float, size0: float, limit: float, t: float, loop: str,
                   quantity: str = "state norm") -> str:
    """The message of :class:`SimulationBlowUp`; ``loop`` is ``"open"`` or ``"closed"``."""
    return (f"the {quantity} reached {size:.3g} at t = {t:.4g} s (initial {size0:.3g}, "
            f"limit {limit:.3g}): the {loop} loop is unstable, or the scheme is "
            "(try another scheme or a smaller dt).")


def _checked_output(controller: Controller, U: object, t: float) -> float:
    """``U`` as a float if it is a finite real number (numpy scalars and 0-d arrays included),
    else a :class:`ControllerOutputError` naming the controller."""
    if isinstance(U, np.ndarray) and U.shape in ((), (1,)):
        U = U.reshape(())[()]
    if isinstance(U, numbers.Real) and not isinstance(U, bool) and math.isfinite(float(U)):
        return float(U)
    raise ControllerOutputError(
        f"controller {controller.name!r} ({type(controller).__name__}) returned U = {U!r} at "
        f"t = {t:.6g} s; control() must return a finite real number.")


class Section:
    """Wall time of one part of the loop, accumulated into ``timings[name]`` on each ``with``
    block; with ``minus``, less the time the block itself added to ``timings[minus]`` (a part
    timed inside it, e.g. the kernel solve inside the control). One object is reused for every
    sample, so a block costs two clock reads and no allocation."""

    __slots__ = ("timings", "name", "minus", "clock", "_t0", "_inner0")

    def __init__(self, timings: dict, name: str, *, minus: str | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.timings, self.name, self.minus, self.clock = timings, name, minus, clock

    def __enter__(self) -> Section:
        if self.minus is not None:
            self._inner0 = self.timings.get(self.minus, 0.0)
        self._t0 = self.clock()
        return self

    def __exit__(self, *exc: object) -> None:
        elapsed = self.clock() - self._t0
        if self.minus is not None:
            elapsed -= self.timings.get(self.minus, 0.0) - self._inner0
        self.timings[self.name] = self.timings.get(self.name, 0.0) + elapsed


def run_loop(plant: Plant, controller: Controller, state: Any, *, T: float, dt: float,
             record_every: int = 1, delay: float = 0.0, blowup: float = 1e6,
             scheme: TransportScheme | None = None, timings: dict | None = None) -> Any:
    """Run ``controller`` on ``plant`` from ``state`` for ``T`` seconds.

    Parameters
    ----------
    plant : Plant
        A :class:`~._plant_2x2.Linear2x2Plant`, an :class:`~._arz_plant.ARZPlant` or any object
        of the :class:`Plant` protocol.
    controller : Controller
    state
        The plant's initial state (``plant.reset(...)``).
    T, dt : float
        Horizon and time step (s); ``T`` must be a whole number of steps.
    record_every : int
        Record every this many steps (and the last).
    delay : float
        Actuation delay (s), a multiple of ``dt``: the plant receives ``U(t - delay)``.
    blowup : float
        The blow-up rule's factor (see the module docstring).
    scheme : TransportScheme, optional
        The controller's own scheme (the identifier's); default the plant's ``transport``.
    timings : dict, optional
        Seconds accumulated under "plant", "identifier", "update", "kernel", "control" and
        "total".

    Returns
    -------
    The plant's result type (:meth:`Plant.result`): :class:`~._results.SimulationResult` for
    the 2x2 plant, :class:`~._arz_plant.ARZResult` for ARZ.

    Raises
    ------
    SimulationError
        :class:`SimulationBlowUp` by the blow-up rule, :class:`PositivityLoss` from the plant;
        its ``result`` holds what was recorded.
    """
    clock = time.perf_counter
    t_start = clock()
    tm: dict = timings if timings is not None else {}
    n_steps, n_delay = check_timing(T, dt, record_every, delay)
    check_positive("blowup", blowup)
    check_controller(controller)
    plant.check_step(dt)
    sch = scheme if scheme is not None else getattr(plant, "transport", None)
    if not isinstance(sch, TransportScheme):
        raise TypeError("scheme must be a TransportScheme (the controller's own scheme) for a "
                        "plant without a transport scheme.")
    model = plant.design_model()
    x = plant.nodes
    coupled = plant.stage_coupled
    ctx = LoopContext(x=x, model=model, scheme=sch, dt=dt, stage_coupled=coupled,
                      held=n_delay > 0, timings=tm)
    controller.check_step(ctx)
    truth = (model.sample(x), model.r)  # for the recorded diagnostics only
    dynamic = controller.dynamic
    y0 = plant.measure(state, rates=coupled and dynamic)
    controller.reset(y0, ctx)
    size0 = plant.size(state)
    limit = blowup * (1.0 + size0)
    loop = "open" if controller.open_loop else "closed"
    U_hist = deque([0.0] * (n_delay + 1), maxlen=n_delay + 1)
    rec = Recorder()
    stepped, stepped_size = None, size0
    y_next, y_next_of = y0, None
    label = plant.label(sch.name)  # type: ignore[attr-defined]

    def result() -> Any:
        clips = getattr(controller, "clips", None) if dynamic else None
        return plant.result(rec.result(x, controller.name, label, clips, dt),  # type: ignore
                            rec.extra_arrays())

    def fail(size: float, t: float) -> SimulationBlowUp:
        return SimulationBlowUp(blowup_message(size, size0, limit, t, loop, plant.size_name),
                                result())

    control_time = Section(tm, "control", minus="kernel", clock=clock)
    step_time = Section(tm, "plant", minus="identifier", clock=clock)
    settle_time = Section(tm, "plant", clock=clock)
    try:
        for n in range(n_steps + 1):
            t = n * dt
            # measure (the state the last step's settle measured already is not measured again)
            y = y0 if n == 0 else (y_next if y_next_of is state else plant.measure(state))
            # control
            with control_time:
                U = controller.control(y)
                if not (type(U) is float and math.isfinite(U)):
                    U = _checked_output(controller, U, t)
                U_hist.append(U)
            U_app = U_hist[0]  # U(t - delay)
            # actuate, and let the controller observe the boundary-updated measurement
            acted = plant.actuate(state, U_app)
            y_bc = y if acted is state else plant.measure(acted)
            state = acted
            controller.observe(y_bc, U_app)
            # the blow-up rule: the size after the step, unless the boundary made a new state
            if n > 0:
                size = stepped_size if state is stepped else plant.size(state)
                if not size <= limit:  # also NaN
                    raise fail(size, t)
            # record
            if n % record_every == 0 or n == n_steps:
                y_rec = y0 if n == 0 else y_bc
                rec.add(t, y_rec, U_app,
                        controller.record(y_bc, truth=truth, y_state=y_rec),
                        plant.extras(state))
            if n == n_steps:
                break
            # step (with the controller's stage-coupled part, if any)
            with step_time:
                cp = controller.coupling() if coupled else None
                z = None
                if cp is None:
                    state = plant.step(state, U_app, dt, t=t)
                else:
                    state, z = plant.step_with(state, U_app, dt, cp[0], cp[1],  # type: ignore
                                               actuated=True, clock=clock, timings=tm)
            stepped, stepped_size = state, plant.size(state)
            if not np.isfinite(stepped_size):
                raise fail(float("nan"), t + dt)
            # settle, and advance the controller's own state to t + dt
            if dynamic:
                with settle_time:
                    settled = plant.settle(state)
                    y_next = plant.measure(settled, rates=coupled)
                y_next_of = settled  # the next sample measures this same state again
                controller.advance(y_next, z, last=n + 1 == n_steps)
    except SimulationError as exc:
        if exc.result is None:
            exc.result = result()
        raise
    tm["total"] = tm.get("total", 0.0) + clock() - t_start
    return result()
