r"""The non-adaptive controllers and the kernel providers.

Each controller is a :class:`~._loop_api.Controller`: it owns its state, maps a measurement to
``U`` and is reset by the driver at the start of a run. The adaptive controller is in
:mod:`._adaptive`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_int

from .._extrapolated import check_extrapolation_solver, extrapolated_gains
from ..kernels._solver import KernelSolver
from ..plants._transport import trapezoid
from ._loop_api import Controller, ControllerRecord, LoopContext, Measurement


@runtime_checkable
class KernelProvider(Protocol):
    """Anything that maps parameter estimates to control gains :math:`K(1, \\xi)`."""

    def gains(self, c: NDArray[np.float64], r: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Gains for coefficients ``c`` (shape (4, N+1), on the grid) and boundary value ``r``.

        Returns ``(Ku(1, xi_j), Km(1, xi_j))``, each shape (N+1,).
        """
        ...


@dataclass(frozen=True)
class ExactKernels:
    """The exact kernel solver (compiled C by default) as a :class:`KernelProvider`."""

    solver: KernelSolver

    @classmethod
    def for_grid(cls, lam: float, mu: float, N: int, *, kernel_form: str = "corrected",
                 backend: str = "compiled") -> ExactKernels:
        return cls(KernelSolver(lam, mu, N, kernel_form, backend))  # type: ignore[arg-type]

    def gains(self, c: NDArray[np.float64], r: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        Ku, Km = self.solver.gain(c, r)
        return Ku, Km


@dataclass(frozen=True)
class ExtrapolatedKernels:
    """The exact solver's Richardson-extrapolated gains (grids ``N`` and ``N/2``, ``N`` even)
    as a :class:`KernelProvider`: :func:`~hyperno.discretize.extrapolated_gains`, the last row
    of ``solve_kernels(..., extrapolate=True)`` at about 1.25 gain solves. The compiled loop
    calls it from Python at each kernel update (only :class:`ExactKernels` is composed into
    the generated step).

    Raises
    ------
    ParameterTypeError
        On construction: ``solver`` is not a :class:`KernelSolver`.
    GridError
        On construction: ``N`` odd or below 4 (the message gives the nearest grid that works).
        ``gains(c, r)`` checks ``c`` and ``r`` as :func:`~hyperno.discretize.extrapolated_gains`.
    """

    solver: KernelSolver

    def __post_init__(self) -> None:
        check_extrapolation_solver(self.solver)

    @classmethod
    def for_grid(cls, lam: float, mu: float, N: int, *, kernel_form: str = "corrected",
                 backend: str = "compiled") -> ExtrapolatedKernels:
        return cls(KernelSolver(lam, mu, N, kernel_form, backend))  # type: ignore[arg-type]

    def gains(self, c: NDArray[np.float64], r: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        Ku, Km = extrapolated_gains(self.solver, c, r)
        return Ku, Km


def resolve_provider(provider: object, context: LoopContext) -> KernelProvider:
    """``provider``, defaulting to the exact compiled solver on the context's grid."""
    if provider is None:
        m = context.model
        provider = ExactKernels.for_grid(m.lam, m.mu, context.x.size - 1)
    if not isinstance(provider, KernelProvider):
        raise TypeError("provider must have a gains(c, r) method (see KernelProvider).")
    return provider


def checked_gains(provider: KernelProvider, c: NDArray[np.float64], r: float
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``provider.gains(c, r)``, checked to be two arrays of shape (N+1,), ``c`` of shape
    (4, N+1); else a :class:`~hyperno.ParameterError` naming the provider, the shapes it
    returned and the shape expected (not a numpy broadcast error later, in the control law)."""
    out = provider.gains(c, r)
    n = np.shape(c)[-1]
    name = f"kernel provider {type(provider).__name__}"
    want = f"(Ku(1, xi_j), Km(1, xi_j)), each of shape ({n},) (the grid's N + 1 = {n} nodes)"
    try:
        Ku, Km = out
        got = (np.shape(Ku), np.shape(Km))
    except (TypeError, ValueError):
        raise ParameterError(f"the {name} returned {type(out).__name__} from gains(c, r); "
                             f"it must return {want}.", name="provider", value=provider,
                             allowed=f"gains(c, r) returning {want}") from None
    if got != ((n,), (n,)):
        raise ParameterError(f"the {name} returned gains of shapes {got[0]} and {got[1]} from "
                             f"gains(c, r) with c of shape {np.shape(c)}; it must return {want}.",
                             name="provider", value=provider,
                             allowed=f"gains(c, r) returning {want}")
    return Ku, Km


def feedback(gain: tuple[NDArray[np.float64], NDArray[np.float64]], a: NDArray[np.float64],
             b: NDArray[np.float64], dx: float) -> float:
    r""":math:`U = \int_0^1 K^u(1, \xi) a(\xi) + K^m(1, \xi) b(\xi)\, d\xi` (trapezoidal)."""
    return trapezoid(gain[0] * a + gain[1] * b, dx)


@dataclass(eq=False)
class OpenLoop(Controller):
    """U(t) = 0."""

    name: str = "open-loop"
    open_loop: ClassVar[bool] = True

    def control(self, y: Measurement) -> float:
        return 0.0


class _StaticFeedback:
    """The stage coupling of a static state feedback: ``U`` of every stage from the stage's
    measurement, no state of its own."""

    def __init__(self, law: Callable[[Measurement], float]) -> None:
        self.law = law

    def stage_input(self, z: Any, y: Measurement) -> float | None:
        return self.law(y)

    def boundary(self, z: Any, y: Measurement, U: float) -> None:
        return None

    def rates(self, z: Any, y: Measurement) -> Any:
        return None

    def axpy(self, z: Any, a: float, dz: Any) -> Any:
        return None


@dataclass(eq=False)
class Backstepping(Controller):
    r"""Non-adaptive backstepping with the design model's nominal parameters (the kernels are
    solved once, at reset): :math:`U = \int_0^1 K^u(1,\xi) u + K^m(1,\xi) m\,d\xi`.

    On a stage-coupled plant without actuation delay the law is applied at every Runge-Kutta
    stage (continuous feedback); otherwise ``U`` is held over the step.
    """

    provider: KernelProvider | None = None
    name: str = "backstepping"
    _gain: tuple | None = field(default=None, init=False, repr=False)
    _dx: float = field(default=0.0, init=False, repr=False)
    _held: bool = field(default=False, init=False, repr=False)

    def reset(self, y0: Measurement, context: LoopContext) -> None:
        provider = resolve_provider(self.provider, context)
        m = context.model
        self._gain = checked_gains(provider, m.sample(context.x), m.r)
        self._dx = context.dx
        self._held = context.held

    def control(self, y: Measurement) -> float:
        return feedback(self._gain, y.u, y.m, self._dx)  # type: ignore[arg-type]

    def coupling(self) -> tuple[_StaticFeedback, None] | None:
        return None if self._held else (_StaticFeedback(self.control), None)

    def record(self, y: Measurement, *, truth: tuple[NDArray[np.float64], float],
               y_state: Measurement) -> ControllerRecord:
        return ControllerRecord(gain=self._gain)


@dataclass(eq=False)
class HeldPolicy(Controller):
    """A policy ``obs -> U`` with a zero-order hold (for reinforcement learning).

    Parameters
    ----------
    policy : callable
        Maps the observation (see ``observation``) to ``U``; called every ``hold`` samples,
        and its value held in between and over each step.
    observation : {"state", "measurement"}
        ``"state"``: the flat array ``concatenate([u, m])``, shape (2(N+1),);
        ``"measurement"``: the :class:`~._loop_api.Measurement` itself.
    hold : int
        Samples per action (>= 1).
    name : str
    """

    policy: Callable[[Any], float]
    observation: str = "state"
    hold: int = 1
    name: str = "policy"
    _n: int = field(default=0, init=False, repr=False)
    _U: float = field(default=0.0, init=False, repr=False)

    def __post_init__(self) -> None:
        if not callable(self.policy):
            raise TypeError(f"policy must be callable (obs -> U); got "
                            f"{type(self.policy).__name__}.")
        if self.observation not in ("state", "measurement"):
            raise ParameterError(name="observation", value=self.observation,
                                 allowed="one of 'state', 'measurement'")
        self.hold = check_int("hold", self.hold, low=1)

    def reset(self, y0: Measurement, context: LoopContext) -> None:
        self._n = 0
        self._U = 0.0

    def control(self, y: Measurement) -> float:
        if self._n % self.hold == 0:
            obs = np.concatenate([y.u, y.m]) if self.observation == "state" else y
            U = self.policy(obs)
            try:
                U = float(np.asarray(U, dtype=float).reshape(()))
            except (TypeError, ValueError):
                raise ParameterError(f"the policy returned {U!r}; it must return one finite "
                                     "number U.", name="U", value=U) from None
            if not math.isfinite(U):
                raise ParameterError(f"the policy returned U = {U}; it must be finite.",
                                     name="U", value=U, allowed="finite")
            self._U = U
        self._n += 1
        return self._U
