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

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import Coefficient, Plant2x2, sample_coefficient

from ._kernels import KernelSolver
from ._transport import get_scheme, trapezoid


class SimulationBlowUp(RuntimeError):
    """The simulated state left every sensible bound; the message gives the time and the norm."""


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


@dataclass(frozen=True, kw_only=True)
class AdaptationOptions:
    """Design gains, bounds and initial estimates of the identifier and the update laws."""

    weight: float = 1.0
    """Lyapunov weight :math:`\\gamma_w` of :math:`e^{\\mp\\gamma_w x}` in the update laws."""
    gains: tuple[float, float, float, float, float] = (5.0, 5.0, 5.0, 5.0, 5.0)
    """Update gains :math:`\\gamma_1 .. \\gamma_5` for :math:`\\hat c_1 .. \\hat c_4, \\hat r`."""
    identifier_gain: float = 1.0
    """:math:`\\rho_I > 0` of the identifier's damping term."""
    c_bounds: tuple[float, float, float, float] = (5.0, 5.0, 5.0, 5.0)
    """Bounds :math:`\\bar c_i` of the projection (must exceed the true sup norms)."""
    r_bound: float = 10.0
    """Bound :math:`\\bar r` of the projection."""
    c_hat0: tuple[Coefficient, Coefficient, Coefficient, Coefficient] = (0.0, 0.0, 0.0, 0.0)
    """Initial estimates :math:`\\hat c_i(x, 0)`."""
    r_hat0: float = 0.0
    """Initial estimate :math:`\\hat r(0)`."""
    adapt: tuple[bool, bool, bool, bool, bool] = (True, True, True, True, True)
    """Which of ``c1 .. c4, r`` are estimated; the others stay at their initial estimate."""

    def __post_init__(self) -> None:
        def positive(name: str, v: float) -> None:
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is out of range; it must be finite and > 0.")

        positive("weight", self.weight)
        positive("identifier_gain", self.identifier_gain)
        positive("r_bound", self.r_bound)
        if len(self.gains) != 5 or len(self.c_bounds) != 4 or len(self.adapt) != 5:
            raise ValueError("gains needs 5 values, c_bounds 4 and adapt 5.")
        for i, g in enumerate(self.gains):
            positive(f"gains[{i}]", g)
        for i, b in enumerate(self.c_bounds):
            positive(f"c_bounds[{i}]", b)
        if abs(self.r_hat0) > self.r_bound:
            raise ValueError(f"r_hat0 = {self.r_hat0} exceeds r_bound = {self.r_bound}.")


@dataclass(frozen=True)
class OpenLoop:
    """U(t) = 0."""

    name: str = "open-loop"


@dataclass(frozen=True)
class Backstepping:
    """Non-adaptive backstepping with the true parameters (the kernels are solved once)."""

    provider: KernelProvider | None = None
    name: str = "backstepping"


@dataclass(frozen=True)
class AdaptiveBackstepping:
    """Adaptive backstepping (paper eq. U_exact): kernels from the estimates at every step."""

    provider: KernelProvider | None = None
    options: AdaptationOptions = field(default_factory=AdaptationOptions)
    kernel_every: int = 1
    """Recompute the kernels every this many time steps."""
    name: str = "adaptive"


Controller = OpenLoop | Backstepping | AdaptiveBackstepping


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """A closed-loop run, recorded every ``record_every`` steps.

    Attributes
    ----------
    t : (n_t,) s
    x : (N+1,) grid of [0, 1]
    u, m : (n_t, N+1) plant states
    U : (n_t,) control input applied at ``t``
    u_hat, m_hat : (n_t, N+1) identifier states (adaptive runs; else None)
    c_hat : (n_t, 4, N+1) estimates of c1..c4 (adaptive runs; else None)
    r_hat : (n_t,) estimate of r (adaptive runs; else None)
    Ku1, Km1 : (n_t, N+1) gains K(1, xi, t) used (closed-loop runs; else None)
    V1 : (n_t,) identifier Lyapunov functional, paper eq. (V_1) (adaptive runs; else None)
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    m: NDArray[np.float64]
    U: NDArray[np.float64]
    controller: str
    scheme: str
    u_hat: NDArray[np.float64] | None = None
    m_hat: NDArray[np.float64] | None = None
    c_hat: NDArray[np.float64] | None = None
    r_hat: NDArray[np.float64] | None = None
    Ku1: NDArray[np.float64] | None = None
    Km1: NDArray[np.float64] | None = None
    V1: NDArray[np.float64] | None = None

    def norm(self) -> NDArray[np.float64]:
        """:math:`(\\int_0^1 u^2 + m^2 dx)^{1/2}` over time, shape (n_t,)."""
        dx = self.x[1] - self.x[0]
        return np.sqrt(np.array([trapezoid(a**2 + b**2, dx) for a, b in zip(self.u, self.m,
                                                                              strict=True)]))


def _proj(tau: NDArray[np.float64], hat: NDArray[np.float64], bound: float
          ) -> NDArray[np.float64]:
    """Projection operator: zero where |hat| >= bound and hat * tau >= 0, else tau."""
    return np.where((np.abs(hat) >= bound) & (hat * tau >= 0), 0.0, tau)


def _damp(state: dict, rho: float, dt: float, dx: float) -> None:
    """Exact flow of the identifier's damping :math:`e_t = -\rho_I \|\varpi\|^2 e` over ``dt``
    (Lie splitting), stable for any state size."""
    w2 = trapezoid(state["u"] ** 2 + state["m"] ** 2, dx)
    decay = np.exp(-rho * w2 * dt)
    state["uh"] = state["u"] - decay * (state["u"] - state["uh"])
    state["mh"] = state["m"] - decay * (state["m"] - state["mh"])


def _as_profile(name: str, value: Coefficient | Callable, x: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    return sample_coefficient(name, value, x)


def simulate(plant: Plant2x2, controller: Controller, *, T: float, dt: float, N: int,
             u0: Coefficient, m0: Coefficient, scheme: str = "upwind2",
             record_every: int = 1, delay: float = 0.0, blowup: float = 1e6) -> SimulationResult:
    """Simulate the 2x2 plant in closed loop.

    Parameters
    ----------
    plant : Plant2x2
        The true plant (its parameters are unknown to an adaptive controller).
    controller : OpenLoop, Backstepping or AdaptiveBackstepping
    T, dt : float
        Horizon and time step (s).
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
        Stop with :class:`SimulationBlowUp` when the state norm exceeds ``blowup`` times
        (1 + its initial value).

    Returns
    -------
    SimulationResult
    """
    from ._goursat import check_grid_size

    N = check_grid_size(N)
    sch = get_scheme(scheme)
    for name, v in (("T", T), ("dt", dt)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v!r} is out of range; it must be finite and > 0.")
    if dt > T:
        raise ValueError(f"dt = {dt} is larger than T = {T}.")
    if not (isinstance(record_every, int) and record_every >= 1):
        raise ValueError(f"record_every must be an integer >= 1; got {record_every!r}.")
    if not (np.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay = {delay!r} is out of range; it must be >= 0.")
    n_delay = int(round(delay / dt))
    if abs(n_delay * dt - delay) > 1e-9 * max(1.0, delay):
        raise ValueError(f"delay = {delay} must be a multiple of dt = {dt}.")
    if not isinstance(controller, (OpenLoop, Backstepping, AdaptiveBackstepping)):
        raise TypeError(f"controller must be OpenLoop, Backstepping or AdaptiveBackstepping; "
                        f"got {type(controller).__name__}.")
    dx = 1.0 / N
    lam, mu = plant.lam, plant.mu
    sch.check_cfl(max(lam, mu), dt, dx)
    x = np.arange(N + 1) / N
    c = plant.sample(x)
    r = plant.r
    n_steps = int(round(T / dt))

    adaptive = isinstance(controller, AdaptiveBackstepping)
    provider = getattr(controller, "provider", None)
    if not isinstance(controller, OpenLoop) and provider is None:
        provider = ExactKernels.for_grid(lam, mu, N)
    if provider is not None and not isinstance(provider, KernelProvider):
        raise TypeError("provider must have a gains(c, r) method (see KernelProvider).")

    u = _as_profile("u0", u0, x).copy()
    m = _as_profile("m0", m0, x).copy()
    if adaptive:
        opt = controller.options
        ch = np.stack([_as_profile(f"c_hat0[{i}]", v, x) for i, v in enumerate(opt.c_hat0)])
        rh = float(opt.r_hat0)
        bounds = np.array(opt.c_bounds)
        if np.any(np.abs(ch).max(axis=1) > bounds):
            raise ValueError("c_hat0 violates c_bounds: the initial estimates must lie within "
                             "the projection bounds.")
        g = np.array(opt.gains)
        mask = np.array(opt.adapt, dtype=float)
        ew_minus, ew_plus = np.exp(-opt.weight * x), np.exp(opt.weight * x)
        uh, mh = np.zeros_like(u), np.zeros_like(m)
    gains = provider.gains(c, r) if isinstance(controller, Backstepping) else None

    def control(state: dict, gain: tuple | None) -> float:
        if gain is None:
            return 0.0
        a, b = (state["uh"], state["mh"]) if adaptive else (state["u"], state["m"])
        return trapezoid(gain[0] * a + gain[1] * b, dx)

    def apply_bc(state: dict, Uin: float) -> None:
        state["m"][-1] = Uin
        state["u"][0] = r * state["m"][0]
        if adaptive:
            m_0 = state["m"][0]
            state["mh"][-1] = Uin
            state["uh"][0] = (state["rh"] * m_0 + state["u"][0] * m_0**2) / (1 + m_0**2)

    def rhs(state: dict) -> dict:
        us, ms = state["u"], state["m"]
        d = {"u": -lam * sch.d_right(us, dx) + c[0] * us + c[1] * ms,
             "m": mu * sch.d_left(ms, dx) + c[2] * us + c[3] * ms}
        d["u"][0] = 0.0
        d["m"][-1] = 0.0
        if adaptive:
            uhs, mhs, chs = state["uh"], state["mh"], state["ch"]
            e1, e2 = us - uhs, ms - mhs
            # The damping rho_I e ||w||^2 is stiff for large states; it is applied exactly after
            # each step (see _damp), so it is not part of the explicit right-hand side.
            d["uh"] = -lam * sch.d_right(uhs, dx) + chs[0] * us + chs[1] * ms
            d["mh"] = mu * sch.d_left(mhs, dx) + chs[2] * us + chs[3] * ms
            d["uh"][0] = 0.0
            d["mh"][-1] = 0.0
            taus = np.stack([g[0] * ew_minus * e1 * us, g[1] * ew_minus * e1 * ms,
                             g[2] * ew_plus * e2 * us, g[3] * ew_plus * e2 * ms])
            d["ch"] = mask[:4, None] * _proj(taus, chs, bounds[:, None])
            tau_r = g[4] * e1[0] * ms[0]
            d["rh"] = mask[4] * float(_proj(np.array(tau_r), np.array(state["rh"]),
                                            opt.r_bound))
        return d

    state: dict = {"u": u, "m": m}
    if adaptive:
        state.update(uh=uh, mh=mh, ch=ch, rh=rh)
    U_hist = [0.0] * (n_delay + 1)

    rec: dict[str, list] = {k: [] for k in ("t", "u", "m", "U", "uh", "mh", "ch", "rh", "Ku1",
                                            "Km1", "V1")}

    def V1(state: dict) -> float:
        e1, e2 = state["u"] - state["uh"], state["m"] - state["mh"]
        val = trapezoid(ew_minus * e1**2, dx) + trapezoid(ew_plus * e2**2, dx)
        for i in range(4):
            if opt.adapt[i]:
                val += trapezoid((c[i] - state["ch"][i]) ** 2, dx) / g[i]
        if opt.adapt[4]:
            val += lam / (2 * g[4]) * (r - state["rh"]) ** 2
        return val

    def record(t: float, Uapp: float, gain: tuple | None) -> None:
        rec["t"].append(t)
        rec["u"].append(state["u"].copy())
        rec["m"].append(state["m"].copy())
        rec["U"].append(Uapp)
        if gain is not None:
            rec["Ku1"].append(np.array(gain[0], copy=True))
            rec["Km1"].append(np.array(gain[1], copy=True))
        if adaptive:
            rec["uh"].append(state["uh"].copy())
            rec["mh"].append(state["mh"].copy())
            rec["ch"].append(state["ch"].copy())
            rec["rh"].append(state["rh"])
            rec["V1"].append(V1(state))

    norm0 = np.sqrt(trapezoid(u**2 + m**2, dx))
    limit = blowup * (1.0 + norm0)
    gain = gains
    for n in range(n_steps + 1):
        t = n * dt
        if adaptive and n % controller.kernel_every == 0:
            gain = provider.gains(state["ch"], state["rh"])
        U_now = control(state, gain)
        U_hist.append(U_now)
        U_app = U_hist[-1 - n_delay]
        apply_bc(state, U_app)
        if n % record_every == 0 or n == n_steps:
            record(t, U_app, gain)
        if n == n_steps:
            break
        if sch.stages == 1:
            d = rhs(state)
            state = {k: state[k] + dt * d[k] for k in state}
        else:
            k1 = rhs(state)
            stages = [k1]
            for a in (0.5, 0.5, 1.0):
                s = {k: state[k] + a * dt * stages[-1][k] for k in state}
                apply_bc(s, control(s, gain) if n_delay == 0 else U_app)
                stages.append(rhs(s))
            state = {k: state[k] + dt / 6 * (stages[0][k] + 2 * stages[1][k] + 2 * stages[2][k]
                                              + stages[3][k]) for k in state}
        if adaptive:
            _damp(state, opt.identifier_gain, dt, dx)
            # discrete projection: keep the estimates inside their bounds
            np.clip(state["ch"], -bounds[:, None], bounds[:, None], out=state["ch"])
            state["rh"] = float(np.clip(state["rh"], -opt.r_bound, opt.r_bound))
        nrm = np.sqrt(trapezoid(state["u"] ** 2 + state["m"] ** 2, dx))
        if not np.isfinite(nrm) or nrm > limit:
            raise SimulationBlowUp(
                f"the state norm reached {nrm:.3g} at t = {t + dt:.4g} s (initial norm "
                f"{norm0:.3g}, limit {limit:.3g}); the closed loop is unstable or the scheme is "
                f"(try scheme='upwind1' or a smaller dt)."
            )

    def arr(key: str) -> NDArray[np.float64] | None:
        return np.array(rec[key]) if rec[key] else None

    return SimulationResult(t=np.array(rec["t"]), x=x, u=arr("u"), m=arr("m"), U=arr("U"),
                            controller=controller.name, scheme=scheme, u_hat=arr("uh"),
                            m_hat=arr("mh"), c_hat=arr("ch"), r_hat=arr("rh"), Ku1=arr("Ku1"),
                            Km1=arr("Km1"), V1=arr("V1"))
