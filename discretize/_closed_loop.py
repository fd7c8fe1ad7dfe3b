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

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import Coefficient, Plant2x2, sample_coefficient

from ._goursat import check_grid_size
from ._identifier import AdaptationOptions, ClipCount, PassiveIdentifier
from ._kernels import KernelSolver
from ._results import SimulationResult
from ._transport import TransportScheme, explicit_step, get_scheme, trapezoid


class SimulationBlowUp(RuntimeError):
    """The simulated state left every sensible bound; the message gives the time and the norm.

    ``result`` holds what was recorded up to the blow-up (or None).
    """

    def __init__(self, message: str, result: object = None) -> None:
        super().__init__(message)
        self.result = result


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

    def __post_init__(self) -> None:
        if not (isinstance(self.kernel_every, int) and self.kernel_every >= 1):
            raise ValueError(f"kernel_every must be an integer >= 1; got {self.kernel_every!r}.")
        if not isinstance(self.options, AdaptationOptions):
            raise TypeError("options must be an AdaptationOptions.")


Controller = OpenLoop | Backstepping | AdaptiveBackstepping


def simulate(plant: Plant2x2, controller: Controller, *, T: float, dt: float, N: int,
             u0: Coefficient, m0: Coefficient, scheme: str = "upwind2",
             record_every: int = 1, delay: float = 0.0, blowup: float = 1e6,
             timings: dict | None = None) -> SimulationResult:
    """Simulate the 2x2 plant in closed loop.

    Parameters
    ----------
    plant : Plant2x2
        The true plant (its parameters are unknown to an adaptive controller).
    controller : OpenLoop, Backstepping or AdaptiveBackstepping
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
        :mod:`._identifier`), "kernel", "control" and "total".

    Returns
    -------
    SimulationResult

    Notes
    -----
    An adaptive step is a Strang splitting (see :mod:`hyperno.discretize._identifier`): the
    exact local flow of the identifier errors and estimates over ``dt/2`` (measurement held),
    an explicit step (forward Euler or RK4) of the plant, the identifier transport and the
    :math:`\\hat r` law, and the local flow over ``dt/2`` again; the two half flows between
    consecutive explicit steps use the same measurement and are taken as one flow over ``dt``.
    The kernels and ``U`` of a step are computed from the estimates the explicit step uses.
    Its stability limit is the transport CFL condition and
    :meth:`PassiveIdentifier.check_step`; the stiff identifier damping and update laws set none.
    Measured self-convergence: ``benchmarks/adaptive_convergence.py``.
    """
    t_start = time.perf_counter()
    clock = time.perf_counter
    tm: dict = timings if timings is not None else {}
    N, sch, n_steps, n_delay = check_run(N, scheme, T, dt, record_every, delay)
    check_controller(controller)
    dx = 1.0 / N
    lam, mu = plant.lam, plant.mu
    sch.check_cfl(max(lam, mu), dt, dx)
    x = np.arange(N + 1) / N
    c = plant.sample(x)
    c_u, c_m = c[[0, 2]], c[[1, 3]]  # the coefficients of u and of m in (u_t, m_t)
    r = plant.r
    adaptive = isinstance(controller, AdaptiveBackstepping)
    provider = resolve_provider(controller, lam, mu, N)
    ident = PassiveIdentifier(lam, mu, x, sch, controller.options) if adaptive else None
    if ident is not None:
        ident.check_step(dt)
    loop = "open" if isinstance(controller, OpenLoop) else "closed"

    def bc(s: dict, Uin: float) -> None:
        s["m"][-1] = Uin
        s["u"][0] = r * s["m"][0]
        if ident is not None:
            ident.apply_bc(s["id"], s["u"], s["m"], Uin)

    def rhs(s: dict) -> dict:
        t0 = clock()
        us, ms = s["u"], s["m"]
        react = reaction(us, ms)
        d = {"u": -lam * sch.d_right(us, dx) + react[0],
             "m": mu * sch.d_left(ms, dx) + react[1]}
        d["u"][0] = 0.0
        d["m"][-1] = 0.0
        t1 = clock()
        tm["plant"] = tm.get("plant", 0.0) + t1 - t0
        if ident is not None:
            d["id"] = ident.transport_rates(s["id"], us, ms, react)
            tm["identifier"] = tm.get("identifier", 0.0) + clock() - t1
        return d

    def axpy(s: dict, a: float, d: dict) -> dict:
        out = {k: s[k] + a * d[k] for k in ("u", "m")}
        if ident is not None:
            out["id"] = {k: s["id"][k] + a * d["id"][k] for k in d["id"]}
            out["id"]["ch"] = s["id"]["ch"]  # constant during the explicit step
        return out

    def control(s: dict, gain: tuple | None) -> float:
        if gain is None:
            return 0.0
        t0 = clock()
        a, b = (s["id"]["uh"], s["id"]["mh"]) if ident is not None else (s["u"], s["m"])
        U = trapezoid(gain[0] * a + gain[1] * b, dx)
        tm["control"] = tm.get("control", 0.0) + clock() - t0
        return U

    def reaction(us: NDArray[np.float64], ms: NDArray[np.float64]) -> NDArray[np.float64]:
        """The plant's reaction terms (c1 u + c2 m, c3 u + c4 m), shape (2, N+1)."""
        return c_u * us + c_m * ms

    def norm_of(s: dict) -> float:
        """The trapezoidal norm of :meth:`SimulationResult.norm` (written with dot products)."""
        us, ms = s["u"], s["m"]
        sq = us @ us + ms @ ms - 0.5 * (us[0] ** 2 + us[-1] ** 2 + ms[0] ** 2 + ms[-1] ** 2)
        return float(np.sqrt(dx * sq)) if sq >= 0 else float("nan")

    state: dict = {"u": sample_coefficient("u0", u0, x).copy(),
                   "m": sample_coefficient("m0", m0, x).copy()}
    if ident is not None:
        state["id"] = ident.initial_state(state["u"], state["m"])
    gain = provider.gains(c, r) if isinstance(controller, Backstepping) else None
    U_hist = deque([0.0] * (n_delay + 1), maxlen=n_delay + 1)
    rec = Recorder(adaptive)
    clips = ClipCount()
    norm0 = norm_of(state)  # the initial data, before the first boundary update
    initial = (state["u"].copy(), state["m"].copy())
    if ident is not None:
        id_initial = {k: (v.copy() if isinstance(v, np.ndarray) else v)
                      for k, v in state["id"].items()}
        # Strang splitting, with the local half steps of consecutive steps merged: a half
        # step here, a full one after each explicit step, a half one after the last
        t0 = clock()
        clips += ident.local_flow(state["id"], state["u"], state["m"], 0.5 * dt,
                                  reaction(state["u"], state["m"]))
        tm["update"] = tm.get("update", 0.0) + clock() - t0
    for n in range(n_steps + 1):
        t = n * dt
        record = n % record_every == 0 or n == n_steps
        id_rec = None
        if ident is not None:
            sid = state["id"]
            if record:  # exact at t = 0 and t = T, else half a local step ahead of t
                id_rec = id_initial if n == 0 else {
                    k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in sid.items()}
            if n % controller.kernel_every == 0:
                t0 = clock()
                # at t = 0 from the initial estimates, so that every recorded (c_hat, r_hat)
                # is the one its recorded gain was computed from
                est = id_initial if n == 0 else sid
                gain = provider.gains(est["ch"], est["rh"])
                tm["kernel"] = tm.get("kernel", 0.0) + clock() - t0
        U_hist.append(control(state, gain))
        U_app = U_hist[0]  # U(t - delay)
        bc(state, U_app)
        if n > 0:
            try:
                check_blowup(norm_of(state), norm0, blowup, t, loop=loop)
            except SimulationBlowUp as exc:
                exc.result = rec.result(x, controller.name, scheme, clips if ident else None)
                raise
        if record:
            if id_rec is not None:
                ident.apply_bc(id_rec, state["u"], state["m"], U_hist[-1])  # values at t
            us, ms = initial if n == 0 else (state["u"], state["m"])
            V1 = ident.lyapunov(id_rec, us, ms, c, r) if ident else None
            rec.add(t, us, ms, U_app, gain, id_rec if ident else None, V1)
        if n == n_steps:
            break
        if ident is not None:
            r_start, tau_start = sid["rh"], ident.r_tau(sid, state["u"], state["m"])
        state = explicit_step(
            state, rhs, axpy, dt, sch.stages,
            lambda s, g=gain, Ua=U_app: bc(s, control(s, g) if n_delay == 0 else Ua))
        if not np.isfinite(state["u"] @ state["u"] + state["m"] @ state["m"]):
            exc = SimulationBlowUp(blowup_message(float("nan"), norm0, blowup * (1 + norm0),
                                                  t + dt, loop))
            exc.result = rec.result(x, controller.name, scheme, clips if ident else None)
            raise exc
        if ident is not None:
            t0 = clock()
            sid = state["id"]
            clips += ident.clip_r(sid, r_start, tau_start)
            # boundary values that do not need U(t + dt), for the boundary nodes of the flow
            state["u"][0] = r * state["m"][0]
            ident.apply_bc(sid, state["u"], state["m"], sid["mh"][-1])
            h = dt if n + 1 < n_steps else 0.5 * dt
            clips += ident.local_flow(sid, state["u"], state["m"], h,
                                      reaction(state["u"], state["m"]))
            tm["update"] = tm.get("update", 0.0) + clock() - t0
    tm["total"] = tm.get("total", 0.0) + time.perf_counter() - t_start
    return rec.result(x, controller.name, scheme, clips if ident else None)


def check_run(N: int, scheme: str, T: float, dt: float, record_every: int, delay: float
              ) -> tuple[int, TransportScheme, int, int]:
    """Validate the run arguments; return ``(N, scheme, n_steps, n_delay)``."""
    N = check_grid_size(N)
    sch = get_scheme(scheme)
    for name, v in (("T", T), ("dt", dt), ("delay", delay)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise TypeError(f"{name} = {v!r} must be a number (int or float), "
                            f"not {type(v).__name__}.")
    for name, v in (("T", T), ("dt", dt)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v!r} is out of range; it must be finite and > 0.")
    if dt > T:
        raise ValueError(f"dt = {dt} is larger than T = {T}.")
    n_steps = int(round(T / dt))
    if abs(n_steps * dt - T) > 1e-9 * T:
        lo, hi = max(1, int(np.floor(T / dt))), int(np.ceil(T / dt))
        raise ValueError(f"T = {T} is not a whole number of steps dt = {dt} (T/dt = "
                         f"{T / dt:.6g}); use T = {lo * dt:.6g} or {hi * dt:.6g}, or a dt "
                         "that divides T.")
    if not (isinstance(record_every, int) and record_every >= 1):
        raise ValueError(f"record_every must be an integer >= 1; got {record_every!r}.")
    if not (np.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay = {delay!r} is out of range; it must be >= 0.")
    n_delay = int(round(delay / dt))
    if abs(n_delay * dt - delay) > 1e-9 * max(1.0, delay):
        raise ValueError(f"delay = {delay} must be a multiple of dt = {dt}.")
    return N, sch, n_steps, n_delay


def check_controller(controller: object) -> None:
    """Raise ``TypeError`` unless ``controller`` is one of the controllers."""
    if not isinstance(controller, (OpenLoop, Backstepping, AdaptiveBackstepping)):
        raise TypeError(f"controller must be OpenLoop, Backstepping or AdaptiveBackstepping; "
                        f"got {type(controller).__name__}.")


def resolve_provider(controller: Controller, lam: float, mu: float, N: int
                     ) -> KernelProvider | None:
    """The controller's kernel provider, defaulting to the exact compiled solver on the grid."""
    if isinstance(controller, OpenLoop):
        return None
    provider = controller.provider or ExactKernels.for_grid(lam, mu, N)
    if not isinstance(provider, KernelProvider):
        raise TypeError("provider must have a gains(c, r) method (see KernelProvider).")
    return provider


def blowup_message(norm: float, norm0: float, limit: float, t: float, loop: str,
                   quantity: str = "state norm") -> str:
    """The message of :class:`SimulationBlowUp`; ``loop`` is ``"open"`` or ``"closed"``."""
    return (f"the {quantity} reached {norm:.3g} at t = {t:.4g} s (initial {norm0:.3g}, "
            f"limit {limit:.3g}): the {loop} loop is unstable, or the scheme is "
            "(try another scheme or a smaller dt).")


def check_blowup(norm: float, norm0: float, blowup: float, t: float, *, loop: str = "closed",
                 quantity: str = "state norm") -> None:
    """Raise :class:`SimulationBlowUp` if ``norm`` is not finite or beyond
    ``blowup * (1 + norm0)``, where ``norm0`` is the value recorded at t = 0."""
    limit = blowup * (1.0 + norm0)
    if not np.isfinite(norm) or norm > limit:
        raise SimulationBlowUp(blowup_message(norm, norm0, limit, t, loop, quantity))


class Recorder:
    """Collects the recorded samples of a run."""

    def __init__(self, adaptive: bool) -> None:
        self.adaptive = adaptive
        self.data: dict[str, list] = {k: [] for k in ("t", "u", "m", "U", "uh", "mh", "ch", "rh",
                                                      "Ku1", "Km1", "V1")}

    def add(self, t: float, u: NDArray[np.float64], m: NDArray[np.float64], U: float,
            gain: tuple | None, ident: dict | None, V1: float | None) -> None:
        d = self.data
        d["t"].append(t)
        d["u"].append(np.array(u, copy=True))
        d["m"].append(np.array(m, copy=True))
        d["U"].append(U)
        if gain is not None:
            d["Ku1"].append(np.array(gain[0], copy=True))
            d["Km1"].append(np.array(gain[1], copy=True))
        if ident is not None:
            d["uh"].append(ident["uh"].copy())
            d["mh"].append(ident["mh"].copy())
            d["ch"].append(ident["ch"].copy())
            d["rh"].append(ident["rh"])
            d["V1"].append(V1)

    def result(self, x: NDArray[np.float64], controller: str, scheme: str,
               clips: ClipCount | None = None) -> SimulationResult:
        def arr(key: str) -> NDArray[np.float64] | None:
            return np.array(self.data[key]) if self.data[key] else None

        return SimulationResult(t=np.array(self.data["t"]), x=x, u=arr("u"), m=arr("m"),
                                U=arr("U"), controller=controller, scheme=scheme,
                                u_hat=arr("uh"), m_hat=arr("mh"), c_hat=arr("ch"),
                                r_hat=arr("rh"), Ku1=arr("Ku1"), Km1=arr("Km1"), V1=arr("V1"),
                                clips=clips)
