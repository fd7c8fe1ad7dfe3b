r"""The interfaces between a plant, a controller and the driver of :mod:`._driver`.

A **plant** (:class:`Plant`) advances its own typed state with the input ``U`` held over a step
and says what a controller measures (:class:`Measurement`, always the two characteristic
fields :math:`u, m` on the nodes :math:`x_i = i/N` of [0, 1]) and how large its state is (the
blow-up rule's quantity). A **controller** (:class:`Controller`) owns its own state (identifier,
estimates, gains): measurement in, ``U`` out, reset at the start of a run.

Co-integration. A controller with a continuous-time part (the passive identifier of the
adaptive controller) may integrate it in lock-step with the stages of a method-of-lines plant:
such a plant (``stage_coupled = True``) offers :meth:`Plant.step_with`, which advances the pair
(plant state, controller state ``z``) by the plant's own Runge-Kutta stages, handing the
controller's :class:`StageCoupling` the stage's measurement **and the plant's time derivative
there** (:math:`u_t, m_t`, measured data: the controller recovers the reaction term
:math:`f = u_t + \lambda u_x` with its own difference operator and never reads the plant's
parameters). A plant without stages (the ARZ finite volumes) measures at the sample times only,
and a controller then integrates its part with that measurement held.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import check_positive, check_real
from hyperno.symbolic import Plant2x2

from ..plants._transport import TransportScheme


def check_step_input(U: object, dt: object) -> None:
    """Refuse a step's input ``U`` that is not a finite real number, and a ``dt`` that is not a
    finite number > 0 (cheap: plants call it on every step)."""
    if not (type(U) is float and math.isfinite(U)):
        check_real("U", U)
    if not (type(dt) is float and dt > 0 and math.isfinite(dt)):
        check_positive("dt", dt)


class Measurement(NamedTuple):
    """What a controller sees, on the nodes :math:`x_i = i/N` of [0, 1].

    Attributes
    ----------
    u, m : (N+1,) arrays
        The two characteristic fields (for ARZ: :math:`u_1, m_1` of ERRATA item 3).
    u_t, m_t : (N+1,) arrays or None
        Their time derivatives (1/s times the field's unit), where the plant measures them
        (method-of-lines plants; zero at the algebraic boundary nodes ``u(0)``, ``m(1)``).
    """

    u: NDArray[np.float64]
    m: NDArray[np.float64]
    u_t: NDArray[np.float64] | None = None
    m_t: NDArray[np.float64] | None = None


@runtime_checkable
class StageCoupling(Protocol):
    """A controller's continuous-time part, integrated with a plant's stages (see the module
    docstring). ``z`` is the controller's own state, opaque to the plant."""

    def stage_input(self, z: Any, y: Measurement) -> float | None:
        """``U`` at an intermediate stage from ``z`` and the stage's measurement (taken before
        the stage's boundary update), or None to hold the step's ``U``."""
        ...

    def boundary(self, z: Any, y: Measurement, U: float) -> None:
        """Set the boundary values of ``z`` in place, after the plant's boundary update."""
        ...

    def rates(self, z: Any, y: Measurement) -> Any:
        """The time derivative of ``z``; ``y`` carries the plant's ``u_t, m_t``."""
        ...

    def axpy(self, z: Any, a: float, dz: Any) -> Any:
        """``z + a dz`` as a new object."""
        ...


@dataclass(frozen=True, kw_only=True, eq=False)
class LoopContext:
    """What the driver tells a controller at :meth:`Controller.reset`.

    Attributes
    ----------
    x : (N+1,) array
        The measurement nodes of [0, 1].
    model : Plant2x2
        The design model on [0, 1]: its transport speeds ``lam, mu`` (1/s) are known to every
        controller; its ``c1..c4, r`` are the *nominal* parameters, which only a non-adaptive
        design (:class:`Backstepping`) may use. An adaptive controller reads ``lam, mu`` only.
    scheme : TransportScheme
        The difference operator and time stepper of the controller's own PDE part (the
        identifier); for the 2x2 plant the plant's scheme.
    dt : float
        Time step (s).
    stage_coupled : bool
        The plant integrates a :class:`StageCoupling` with its stages and measures ``u_t, m_t``.
    held : bool
        The actuation is delayed: the plant holds the delayed ``U`` over each step, so no
        controller may feed back at the stages.
    timings : dict
        Seconds spent, accumulated by part name (see :func:`~._driver.run_loop`).
    """

    x: NDArray[np.float64]
    model: Plant2x2
    scheme: TransportScheme
    dt: float
    stage_coupled: bool
    held: bool = False
    timings: dict = field(default_factory=dict)

    @property
    def dx(self) -> float:
        """Node spacing of [0, 1]."""
        return float(self.x[1] - self.x[0])


class ControllerRecord(NamedTuple):
    """What a controller reports at a recorded sample (None where it has no such part).

    ``gain`` is ``(Ku(1, xi), Km(1, xi))``, each (N+1,); ``u_hat, m_hat`` (N+1,), ``c_hat``
    (4, N+1) and ``r_hat`` the identifier state and estimates; ``V1`` the identifier functional
    for the true parameters (a diagnostic the driver asks for; the controller never uses it).
    """

    gain: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    u_hat: NDArray[np.float64] | None = None
    m_hat: NDArray[np.float64] | None = None
    c_hat: NDArray[np.float64] | None = None
    r_hat: float | None = None
    V1: float | None = None


class Controller(ABC):
    """A boundary controller: it owns its state, maps a measurement to ``U`` and is reset at
    the start of every run, so that one instance can run many times (not concurrently).

    A sample of the driver at :math:`t_n = n\\,dt` calls :meth:`control` with the measurement
    taken before the boundary update, then :meth:`observe` with the measurement after the
    plant received ``U(t_n - delay)``; :meth:`coupling` may hand the plant a part to
    integrate with its stages; a controller with ``dynamic = True`` gets :meth:`advance` after
    the plant's step. Only :meth:`control` is required.
    """

    name: str = "controller"
    dynamic: ClassVar[bool] = False
    """True when the controller advances a state of its own after each plant step."""
    open_loop: ClassVar[bool] = False
    """True when the controller never acts (for the blow-up message: "the open loop")."""

    def reset(self, y0: Measurement, context: LoopContext) -> None:  # noqa: B027
        """Start a run from the initial measurement ``y0`` (taken before the first boundary
        update). Raise a ``ValueError`` here if ``context.dt`` is too large for the
        controller's own state (see :meth:`check_step`)."""

    def check_step(self, context: LoopContext) -> None:  # noqa: B027
        """Raise a ``ValueError`` (a CFL error) if ``context.dt`` is unstable for the
        controller's own discretized state; the driver calls it before :meth:`reset`."""

    @abstractmethod
    def control(self, y: Measurement) -> float:
        """``U(t_n)`` from the measurement at :math:`t_n`, before the boundary update."""

    def observe(self, y: Measurement, U_applied: float) -> None:  # noqa: B027
        """The measurement at :math:`t_n` after the plant received ``U_applied``."""

    def coupling(self) -> tuple[StageCoupling, Any] | None:
        """``(coupling, z)`` for a stage-coupled plant's next step, or None (``U`` held)."""
        return None

    def advance(self, y: Measurement, z: Any, *, last: bool) -> None:  # noqa: B027
        """After the plant's step: ``y`` the measurement at :math:`t_{n+1}` (the boundary values
        that need no ``U`` updated), ``z`` the coupled state the step returned (or None);
        ``last`` for the final step of the run."""

    def record(self, y: Measurement, *, truth: tuple[NDArray[np.float64], float],
               y_state: Measurement) -> ControllerRecord:
        """What to record at this sample; ``truth`` (c (4, N+1), r) and ``y_state`` (the
        recorded plant sample) are for diagnostics only."""
        return ControllerRecord()


@runtime_checkable
class Plant(Protocol):
    """What the driver needs of a plant (:class:`~._plant_2x2.Linear2x2Plant`,
    :class:`~._arz_plant.ARZPlant`)."""

    stage_coupled: bool
    size_name: str

    @property
    def nodes(self) -> NDArray[np.float64]:
        """The measurement nodes (N+1,) of [0, 1]."""
        ...

    def design_model(self) -> Plant2x2:
        """The (linear) 2x2 model on [0, 1] a controller is designed for."""
        ...

    def check_step(self, dt: float) -> None:
        """Raise :class:`~._transport.CFLError` if ``dt`` is unstable for the plant."""
        ...

    def actuate(self, state: Any, U: float) -> Any:
        """The state with the boundary values of input ``U`` set (a new state)."""
        ...

    def settle(self, state: Any) -> Any:
        """The state with the boundary values that need no input set."""
        ...

    def step(self, state: Any, U: float, dt: float, *, t: float = 0.0) -> Any:
        """Advance by ``dt`` with ``U`` held; ``t`` is for messages only."""
        ...

    def measure(self, state: Any, *, rates: bool = False) -> Measurement:
        """What a controller measures; ``rates`` also the time derivatives, if measured."""
        ...

    def size(self, state: Any) -> float:
        """The blow-up rule's quantity (NaN if the state is not finite)."""
        ...

    def extras(self, state: Any) -> dict[str, NDArray[np.float64]]:
        """Plant-specific arrays to record beside the measurement (copies)."""
        ...

    def label(self, controller_scheme: str) -> str:
        """The scheme name a result records."""
        ...

    def result(self, loop: Any, extras: dict[str, NDArray[np.float64]]) -> Any:
        """The plant's result type from the recorded loop and extras (each (n_t, ...))."""
        ...
