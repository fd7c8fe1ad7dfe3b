r"""``ARZ-v0``: the nonlinear ARZ freeway model (``paper-arz``) under outlet speed control.

The state is the cell averages of density and speed on ``N`` cells of [0, L]; the action is the
outlet speed offset :math:`U` (m/s), :math:`v(L, t) = v^* + U`, held over each step of ``dt``;
the inflow flux is constant (:func:`hyperno.discretize.plants._arz_schemes.ghost_cells`). The reward
of a step is

.. math::

    r_k = -\big(D_{k+1} - D_k\big) - \alpha\, (U_k / v^*)^2\, dt, \qquad
    D = \frac{\|\rho - \rho^*\|}{\rho^* \sqrt L} + \frac{\|v - v^*\|}{v^* \sqrt L}

(:func:`hyperno.discretize.loop._arz_fv.relative_deviation`). The initial state is the paper's
:math:`\rho_0 = \rho^* (1 + a_\rho \sin(3 \pi x / L))`,
:math:`v_0 = v^* (1 - a_v \sin(3 \pi x / L))`, plus optional relative Gaussian noise from the
env's seeded generator. Note (ERRATA item 10): with this boundary configuration the open loop
decays, slowly (about -0.011 1/s); control buys speed of convergence, not stability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from hyperno._scenarios import paper_arz_scenario
from hyperno._validation import (
    ParameterError,
    check_choice,
    check_int,
    check_positive,
    check_real,
)
from hyperno.discretize import ARZPlant, CFLError, PositivityLoss
from hyperno.discretize.plants._arz_schemes import ARZ_CFL_LIMITS, ARZ_SCHEMES, arz_flux

from ._common import (
    EnvOptionError,
    as_observation,
    check_action,
    make_options,
    require_running,
    step_times,
    whole_steps,
)

ENV_ID = "ARZ-v0"

_SCENARIO = paper_arz_scenario()
_ARZ = _SCENARIO.arz


@dataclass(frozen=True, kw_only=True)
class ARZOptions:
    """Options of ``ARZ-v0`` (``gymnasium.make(ENV_ID, **options)``).

    ``rho_amplitude``, ``v_amplitude`` and ``noise`` may also be changed per episode with
    ``reset(options=...)``.
    """

    rho_amplitude: float = 0.1
    """Relative amplitude :math:`a_\\rho` of the initial density wave (0 <= a < 1)."""
    v_amplitude: float = 0.01
    """Relative amplitude :math:`a_v` of the initial speed wave (0 <= a < 1)."""
    noise: float = 0.0
    """Standard deviation of relative Gaussian noise on the initial cells (0 <= noise < 0.2)."""
    N: int = _SCENARIO.N
    """Number of cells (2..2000); the ``paper-arz`` scenario's 100."""
    dt: float = _SCENARIO.dt
    """Time step (s), the ``paper-arz`` scenario's 0.1 s. The CFL number at the equilibrium
    must not pass the scheme's limit (``hyperno.discretize.ARZ_CFL_LIMITS``: 1/2 for MUSCL, 1
    for Rusanov), checked here; each step checks it again on its state."""
    T: float = _SCENARIO.T
    """Episode length (s), a whole number of steps; the ``paper-arz`` scenario's 300 s."""
    scheme: str = _SCENARIO.fv_scheme
    """Finite-volume scheme (``hyperno.discretize.ARZ_SCHEMES``; the ``paper-arz`` scenario's,
    MUSCL, by default)."""
    u_max: float = 5.0
    """Bound of the action box, :math:`|U| \\le u_{max}` (m/s), below :math:`v^*` = 10 m/s
    so that the outlet speed stays positive."""
    control_cost: float = 1e-3
    """Weight :math:`\\alpha` of :math:`(U/v^*)^2 dt` in the reward (>= 0)."""
    blowup: float = 1e3
    """The episode terminates when the deviation exceeds ``blowup * (1 + D(0))`` (> 1), the
    rule of :func:`hyperno.simulate_arz`."""

    def __post_init__(self) -> None:
        err = EnvOptionError
        for name in ("rho_amplitude", "v_amplitude"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), low=0.0,
                                                      high=1.0, high_open=True, error=err))
        object.__setattr__(self, "noise", check_real("noise", self.noise, low=0.0, high=0.2,
                                                     high_open=True, error=err))
        object.__setattr__(self, "N", check_int("N", self.N, low=2, high=2000, error=err))
        object.__setattr__(self, "dt", check_positive("dt", self.dt, error=err))
        object.__setattr__(self, "T", check_positive("T", self.T, error=err))
        check_choice("scheme", self.scheme, ARZ_SCHEMES, error=err)
        self._check_cfl()
        v_star = float(_ARZ.v_star)
        object.__setattr__(self, "u_max", check_real("u_max", self.u_max, low=0.0, low_open=True,
                                                     high=v_star, high_open=True, error=err))
        object.__setattr__(self, "control_cost", check_positive(
            "control_cost", self.control_cost, allow_zero=True, error=err))
        object.__setattr__(self, "blowup", check_real("blowup", self.blowup, low=1.0,
                                                      low_open=True, error=err))

    def _check_cfl(self) -> None:
        """Refuse a ``dt`` past the scheme's CFL limit on the initial state (without noise)
        and at the equilibrium, before any work."""
        limit = ARZ_CFL_LIMITS[self.scheme]
        s = (np.arange(self.N) + 0.5) / self.N
        rho, v = _rho0(self, s, 0.0), _v0(self, s, 0.0)
        speed = max(abs(_ARZ.lam), abs(_ARZ.mu),  # the characteristic speeds at (rho*, v*)
                    float(arz_flux(_ARZ, rho, rho * (v + _ARZ.p(rho)))[2].max()))
        dx = _ARZ.length / self.N
        cfl = speed * self.dt / dx
        if cfl > limit:
            dt_max = _floor_3(limit * dx / speed)
            other = [f"scheme={s!r} (limit {ARZ_CFL_LIMITS[s]:g})" for s in ARZ_SCHEMES
                     if ARZ_CFL_LIMITS[s] > limit]
            raise EnvOptionError(
                f"dt = {self.dt:g} s gives CFL = {cfl:.3g} > {limit:g}, the limit of the "
                f"{self.scheme!r} scheme, on the initial state (rho_amplitude = "
                f"{self.rho_amplitude:g}, v_amplitude = {self.v_amplitude:g}: largest "
                f"characteristic speed {speed:.3g} m/s, dx = {dx:.3g} m with N = {self.N}); "
                f"use dt <= {dt_max:g} s"
                + "".join(f", {o}" for o in other) + ", or fewer cells.",
                name="dt", value=self.dt,
                allowed=f"dt <= {dt_max:g} s for scheme {self.scheme!r} at N = {self.N}")

    @property
    def n_steps(self) -> int:
        """Steps per episode, ``T / dt`` exactly (checked)."""
        return whole_steps(self.T, self.dt)


def _rho0(o: ARZOptions, s: NDArray[np.float64], noise: Any) -> NDArray[np.float64]:
    """The initial density (veh/m) at ``s = x / L``; ``noise`` relative, scalar or per cell."""
    return _ARZ.rho_star * (1 + o.rho_amplitude * np.sin(3 * np.pi * s)) * (1 + noise)


def _v0(o: ARZOptions, s: NDArray[np.float64], noise: Any) -> NDArray[np.float64]:
    """The initial speed (m/s) at ``s = x / L``; ``noise`` relative, scalar or per cell."""
    return float(_ARZ.v_star) * (1 - o.v_amplitude * np.sin(3 * np.pi * s)) * (1 + noise)


def _floor_3(x: float) -> float:
    """``x > 0`` rounded down to 3 significant digits (an allowed bound stays allowed)."""
    unit = 10.0 ** (math.floor(math.log10(x)) - 2)
    return math.floor(x / unit) * unit


class ARZEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """The ``paper-arz`` model as a gymnasium environment (see the module doc).

    Observation: ``(rho_1/rho* - 1, ..., rho_N/rho* - 1, v_1/v* - 1, ..., v_N/v* - 1)``,
    float32, shape ``(2N,)``. Action: ``U`` (m/s; Box of shape (1,), bounds ``+-u_max``);
    values outside are clipped, NaN or a wrong shape is an error. Episode: ``T/dt`` steps
    exactly (``truncated`` at the last one); ``terminated`` when the deviation passes the
    blow-up limit or the finite volumes fail (density positivity or CFL; ``info["failure"]``
    says which). ``info``: ``t`` (s), ``step``, ``deviation``, ``U``, ``blowup``, ``failure``.
    """

    metadata = {"render_modes": []}

    def __init__(self, **options: Any) -> None:
        super().__init__()
        self.options = make_options(ARZOptions, options, env_id=ENV_ID)
        o = self.options
        self.n_steps = o.n_steps
        self._times = step_times(self.n_steps, o.dt)  # info["t"] after each step (s)
        self.arz = _ARZ
        self.plant = ARZPlant(arz=_ARZ, N=o.N, scheme=o.scheme)
        self.dx = self.plant.dx
        self.x = self.plant.xc  # cell centres (m)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2 * o.N,),
                                                dtype=np.float32)
        self.action_space = gym.spaces.Box(-np.float32(o.u_max), np.float32(o.u_max), shape=(1,),
                                           dtype=np.float32)
        self._episode = o
        self._s = self.plant.reset(_ARZ.rho_star, float(_ARZ.v_star))
        self._k = 0
        self._dev = 0.0
        self._limit = np.inf
        self._done: bool | None = None

    def _observe(self) -> NDArray[np.float32]:
        a = self.arz
        return as_observation(np.concatenate([self._s.rho / a.rho_star - 1.0,
                                              self._s.v / float(a.v_star) - 1.0]))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode; ``options`` may set the amplitudes and the noise."""
        super().reset(seed=seed)
        self._episode = make_options(ARZOptions, options or {}, env_id=ENV_ID,
                                     per_episode=("rho_amplitude", "v_amplitude", "noise"),
                                     base=self.options)
        o = self._episode
        n_r, n_v = (o.noise * self.np_random.standard_normal((2, o.N)) if o.noise > 0
                    else (0.0, 0.0))

        try:
            self._s = self.plant.reset(lambda s: _rho0(o, s, n_r), lambda s: _v0(o, s, n_v))
        except ParameterError as exc:
            raise EnvOptionError(
                f"the initial state is not admissible ({exc}) with rho_amplitude = "
                f"{o.rho_amplitude:g}, v_amplitude = {o.v_amplitude:g}, noise = {o.noise:g}; "
                "use smaller amplitudes or noise.", name="noise", value=o.noise,
                allowed="a smaller amplitude or noise") from None
        self._k = 0
        self._dev = self.plant.size(self._s)
        self._limit = o.blowup * (1.0 + self._dev)
        self._done = False
        return self._observe(), {"t": 0.0, "step": 0, "deviation": self._dev, "U": 0.0,
                                 "blowup": False, "failure": None}

    def step(self, action: object) -> tuple[NDArray[np.float32], float, bool, bool,
                                            dict[str, Any]]:
        """Apply the outlet speed offset ``U = action`` (m/s) for one ``dt``."""
        require_running(self._done, ENV_ID)
        U = check_action(action, self.action_space)
        o = self._episode
        failure = None
        try:
            s = self.plant.step(self._s, U, o.dt, t=self._k * o.dt)
        except (PositivityLoss, CFLError) as exc:
            failure = str(exc)
        self._k += 1
        if failure is None:
            self._s = s
            dev = self.plant.size(s)
        else:
            dev = np.inf
        blowup = not (dev <= self._limit)
        if blowup:
            dev = self._limit
        reward = (-(dev - self._dev)
                  - o.control_cost * (U / float(self.arz.v_star)) ** 2 * o.dt)
        self._dev = dev
        truncated = self._k >= self.n_steps and not blowup
        self._done = blowup or truncated
        info = {"t": self._times[self._k], "step": self._k, "deviation": dev, "U": U,
                "blowup": blowup, "failure": failure}
        return self._observe(), float(reward), blowup, truncated, info

    @property
    def state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The current cells ``(rho, v)`` (veh/m, m/s), each shape (N,) (copies)."""
        return self._s.rho.copy(), self._s.v.copy()
