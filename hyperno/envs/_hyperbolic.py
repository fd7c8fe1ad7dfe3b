r"""``Hyperbolic2x2-v0``: the paper's 2x2 plant (``paper-2x2``) under a boundary input U.

The state is the discretized :math:`(u, m)` on the grid ``x_i = i/N``; the action is
:math:`U = m(1, t)`, held over each step of ``dt``; the reward of a step is

.. math::

    r_k = -\big(\|z_{k+1}\| - \|z_k\|\big) - \alpha\, U_k^2\, dt, \qquad
    \|z\| = \Big(\int_0^1 u^2 + m^2 \, dx\Big)^{1/2}

(trapezoidal rule), so an episode's undiscounted return is the norm lost minus the control
cost. The initial state is :math:`u_0 = \sin(\omega_0 \pi x)`, :math:`m_0 = x` (paper eq.
initial_w0), plus optional Gaussian noise drawn from the env's seeded generator.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from hyperno._scenarios import paper_2x2_scenario
from hyperno._validation import check_choice, check_int, check_positive, check_real
from hyperno.discretize import Linear2x2Plant, PlantState
from hyperno.discretize.plants._transport import SCHEMES, CFLError

from ._common import (
    EnvOptionError,
    as_observation,
    check_action,
    make_options,
    require_running,
    step_times,
    whole_steps,
)
from ._plant import linear_map_2x2

log = logging.getLogger(__name__)

ENV_ID = "Hyperbolic2x2-v0"

_SCENARIO = paper_2x2_scenario()


@dataclass(frozen=True, kw_only=True)
class Hyperbolic2x2Options:
    """Options of ``Hyperbolic2x2-v0`` (``gymnasium.make(ENV_ID, **options)``).

    ``omega0`` and ``noise`` may also be changed per episode with ``reset(options=...)``.
    """

    omega0: float = 2.0
    """Frequency of the initial state :math:`u_0 = \\sin(\\omega_0 \\pi x)` (finite)."""
    noise: float = 0.0
    """Standard deviation of Gaussian noise added to ``u0`` and ``m0`` at each node (>= 0)."""
    N: int = 20
    """Grid intervals, ``dx = 1/N`` (2..400; the paper's dx = 0.05 is N = 20)."""
    dt: float = _SCENARIO.dt
    """Time step (s), the ``paper-2x2`` scenario's (and the paper's) 0.005 s."""
    T: float = 10.0
    """Episode length (s), a whole number of steps: the paper's T = 10 s (Section 5.1)."""
    scheme: str = "upwind2"
    """Plant scheme: ``"upwind2"`` (second-order upwind, RK4) or ``"upwind1"`` (the paper's
    first-order upwind with forward Euler)."""
    u_max: float = 20.0
    """Bound of the action box, :math:`|U| \\le u_{max}` (> 0); the exact-kernel adaptive
    controller peaks at |U| = 21 (omega0 = 2) and 15 (omega0 = 10) on this plant at N = 20."""
    control_cost: float = 1e-3
    """Weight :math:`\\alpha` of :math:`U^2 dt` in the reward (>= 0)."""
    blowup: float = 1e3
    """The episode terminates when the norm exceeds ``blowup * (1 + norm at t = 0)`` (> 1)."""

    def __post_init__(self) -> None:
        err = EnvOptionError
        object.__setattr__(self, "omega0", check_real("omega0", self.omega0, error=err))
        object.__setattr__(self, "noise",
                           check_positive("noise", self.noise, allow_zero=True, error=err))
        object.__setattr__(self, "N", check_int("N", self.N, low=2, high=400, error=err))
        object.__setattr__(self, "dt", check_positive("dt", self.dt, error=err))
        object.__setattr__(self, "T", check_positive("T", self.T, error=err))
        check_choice("scheme", self.scheme, SCHEMES, error=err)
        object.__setattr__(self, "u_max", check_positive("u_max", self.u_max, error=err))
        object.__setattr__(self, "control_cost", check_positive(
            "control_cost", self.control_cost, allow_zero=True, error=err))
        object.__setattr__(self, "blowup", check_real("blowup", self.blowup, low=1.0,
                                                      low_open=True, error=err))

    @property
    def n_steps(self) -> int:
        """Steps per episode, ``T / dt`` exactly (checked)."""
        return whole_steps(self.T, self.dt)


class Hyperbolic2x2Env(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """The ``paper-2x2`` plant as a gymnasium environment (see the module doc).

    Observation: ``(u_0..u_N, m_0..m_N)``, float32, shape ``(2(N+1),)``.
    Action: ``U`` (Box of shape (1,), bounds ``+-u_max``); values outside are clipped, NaN or a
    wrong shape is an error. Episode: ``T/dt`` steps exactly (``truncated`` at the last one);
    ``terminated`` when the norm passes the blow-up limit. ``info``: ``t`` (s), ``step``,
    ``norm``, ``U`` (the applied input) and ``blowup``.
    """

    metadata = {"render_modes": []}

    def __init__(self, **options: Any) -> None:
        super().__init__()
        self.options = make_options(Hyperbolic2x2Options, options, env_id=ENV_ID)
        o = self.options
        self.n_steps = o.n_steps
        self._times = step_times(self.n_steps, o.dt)  # info["t"] after each step (s)
        self.plant = Linear2x2Plant(model=_SCENARIO.plant, N=o.N, scheme=o.scheme)
        try:
            self.plant.check_step(o.dt)
        except CFLError as exc:
            raise EnvOptionError(str(exc), name="dt", value=o.dt,
                                 allowed=f"CFL <= {self.plant.transport.cfl_limit:g}") from None
        self._A, self._B = linear_map_2x2(self.plant, o.dt)
        self.x = self.plant.x
        n = 2 * (o.N + 1)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-np.float32(o.u_max), np.float32(o.u_max), shape=(1,),
                                           dtype=np.float32)
        self._episode = o
        self._z = np.zeros(n)
        self._k = 0
        self._norm = 0.0
        self._limit = np.inf
        self._done: bool | None = None

    def norm(self, z: NDArray[np.float64]) -> float:
        """Trapezoidal :math:`(\\int u^2 + m^2)^{1/2}` of a flat state ``z`` (shape (2(N+1),)),
        the plant's :meth:`~hyperno.discretize.Linear2x2Plant.size`."""
        n = self.options.N + 1
        return self.plant.size(PlantState(z[:n], z[n:]))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode; ``options`` may set ``omega0`` and ``noise`` for this episode."""
        super().reset(seed=seed)
        self._episode = make_options(Hyperbolic2x2Options, options or {}, env_id=ENV_ID,
                                     per_episode=("omega0", "noise"), base=self.options)
        o = self._episode
        s0 = self.plant.reset(lambda x: np.sin(o.omega0 * np.pi * x), lambda x: x)
        z = np.stack([s0.u, s0.m])
        if o.noise > 0:
            z = z + o.noise * self.np_random.standard_normal(z.shape)
        self._z = z.ravel()
        self._k = 0
        self._norm = self.norm(self._z)
        self._limit = o.blowup * (1.0 + self._norm)
        self._done = False
        return as_observation(self._z), {"t": 0.0, "step": 0, "norm": self._norm, "U": 0.0,
                                         "blowup": False}

    def step(self, action: object) -> tuple[NDArray[np.float32], float, bool, bool,
                                            dict[str, Any]]:
        """Apply ``U = action`` for one ``dt``."""
        require_running(self._done, ENV_ID)
        U = check_action(action, self.action_space)
        z = self._A @ self._z + self._B * U
        norm = self.norm(z)
        self._k += 1
        blowup = not (norm <= self._limit)  # also NaN
        if blowup:
            norm = self._limit
        reward = -(norm - self._norm) - self._episode.control_cost * U * U * self._episode.dt
        self._z, self._norm = z, norm
        truncated = self._k >= self.n_steps and not blowup
        self._done = blowup or truncated
        info = {"t": self._times[self._k], "step": self._k, "norm": norm, "U": U,
                "blowup": blowup}
        return as_observation(z), float(reward), blowup, truncated, info

    @property
    def state(self) -> NDArray[np.float64]:
        """The current ``(u, m)``, shape (2, N+1) (a copy)."""
        return self._z.reshape(2, -1).copy()
