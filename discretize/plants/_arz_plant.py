r"""The nonlinear ARZ model on [0, L] as a steppable plant, with its measurement map.

The state is the cell averages of density, :math:`y = \rho (v + p(\rho))` and speed
(:class:`ARZState`); a step is :func:`~._arz_schemes.arz_fv_step` with the outlet speed offset
``U`` (m/s) held. A controller measures :math:`(u_1, m_1)` (ERRATA item 3) in every cell,
interpolated to the ``N + 1`` cell faces, which are the nodes of the unit interval
:math:`x/L`. The blow-up rule's quantity is the relative deviation from the equilibrium
(:func:`relative_deviation`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_choice, check_positive
from hyperno.symbolic import ARZ, Coefficient, Plant2x2, sample_coefficient

from ..kernels._goursat import check_grid_size
from ..loop._loop_api import Measurement, check_step_input
from ..loop._results import SimulationResult
from ._arz_schemes import ARZ_CFL_LIMITS, ARZ_SCHEMES, arz_fv_step
from ._transport import CFLError


class ARZState(NamedTuple):
    """Cell averages, each (N,): density ``rho`` (veh/m), ``y = rho (v + p(rho))`` (veh/s)
    and speed ``v`` (m/s)."""

    rho: NDArray[np.float64]
    y: NDArray[np.float64]
    v: NDArray[np.float64]


def relative_deviation(arz: ARZ, rho: NDArray[np.float64], v: NDArray[np.float64]
                       ) -> NDArray[np.float64]:
    """:math:`\\|\\rho - \\rho^*\\|/(\\rho^* \\sqrt L) + \\|v - v^*\\|/(v^* \\sqrt L)`
    over equal cells (the last axis), i.e. RMS relative deviations of density and speed."""
    return (np.sqrt(np.mean((rho / arz.rho_star - 1) ** 2, axis=-1))
            + np.sqrt(np.mean((v / arz.v_star - 1) ** 2, axis=-1)))


def cells_to_nodes(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cell averages (M,) to the M+1 cell faces: midpoints inside, linear extrapolation at ends."""
    out = np.empty(values.size + 1)
    out[1:-1] = 0.5 * (values[1:] + values[:-1])
    out[0] = 1.5 * values[0] - 0.5 * values[1]
    out[-1] = 1.5 * values[-1] - 0.5 * values[-2]
    return out


@dataclass(frozen=True, eq=False)
class ARZResult:
    """A run of the nonlinear ARZ model.

    Attributes
    ----------
    t : (n_t,) s
    x : (M,) cell centres (m)
    rho, v : (n_t, M) density (veh/m) and speed (m/s)
    loop : SimulationResult
        The controller's view on the unit-interval nodes: ``u``, ``m`` are the measured
        :math:`u_1, m_1`, ``U`` the speed-limit offset (m/s), plus estimates, gains and ``dt``.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    rho: NDArray[np.float64]
    v: NDArray[np.float64]
    loop: SimulationResult

    @property
    def dt(self) -> float | None:
        """The time step of the run (s)."""
        return self.loop.dt

    def deviation(self, arz: ARZ) -> NDArray[np.float64]:
        """Relative L2 distance from equilibrium over time (see :func:`relative_deviation`)."""
        return relative_deviation(arz, self.rho, self.v)


@dataclass(frozen=True, kw_only=True, eq=False)
class ARZPlant:
    """The nonlinear ARZ model ``arz`` on ``N`` equal cells of [0, L].

    Parameters
    ----------
    arz : ARZ
        The true model (its ``tau`` is unknown to an adaptive controller).
    N : int
        Number of cells (>= 2); the controller works on the ``N + 1`` cell faces.
    scheme : str
        The finite-volume scheme, one of ``ARZ_SCHEMES``.
    """

    arz: ARZ
    N: int
    scheme: str = "rusanov"
    stage_coupled: bool = field(default=False, init=False)
    """No stages are offered: a controller measures at the sample times only."""
    size_name: str = field(default="relative deviation from (rho*, v*)", init=False)
    xc: NDArray[np.float64] = field(init=False, repr=False)
    """Cell centres (m), shape (N,)."""
    dx: float = field(init=False, repr=False)
    """Cell width (m)."""

    def __post_init__(self) -> None:
        if not isinstance(self.arz, ARZ):
            raise TypeError(f"arz must be an ARZ; got {type(self.arz).__name__}.")
        N = check_grid_size(self.N)
        check_choice("scheme", self.scheme, ARZ_SCHEMES)
        dx = self.arz.length / N
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "dx", dx)
        object.__setattr__(self, "xc", (np.arange(N) + 0.5) * dx)

    @property
    def nodes(self) -> NDArray[np.float64]:
        """The cell faces as nodes of the unit interval :math:`x/L`, shape (N+1,)."""
        return np.arange(self.N + 1) / self.N

    def design_model(self) -> Plant2x2:
        """The linearization on [0, 1] (:meth:`ARZ.to_plant2x2`)."""
        return self.arz.to_plant2x2()

    def check_step(self, dt: float) -> None:
        """Raise :class:`CFLError` if ``dt`` violates the CFL condition at the equilibrium.

        The condition of a step depends on the state and is checked again at every step.
        """
        check_positive("dt", dt)
        a = self.arz
        speed = max(abs(a.v_star), abs(a.v_star - a.gamma * a.p_star))
        cfl = speed * dt / self.dx
        limit = ARZ_CFL_LIMITS[self.scheme]
        if cfl > limit:
            raise CFLError(f"CFL = {cfl:.3g} > {limit:g} for the ARZ finite-volume scheme "
                           f"{self.scheme!r} at the equilibrium (speed {speed:g} m/s, dx = "
                           f"{self.dx:.3g} m); use dt <= {limit * self.dx / speed:.3g} s or fewer "
                           "cells.", name="dt", value=dt,
                           allowed=f"<= {limit * self.dx / speed:.3g} s")

    def reset(self, rho0: Coefficient, v0: Coefficient) -> ARZState:
        """The initial cells from density (veh/m) and speed (m/s) as functions of ``x / L``.

        Raises
        ------
        ParameterError
            If ``rho0`` leaves (0, rho_max) or ``v0`` is not > 0 somewhere.
        """
        a = self.arz
        L = a.length
        rho = sample_coefficient("rho0", rho0, self.xc / L).copy()
        v = sample_coefficient("v0", v0, self.xc / L).copy()
        if np.any(rho <= 0) or np.any(rho >= a.rho_max) or not np.all(np.isfinite(rho)):
            raise ParameterError(f"rho0 must lie in (0, rho_max = {a.rho_max:g} veh/m) "
                                 "everywhere.", name="rho0", allowed=f"(0, {a.rho_max:g})")
        if np.any(v <= 0) or not np.all(np.isfinite(v)):
            raise ParameterError("v0 must be > 0 everywhere (the inflow density is q*/v(0)).",
                                 name="v0", allowed="> 0")
        return ARZState(rho, rho * (v + a.p(rho)), v)

    def actuate(self, state: ARZState, U: float) -> ARZState:
        """The state itself: the input acts through the outlet ghost cell of :meth:`step`."""
        return state

    def settle(self, state: ARZState) -> ARZState:
        """The state itself (cell averages have no algebraic boundary values)."""
        return state

    def step(self, state: ARZState, U: float, dt: float, *, t: float = 0.0) -> ARZState:
        """One finite-volume step with the outlet speed ``v* + U`` held; ``t`` (s) is the
        time at the start of the step, for messages.

        Raises
        ------
        CFLError
            If the step violates the scheme's CFL condition.
        PositivityLoss
            If the density loses positivity.
        """
        check_step_input(U, dt)
        rho, y, v = arz_fv_step(self.arz, state.rho, state.y, state.v, U, dt, self.dx,
                                scheme=self.scheme, t=t)
        return ARZState(rho, y, v)

    def measure(self, state: ARZState, *, rates: bool = False) -> Measurement:
        """:math:`(u_1, m_1)` of the cells, interpolated to the unit-interval nodes (the time
        derivatives are not measured: ``rates`` is ignored)."""
        u1c, m1c = self.arz.to_characteristic(state.rho, state.v, self.xc)
        return Measurement(cells_to_nodes(u1c), cells_to_nodes(m1c))

    def size(self, state: ARZState) -> float:
        """:func:`relative_deviation` of the cells (NaN if not finite)."""
        return float(relative_deviation(self.arz, state.rho, state.v))

    def extras(self, state: ARZState) -> dict[str, NDArray[np.float64]]:
        """The cells' density and speed (copies)."""
        return {"rho": state.rho.copy(), "v": state.v.copy()}

    def label(self, controller_scheme: str) -> str:
        """The scheme name recorded in a result: ``arz-<fv scheme>/<identifier scheme>``."""
        return f"arz-{self.scheme}/{controller_scheme}"

    def result(self, loop: SimulationResult, extras: dict[str, NDArray[np.float64]]
               ) -> ARZResult:
        """The cells' record beside the controller's view ``loop``."""
        return ARZResult(t=loop.t, x=self.xc, rho=extras["rho"], v=extras["v"], loop=loop)
