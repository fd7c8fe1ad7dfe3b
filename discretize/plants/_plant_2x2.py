r"""The linear 2x2 plant on the node grid, as a steppable object.

.. math::

    u_t + \lambda u_x = c_1 u + c_2 m, \quad m_t - \mu m_x = c_3 u + c_4 m, \quad
    u(0) = r m(0), \quad m(1) = U,

on :math:`x_i = i/N`, by the upwind method of lines of :mod:`._transport` (``"upwind1"``:
first-order differences and forward Euler, ``"upwind2"``: second-order differences and RK4).
The boundary nodes are algebraic: :meth:`Linear2x2Plant.actuate` sets
:math:`m(1) = U,\ u(0) = r m(0)`, and every Runge-Kutta stage sets them again.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError
from hyperno.symbolic import Coefficient, Plant2x2, sample_coefficient

from ..kernels._goursat import check_grid_size
from ..loop._loop_api import Measurement, StageCoupling, check_step_input
from ..loop._results import SimulationResult
from ._transport import SCHEMES, TransportScheme, explicit_step


class PlantState(NamedTuple):
    """State of the 2x2 plant: ``u, m`` on the nodes, each (N+1,) (dimensionless)."""

    u: NDArray[np.float64]
    m: NDArray[np.float64]


@dataclass(frozen=True, kw_only=True, eq=False)
class Linear2x2Plant:
    """The 2x2 plant ``model`` discretized on ``N`` intervals by ``scheme``.

    Parameters
    ----------
    model : Plant2x2
        The true plant.
    N : int
        Grid intervals, ``dx = 1/N`` (>= 2).
    scheme : {"upwind2", "upwind1"}
        See the module docstring.

    Examples
    --------
    >>> p = Linear2x2Plant(model=paper_2x2_plant(), N=20)      # doctest: +SKIP
    >>> s = p.reset(lambda x: np.sin(2 * np.pi * x), 0.0)      # doctest: +SKIP
    >>> s = p.step(s, 0.1, 0.005)                              # doctest: +SKIP
    """

    model: Plant2x2
    N: int
    scheme: str = "upwind2"
    stage_coupled: bool = field(default=True, init=False)
    """The plant co-integrates a :class:`StageCoupling` with its stages (:meth:`step_with`)."""
    size_name: str = field(default="state norm", init=False)
    x: NDArray[np.float64] = field(init=False, repr=False)
    dx: float = field(init=False, repr=False)
    transport: TransportScheme = field(init=False, repr=False)
    _c_u: NDArray[np.float64] = field(init=False, repr=False)
    _c_m: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, Plant2x2):
            raise TypeError(f"model must be a Plant2x2; got {type(self.model).__name__}.")
        N = check_grid_size(self.N)
        if self.scheme not in SCHEMES:
            raise ParameterError(f"scheme must be one of {tuple(SCHEMES)}; got {self.scheme!r}.",
                                 name="scheme", value=self.scheme,
                                 allowed="one of " + ", ".join(map(repr, SCHEMES)))
        x = np.arange(N + 1) / N
        c = self.model.sample(x)
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "dx", 1.0 / N)
        object.__setattr__(self, "transport", SCHEMES[self.scheme])
        # the coefficients of u and of m in (u_t, m_t)
        object.__setattr__(self, "_c_u", c[[0, 2]])
        object.__setattr__(self, "_c_m", c[[1, 3]])

    @property
    def nodes(self) -> NDArray[np.float64]:
        """The nodes :math:`x_i = i/N`, shape (N+1,)."""
        return self.x

    def design_model(self) -> Plant2x2:
        """The plant itself: ``lam, mu`` known to every controller, ``c, r`` nominal."""
        return self.model

    def check_step(self, dt: float) -> None:
        """Raise :class:`~._transport.CFLError` if ``max(lam, mu) dt / dx`` exceeds the
        scheme's limit."""
        self.transport.check_cfl(max(self.model.lam, self.model.mu), dt, self.dx)

    def reset(self, u0: Coefficient, m0: Coefficient) -> PlantState:
        """The initial state as given (no boundary update), from callables, constants or
        samples on the nodes."""
        return PlantState(sample_coefficient("u0", u0, self.x).copy(),
                          sample_coefficient("m0", m0, self.x).copy())

    def actuate(self, state: PlantState, U: float) -> PlantState:
        """A copy of ``state`` with :math:`m(1) = U`, :math:`u(0) = r m(0)`."""
        u, m = state.u.copy(), state.m.copy()
        m[-1] = U
        u[0] = self.model.r * m[0]
        return PlantState(u, m)

    def settle(self, state: PlantState) -> PlantState:
        """A copy of ``state`` with :math:`u(0) = r m(0)` (the boundary value needing no U)."""
        u = state.u.copy()
        u[0] = self.model.r * state.m[0]
        return PlantState(u, state.m)

    def rates(self, state: PlantState) -> PlantState:
        """Time derivative :math:`(u_t, m_t)` of the method of lines; zero at ``u(0)``,
        ``m(1)``."""
        sch, dx = self.transport, self.dx
        us, ms = state.u, state.m
        react = self._c_u * us + self._c_m * ms
        du = -self.model.lam * sch.d_right(us, dx) + react[0]
        dm = self.model.mu * sch.d_left(ms, dx) + react[1]
        du[0] = 0.0
        dm[-1] = 0.0
        return PlantState(du, dm)

    def step(self, state: PlantState, U: float, dt: float, *, t: float = 0.0) -> PlantState:
        """Advance by ``dt`` with ``U`` held (every stage has :math:`m(1) = U`).

        The returned state has the boundary values of the step's start: call :meth:`settle`
        for :math:`u(0) = r m(0)` at the new time, :meth:`actuate` for the next input. ``t``
        is unused (for the plant protocol).
        """
        check_step_input(U, dt)
        state = self.actuate(state, U)
        r = self.model.r

        def stage_bc(s: PlantState) -> None:
            s.m[-1] = U
            s.u[0] = r * s.m[0]

        return explicit_step(state, self.rates, _axpy, dt, self.transport.stages, stage_bc)

    def step_with(self, state: PlantState, U: float, dt: float, coupling: StageCoupling,
                  z: Any, *, actuated: bool = False, clock: Callable[[], float] | None = None,
                  timings: dict | None = None) -> tuple[PlantState, Any]:
        """Advance the pair (state, ``z``) by ``dt`` with the plant's stages.

        At each intermediate stage ``U = coupling.stage_input(z, y)`` (``y`` the stage's
        measurement before its boundary update; None holds ``U``), then the plant's boundary
        values and ``coupling.boundary``; ``coupling.rates`` gets the stage measurement with
        the plant's ``u_t, m_t``. ``actuated``: ``state`` and ``z`` already have the boundary
        values of ``U`` (the driver's sample sets them), else they are set first. If
        ``timings`` is given, the seconds in ``coupling.rates`` are added under "identifier".
        """
        r = self.model.r
        if not actuated:
            state = self.actuate(state, U)
            coupling.boundary(z, Measurement(state.u, state.m), U)
        tm = timings

        def rhs(s: tuple[PlantState, Any]) -> tuple[PlantState, Any]:
            p = s[0]
            d = self.rates(p)
            if tm is None or clock is None:
                return d, coupling.rates(s[1], Measurement(p.u, p.m, d.u, d.m))
            t0 = clock()
            dz = coupling.rates(s[1], Measurement(p.u, p.m, d.u, d.m))
            tm["identifier"] = tm.get("identifier", 0.0) + clock() - t0
            return d, dz

        def axpy(s: tuple[PlantState, Any], a: float, d: tuple[PlantState, Any]
                 ) -> tuple[PlantState, Any]:
            return _axpy(s[0], a, d[0]), coupling.axpy(s[1], a, d[1])

        def stage_bc(s: tuple[PlantState, Any]) -> None:
            p, zz = s
            Us = coupling.stage_input(zz, Measurement(p.u, p.m))
            Us = U if Us is None else Us
            p.m[-1] = Us
            p.u[0] = r * p.m[0]
            coupling.boundary(zz, Measurement(p.u, p.m), Us)

        p, z = explicit_step((state, z), rhs, axpy, dt, self.transport.stages, stage_bc)
        return p, z

    def measure(self, state: PlantState, *, rates: bool = False) -> Measurement:
        """``u, m`` (the full state: the passive identifier's assumption) and, with ``rates``,
        the plant's time derivative there."""
        if not rates:
            return Measurement(state.u, state.m)
        d = self.rates(state)
        return Measurement(state.u, state.m, d.u, d.m)

    def size(self, state: PlantState) -> float:
        """:math:`(\\int_0^1 u^2 + m^2 dx)^{1/2}` by the trapezoidal rule (NaN if not
        finite)."""
        us, ms = state.u, state.m
        sq = us @ us + ms @ ms - 0.5 * (us[0] ** 2 + us[-1] ** 2 + ms[0] ** 2 + ms[-1] ** 2)
        return float(np.sqrt(self.dx * sq)) if sq >= 0 else float("nan")

    def extras(self, state: PlantState) -> dict[str, NDArray[np.float64]]:
        """Nothing beyond the measurement."""
        return {}

    def label(self, controller_scheme: str) -> str:
        """The scheme name recorded in a result."""
        return self.scheme

    def result(self, loop: SimulationResult, extras: dict) -> SimulationResult:
        """The recorded loop itself (the measurement is the state)."""
        return loop


def _axpy(s: PlantState, a: float, d: PlantState) -> PlantState:
    return PlantState(s.u + a * d.u, s.m + a * d.m)
