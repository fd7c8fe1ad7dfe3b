r"""The 2x2 closed loop of :func:`simulate` as generated C: many time steps per call.

The step Functions of :mod:`._casadi_step` are wrapped into one step over a packed state
``X`` (for the adaptive loop ``u, m, uh, mh, ch, rh``, the gains in use and the clip counts),
with the exact kernel scheme (:func:`build_kernel_functions`' gain Function) composed into the
same graph, and ``mapaccum``-ed over :data:`CHUNKS` steps. The libraries are compiled once per
``(lam, mu, N, scheme, kernel form)`` by :func:`hyperno.symbolic.compile_functions` (hash-keyed
disk cache); the plant's coefficients, ``r``, the adaptation options and ``dt`` are inputs.

:func:`simulate_compiled` (``simulate(..., backend="compiled")``) has :func:`simulate`'s
signature and returns the same :class:`SimulationResult` (same samples, same blow-up rule and
exception, same :class:`ClipCount`), to round-off (``tests/test_compiled_loop.py`` compares
them to 1e-10). It runs :data:`COMPILED_CONTROLLERS` only, without actuation delay; anything
else is a :class:`CompiledLoopError` before any work.
The clip counts are counts of threshold events and so can differ on long runs: an estimate that
one path puts exactly on its bound and the other 1e-14 inside it is held by the projection in
one and counted as a crossing in the other (paper-2x2, N = 20: equal counts up to t = 2 s,
74 against 84 crossings at t = 10 s, with every sample still equal to 6e-13).
A provider that offers its gain network (``provider.gain_network()``, an
:class:`~hyperno.symbolic.MLPSpec` or :class:`~hyperno.symbolic.ScaledMLPSpec`:
:class:`hyperno.learn.NetworkKernels` of the ``gain`` preset and of the ``scaled`` preset
without a coarse prior, the shipped ``paper-2x2-loop``) has the network written into the step
too (:func:`network_spec`; the arithmetic of ``hyperno codegen --model``, float64 on the
trained weights), and is told of its evaluations
after each chunk (``provider.record_calls``: its call and out-of-distribution counts, warning or
error, at most a chunk late). With ``on_ood="fallback"`` the provider offers no network (some
calls return the exact gains), so it is called from Python at each kernel update, as any other
kernel provider, with the rest of the step still in C.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_choice
from hyperno.symbolic import (
    Coefficient,
    MLPSpec,
    Plant2x2,
    ScaledMLPSpec,
    compile_functions,
    default_cache_dir,
    mlp_gain_function,
)
from hyperno.symbolic._network import WEIGHTS

from ..kernels._compiled import _Buffered, build_kernel_functions
from ..kernels._goursat import GoursatScheme
from ..kernels._solver import DET_LIMIT, KernelOverflowError
from ..loop._adaptive import AdaptiveBackstepping
from ..loop._controllers import (
    Backstepping,
    ExactKernels,
    OpenLoop,
    checked_gains,
    resolve_provider,
)
from ..loop._driver import blowup_message, check_controller, check_timing
from ..loop._failures import SimulationBlowUp
from ..loop._identifier import AdaptationOptions, ClipCount, PassiveIdentifier
from ..loop._loop_api import Controller, ControllerRecord, LoopContext, Measurement
from ..loop._results import Recorder, SimulationResult
from ..plants._plant_2x2 import Linear2x2Plant
from ._casadi_step import (
    ADAPTIVE_OUTPUTS,
    ADAPTIVE_STATE,
    StepLayout,
    adaptive_parameters,
    adaptive_step_function,
    plant_step_function,
)

CHUNKS: tuple[int, ...] = (256, 64, 16, 4, 1)
"""Steps per call of the compiled loop Functions (a run uses the largest that fit)."""

KINDS: tuple[str, ...] = ("plant-input", "plant-gains", "adaptive-exact", "adaptive-network",
                          "adaptive-gains")

NETWORK_WEIGHTS = "constant"
"""How the compiled loop writes a provider's gain network into its step: ``"constant"`` (the
weights in the C, one library per network) or ``"input"`` (read from the parameter vector, one
library per architecture); ``benchmarks/network_loop.py`` measures both."""

_NETWORKS: dict[str, MLPSpec | ScaledMLPSpec] = {}  # the networks by key(), for the builders


COMPILED_CONTROLLERS: tuple[type[Controller], ...] = (OpenLoop, Backstepping,
                                                     AdaptiveBackstepping)
"""The controller classes the compiled loop runs (exactly these: a subclass may change what a
step does, which the generated C would not see)."""


class CompiledLoopError(ParameterError):
    """A run that the compiled loop does not support: a delayed actuation, or a controller
    other than :data:`COMPILED_CONTROLLERS`; ``simulate(..., backend="numpy")`` runs it."""


# ---------------------------------------------------------------------------------------------
# packed layouts


@dataclass(frozen=True)
class _Layout:
    """Slices of the packed state ``X`` and of the per-step record ``Y``."""

    names: tuple[str, ...]
    sizes: tuple[int, ...]

    def slices(self) -> dict[str, slice]:
        out, o = {}, 0
        for nm, sz in zip(self.names, self.sizes, strict=True):
            out[nm] = slice(o, o + sz)
            o += sz
        return out

    @property
    def size(self) -> int:
        return sum(self.sizes)

    def split(self, v: ca.MX) -> dict[str, ca.MX]:
        return {nm: v[s] for nm, s in self.slices().items()}


def _layouts(kind: str, n: int) -> tuple[_Layout, _Layout, int, int]:
    """``(X layout, Y layout, per-step input size, parameter size)`` of a loop kind."""
    if kind.startswith("plant"):
        X = _Layout(("u", "m"), (n, n))
        Y = _Layout(("u_post", "m_post", "U", "norm", "fin"), (n, n, 1, 1, 1))
        n_s = 1 if kind == "plant-input" else 0
        n_p = 4 * n + 1 + (2 * n if kind == "plant-gains" else 0)
        return X, Y, n_s, n_p
    X = _Layout((*ADAPTIVE_STATE, "Ku", "Km", "crossings", "violations"),
                (n, n, n, n, 4 * n, 1, n, n, 1, 1))
    Y = _Layout(("u_post", "m_post", "uh_post", "mh_post", "ch", "rh", "U", "V1", "norm", "fin",
                 "crossings", "violations", "Ku", "Km"),
                (n, n, n, n, 4 * n, 1, 1, 1, 1, 1, 1, 1, n, n))
    n_s = 2 + (2 * n if kind == "adaptive-gains" else 0)  # (kernel flag, h) [+ gains]
    return X, Y, n_s, StepLayout(N=n - 1).n_params


def _loop_step(lam: float, mu: float, N: int, scheme: str, kind: str, form: str,
               net: str | None = None, weights: str = "constant") -> ca.Function:
    """One step over the packed state: ``(X, S, P, dt) -> (X_next, Y)``; ``net`` the key of
    the network (:data:`_NETWORKS`) of kind ``"adaptive-network"``, its weights appended to
    ``P`` for ``weights="input"``."""
    n = N + 1
    LX, LY, n_s, n_p = _layouts(kind, n)
    spec = _NETWORKS[net] if net is not None else None
    n_w = spec.n_weights if spec is not None and weights == "input" else 0
    X, P, dt = ca.MX.sym("X", LX.size), ca.MX.sym("P", n_p + n_w), ca.MX.sym("dt")
    S = ca.MX.sym("S", n_s)
    x = LX.split(X)
    if kind.startswith("plant"):
        control = kind.split("-")[1]
        f = plant_step_function(lam, mu, N, scheme=scheme, control=control)
        c, r = P[:4 * n], P[4 * n]
        mid = [S[0]] if control == "input" else [P[4 * n + 1:5 * n + 1], P[5 * n + 1:]]
        u_post, m_post, U, u, m = f.call([x["u"], x["m"], *mid, c, r, dt])
        sq = (ca.dot(u_post, u_post) + ca.dot(m_post, m_post)
              - 0.5 * (u_post[0] ** 2 + u_post[n - 1] ** 2 + m_post[0] ** 2 + m_post[n - 1] ** 2))
        Y = ca.vertcat(u_post, m_post, U, ca.sqrt((1.0 / N) * sq), ca.dot(u, u) + ca.dot(m, m))
        return ca.Function("loop_" + kind.replace("-", "_"), [X, S, P, dt], [ca.vertcat(u, m), Y])
    step = adaptive_step_function(lam, mu, N, scheme=scheme)
    flag, h = S[0], S[1]
    if kind in ("adaptive-exact", "adaptive-network"):
        ch = [x["ch"][i * n:(i + 1) * n] for i in range(4)]
        if spec is None:
            _, gain = build_kernel_functions(GoursatScheme(lam, mu, N, form))  # type: ignore[arg-type]
            args = [*ch, x["rh"]]
        else:
            gain = mlp_gain_function(spec, n, weights=weights)
            args = [*ch, x["rh"]] + ([P[n_p:]] if n_w else [])
        ins = [X, P] if n_w else [X]
        kernel = ca.Function("gain_of_state", ins, gain.call(args))
        new = kernel.call(ins)
        both = ca.if_else(flag, ca.vertcat(*new), ca.vertcat(x["Ku"], x["Km"]), True)
        Ku, Km = both[:n], both[n:]
    else:
        Ku, Km = S[2:2 + n], S[2 + n:]
    out = dict(zip(ADAPTIVE_OUTPUTS, step.call([*(x[k] for k in ADAPTIVE_STATE), Ku, Km, h, dt,
                                                 P[:n_p] if n_w else P]), strict=True))
    X_next = ca.vertcat(*(out[k] for k in ADAPTIVE_STATE), Ku, Km,
                        x["crossings"] + out["crossings"], x["violations"] + out["violations"])
    Y = ca.vertcat(out["u_post"], out["m_post"], out["uh_post"], out["mh_post"], x["ch"],
                   x["rh"], out["U"], out["V1"], out["norm"], out["fin"], x["crossings"],
                   x["violations"], Ku, Km)
    return ca.Function("loop_" + kind.replace("-", "_"), [X, S, P, dt], [X_next, Y])


def _chunked(step: ca.Function, K: int, name: str) -> ca.Function:
    """``K`` steps: ``(X0, S (n_s, K), P, dt) -> (X_K, Y (n_y, K))``."""
    acc = step.mapaccum(f"{name}_acc{K}", K)
    X0 = ca.MX.sym("X0", step.size1_in(0))
    S = ca.MX.sym("S", step.size1_in(1), K)
    P = ca.MX.sym("P", step.size1_in(2))
    dt = ca.MX.sym("dt")
    Xs, Y = acc.call([X0, S, ca.repmat(P, 1, K), ca.repmat(dt, 1, K)])
    return ca.Function(f"{name}_{K}", [X0, S, P, dt], [Xs[:, K - 1], Y],
                       ["X0", "S", "P", "dt"], ["X", "Y"])


@functools.lru_cache(maxsize=16)
def _loop_functions(lam: float, mu: float, N: int, scheme: str, kind: str, form: str,
                    cache_dir: str, net: str | None = None, weights: str = "constant"
                    ) -> dict[int, _Chunk]:
    step = _loop_step(lam, mu, N, scheme, kind, form, net, weights)
    name = f"hyperno_loop_{kind.replace('-', '_')}_N{N}"
    if net is not None:
        name += f"_{weights}"
    funcs = [_chunked(step, K, name) for K in CHUNKS]
    loaded, _ = compile_functions(funcs, name, cache_dir=cache_dir)
    return {K: _Chunk(loaded[f.name()]) for K, f in zip(CHUNKS, funcs, strict=True)}


def loop_functions(lam: float, mu: float, N: int, *, scheme: str = "upwind2",
                   kind: str = "adaptive-exact", kernel_form: str = "corrected",
                   network: MLPSpec | ScaledMLPSpec | None = None, weights: str | None = None
                   ) -> dict[int, _Chunk]:
    """The compiled loop Functions of one kind, by steps per call (:data:`CHUNKS`).

    Each is called as ``(X0, S, P, dt) -> (X, Y)``: packed state before the first step and after the
    last, per-step inputs ``S`` (a column per step) and the per-step records ``Y``.
    Built once per process and grid (compiled once per cache directory).
    Kind ``"adaptive-network"`` takes the gain ``network`` (:class:`~hyperno.symbolic.MLPSpec`
    or :class:`~hyperno.symbolic.ScaledMLPSpec`),
    written into the step with its ``weights`` as constants or, for ``"input"``, read from the
    end of ``P`` (:meth:`~hyperno.symbolic.MLPSpec.weight_vector`); default
    :data:`NETWORK_WEIGHTS`.
    """
    check_choice("kind", kind, KINDS)
    weights = check_choice("weights", weights or NETWORK_WEIGHTS, WEIGHTS)
    if (kind == "adaptive-network") != (network is not None):
        raise ParameterError("kind 'adaptive-network' takes a network and only it does.",
                             name="network", value=type(network).__name__,
                             allowed="an MLPSpec with kind = 'adaptive-network', else None")
    key = None
    if network is not None:
        key = network.key() if weights == "constant" else repr(network.shape_key())
        _NETWORKS.setdefault(key, network)
    return _loop_functions(float(lam), float(mu), int(N), scheme, kind, kernel_form,
                           str(default_cache_dir()), key, weights)


def network_spec(provider: object, N: int) -> MLPSpec | ScaledMLPSpec | None:
    """The gain network of ``provider`` if it offers one for ``N`` intervals (duck-typed: a
    ``gain_network()`` method returning an :class:`~hyperno.symbolic.MLPSpec` or
    :class:`~hyperno.symbolic.ScaledMLPSpec` that maps the estimates ``(c1..c4, r)`` to
    ``(Ku, Km)``, as :class:`hyperno.learn.NetworkKernels` of the ``gain`` preset and of the
    ``scaled`` preset without a coarse prior), else None."""
    get = getattr(provider, "gain_network", None)
    spec = get() if callable(get) else None
    n = N + 1
    if (isinstance(spec, MLPSpec | ScaledMLPSpec) and spec.n_in == 4 * n + 1
            and spec.n_out == 2 * n):
        return spec
    return None


# ---------------------------------------------------------------------------------------------
# the run


def _exact_form(provider: object, lam: float, mu: float, N: int,
                options: AdaptationOptions) -> str | None:
    """The kernel form if ``provider`` is the exact solver on this grid (composable into the
    compiled step), else None.

    Also None if the projection bounds admit estimates for which the solver's up-front overflow
    check (:meth:`KernelSolver.gain`) could fire: that check then stays in Python, per call."""
    if isinstance(provider, ExactKernels):
        s = provider.solver
        if s.N == N and float(s.lam) == float(lam) and float(s.mu) == float(mu):
            bound = s._det_bound(tuple(float(b) for b in options.c_bounds),  # type: ignore[arg-type]
                                 float(options.r_bound))
            if bound <= DET_LIMIT:
                return s.kernel_form
    return None


class _Chunk:
    """A compiled loop Function evaluated through its FunctionBuffer on numpy arrays.

    Its output buffers are bound once and reused, so one instance (they are cached per process
    by :func:`loop_functions`) must not be called from two threads at once."""

    def __init__(self, f: ca.Function) -> None:
        self.f = _Buffered(f)
        self.K = f.size2_in(1)
        self.X = np.empty(f.size1_out(0))
        self.Y = np.empty((self.K, f.size1_out(1)))  # column-major (n_y, K)
        self.f.bind([self.X, self.Y])

    def __call__(self, X0: NDArray[np.float64], S: NDArray[np.float64],
                 P: NDArray[np.float64], dt: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self.f([X0, np.ascontiguousarray(S.T), P, dt])
        return self.X.copy(), self.Y.T.copy()


def _run(funcs: dict[int, _Chunk], X0: NDArray[np.float64], n_total: int,
         inputs: Callable[[int, int], NDArray[np.float64]], P: NDArray[np.float64], dt: float,
         check: Callable[[NDArray[np.float64], int], bool], tm: dict
         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Run ``n_total`` steps in chunks; stop after a chunk for which ``check(Y, start)`` is
    False. Returns the final state and the records ``Y`` (n_y, steps run)."""
    X = np.array(X0, dtype=float)
    P = np.ascontiguousarray(P, dtype=float)
    dta = np.array([dt], dtype=float)
    Ys = []
    done = 0
    t0 = time.perf_counter()
    while done < n_total:
        K = next(k for k in CHUNKS if k <= n_total - done)
        X, Y = funcs[K](X, inputs(done, K), P, dta)
        Ys.append(Y)
        ok = check(Y, done)
        done += K
        if not ok:
            break
    tm["compiled"] = tm.get("compiled", 0.0) + time.perf_counter() - t0
    return X, np.hstack(Ys)


def _first_failure(norm: NDArray[np.float64], fin: NDArray[np.float64], limit: float,
                   n_steps: int, gains_ok: NDArray[np.bool_] | None = None, start: int = 0
                   ) -> tuple[int, str] | None:
    """The first step index ``j`` at which ``simulate`` would stop, and why: ``"fin"`` (the
    explicit step into ``j`` gave a non-finite state), ``"kernel"`` (non-finite gains at ``j``)
    or ``"norm"`` (the norm at ``j`` beyond the limit); None if the run is fine."""
    idx = start + np.arange(norm.size)
    events: list[tuple[int, int, str]] = []
    bad_fin = np.flatnonzero(~np.isfinite(fin) & (idx < n_steps))
    if bad_fin.size:
        events.append((int(idx[bad_fin[0]]) + 1, 0, "fin"))
    if gains_ok is not None:
        bad_k = np.flatnonzero(~gains_ok & (idx > 0))
        if bad_k.size:
            events.append((int(idx[bad_k[0]]), 1, "kernel"))
    bad_n = np.flatnonzero(~(norm <= limit) & (idx > 0))
    if bad_n.size:
        events.append((int(idx[bad_n[0]]), 2, "norm"))
    if not events:
        return None
    j, _, why = min(events)
    return j, why


def check_compiled(controller: object, delay: float, n_delay: int) -> None:
    """Raise unless the compiled loop runs ``controller`` with this ``delay``.

    Raises
    ------
    TypeError
        ``controller`` is not a :class:`~._loop_api.Controller`.
    CompiledLoopError
        A controller other than exactly one of :data:`COMPILED_CONTROLLERS` (e.g.
        :class:`~._controllers.HeldPolicy` or a user's subclass), or ``delay > 0``.
    """
    check_controller(controller)
    if type(controller) not in COMPILED_CONTROLLERS:
        names = ", ".join(cls.__name__ for cls in COMPILED_CONTROLLERS)
        label = getattr(controller, "name", None)
        raise CompiledLoopError(
            f"controller = {type(controller).__name__} (name {label!r}) is not "
            f"supported by the compiled loop, which runs exactly {names} (not subclasses: "
            "their steps are generated C); use simulate(..., backend='numpy') for it.",
            name="controller", value=controller, allowed=f"exactly one of {names}")
    if n_delay:
        raise CompiledLoopError(
            f"delay = {delay} s is not supported by the compiled loop (it holds no input "
            "history); use simulate(..., backend='numpy') for a delayed actuation, or delay = 0.",
            name="delay", value=delay, allowed="0 for the compiled loop")


def simulate_compiled(plant: Plant2x2, controller: Controller, *, T: float, dt: float, N: int,
                      u0: Coefficient, m0: Coefficient, scheme: str = "upwind2",
                      record_every: int = 1, delay: float = 0.0, blowup: float = 1e6,
                      timings: dict | None = None) -> SimulationResult:
    """:func:`simulate` with the whole step in generated C (same arguments, same result).

    The open loop and backstepping run the plant step; the adaptive controller runs the full
    adaptive step (identifier transport, exact local flow with projection, the
    :math:`\\hat r` law and its clip) with, for the exact kernels on the run's grid, the kernel
    scheme composed into the same C function, :data:`CHUNKS` steps per call, and likewise for
    a provider's gain network (:func:`network_spec`; evaluated in float64, so against a float32
    provider in the numpy loop the gains differ by float32 rounding). Any other
    :class:`KernelProvider` is called from Python at each kernel update.

    Parameters
    ----------
    As :func:`simulate` (which calls this for ``backend="compiled"``); ``controller`` must be
    exactly an :class:`OpenLoop`, :class:`Backstepping` or :class:`AdaptiveBackstepping`
    (:data:`COMPILED_CONTROLLERS`), and ``delay`` must be 0 (the compiled loop holds no input
    history).
    ``timings``, if given, accumulates "build" (graph, C generation and compilation or cache
    load), "compiled" (time in the compiled calls), "kernel" (Python provider calls) and
    "total" (s).

    Returns
    -------
    SimulationResult
        As :func:`simulate`'s, to round-off.

    Raises
    ------
    SimulationBlowUp, KernelOverflowError
        As :func:`simulate`.
    CompiledLoopError
        For ``delay > 0`` or another controller (see :func:`check_compiled`), before any work.

    Notes
    -----
    After an adaptive run ``controller.clips`` holds the run's :class:`ClipCount`, as after
    the numpy loop; the controller's other run state (identifier, gains) is not set.
    """
    t_start = time.perf_counter()
    tm: dict = timings if timings is not None else {}
    p = Linear2x2Plant(model=plant, N=N, scheme=scheme)  # checks plant, N and scheme
    n_steps, n_delay = check_timing(T, dt, record_every, delay)
    check_compiled(controller, delay, n_delay)
    p.check_step(dt)
    N, x, sch = p.N, p.x, p.transport
    n = N + 1
    lam, mu, r = plant.lam, plant.mu, plant.r
    c = plant.sample(x)
    ctx = LoopContext(x=x, model=plant, scheme=sch, dt=dt, stage_coupled=True, timings=tm)
    adaptive = isinstance(controller, AdaptiveBackstepping)
    if adaptive:
        controller.check_step(ctx)
    provider = (None if isinstance(controller, OpenLoop)
                else resolve_provider(controller.provider, ctx))  # type: ignore[attr-defined]
    ident = PassiveIdentifier(lam, mu, x, sch, controller.options) if adaptive else None
    loop = "open" if controller.open_loop else "closed"
    state = p.reset(u0, m0)
    u_init, m_init = state.u, state.m
    norm0 = p.size(state)
    limit = blowup * (1.0 + norm0)
    n_total = n_steps + 1  # the last step only records its boundary values
    rec_idx = np.array([k for k in range(n_total) if k % record_every == 0 or k == n_steps])

    def finish(result: SimulationResult, fail: tuple[int, str] | None,
               norm: NDArray[np.float64]) -> SimulationResult:
        """Raise the blow-up ``fail`` (first failing step, why) with ``result``, or return it;
        ``norm`` the recorded norms by step."""
        if fail:
            j, why = fail
            size = float("nan") if why == "fin" else float(norm[j])
            raise SimulationBlowUp(blowup_message(size, norm0, limit, j * dt, loop), result)
        tm["total"] = tm.get("total", 0.0) + time.perf_counter() - t_start
        return result

    if not adaptive:
        kind = "plant-input" if isinstance(controller, OpenLoop) else "plant-gains"
        P = [c.ravel(), [r]]
        gain = None
        if isinstance(controller, Backstepping):
            t0 = time.perf_counter()
            Ku, Km = checked_gains(provider, c, r)  # type: ignore[arg-type]
            tm["kernel"] = tm.get("kernel", 0.0) + time.perf_counter() - t0
            gain = (np.asarray(Ku, dtype=float), np.asarray(Km, dtype=float))
            P += [gain[0], gain[1]]
        t0 = time.perf_counter()
        funcs = loop_functions(lam, mu, N, scheme=scheme, kind=kind)
        tm["build"] = tm.get("build", 0.0) + time.perf_counter() - t0
        _, LY, n_s, _ = _layouts(kind, n)
        ys = LY.slices()

        def check(Y: NDArray[np.float64], start: int) -> bool:
            return _first_failure(Y[ys["norm"]][0], Y[ys["fin"]][0], limit, n_steps,
                                  start=start) is None

        X, Y = _run(funcs, np.concatenate([u_init, m_init]), n_total,
                    lambda a, K: np.zeros((n_s, K)), np.concatenate(P), dt, check, tm)
        fail = _first_failure(Y[ys["norm"]][0], Y[ys["fin"]][0], limit, n_steps)
        stop = fail[0] if fail else n_total
        rec = Recorder()
        for k in rec_idx[rec_idx < stop]:
            us, ms = (u_init, m_init) if k == 0 else (Y[ys["u_post"], k], Y[ys["m_post"], k])
            rec.add(k * dt, Measurement(us, ms), float(Y[ys["U"], k][0]),
                    ControllerRecord(gain=gain), {})
        result = rec.result(x, controller.name, p.label(sch.name), None, dt)
        return finish(result, fail, Y[ys["norm"]][0])

    # adaptive
    assert ident is not None
    st = ident.initial_state(u_init, m_init)
    id_initial = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in st.items()}
    react0 = c[[0, 2]] * u_init + c[[1, 3]] * m_init
    clips0 = ident.local_flow(st, u_init, m_init, 0.5 * dt, react0)
    form = _exact_form(provider, lam, mu, N, controller.options)
    net = network_spec(provider, N) if form is None else None
    t0 = time.perf_counter()
    if net is not None:  # the first gains in the arithmetic of the generated step too
        g = net.evaluate(np.concatenate([id_initial["ch"].ravel(), [id_initial["rh"]]]))
        Ku0, Km0 = g[:n], g[n:]
        _record_calls(provider, id_initial["ch"][None], np.array([id_initial["rh"]]))
    else:
        Ku0, Km0 = checked_gains(provider, id_initial["ch"],  # type: ignore[arg-type]
                                 id_initial["rh"])
    tm["kernel"] = tm.get("kernel", 0.0) + time.perf_counter() - t0
    kind = ("adaptive-exact" if form is not None else
            "adaptive-network" if net is not None else "adaptive-gains")
    t0 = time.perf_counter()
    funcs = loop_functions(lam, mu, N, scheme=scheme, kind=kind, kernel_form=form or "corrected",
                           network=net)
    tm["build"] = tm.get("build", 0.0) + time.perf_counter() - t0
    LX, LY, n_s, _ = _layouts(kind, n)
    xs, ys = LX.slices(), LY.slices()
    X0 = np.concatenate([u_init, m_init, st["uh"], st["mh"], st["ch"].ravel(), [st["rh"]],
                         np.asarray(Ku0, float), np.asarray(Km0, float),
                         [clips0.crossings, clips0.violations]])
    P = adaptive_parameters(c, r, ident)
    if net is not None and NETWORK_WEIGHTS == "input":
        P = np.concatenate([P, net.weight_vector()])
    every = controller.kernel_every

    def step_inputs(a: int, K: int) -> NDArray[np.float64]:
        k = np.arange(a, a + K)
        S = np.empty((2, K))
        S[0] = (k % every == 0) & (k > 0)
        S[1] = np.where(k + 1 == n_steps, 0.5 * dt, dt)
        return S

    def gains_ok(Y: NDArray[np.float64]) -> NDArray[np.bool_]:
        return np.isfinite(Y[ys["Ku"]]).all(axis=0) & np.isfinite(Y[ys["Km"]]).all(axis=0)

    def check(Y: NDArray[np.float64], start: int) -> bool:
        fail = _first_failure(Y[ys["norm"]][0], Y[ys["fin"]][0], limit, n_steps, gains_ok(Y),
                              start=start)
        if net is not None:  # the network's evaluations in this chunk, to the provider
            k = start + np.arange(Y.shape[1])
            upd = np.flatnonzero((k % every == 0) & (k > 0) & (k <= (fail[0] if fail else k[-1])))
            if upd.size:
                _record_calls(provider, Y[ys["ch"]][:, upd].T.reshape(-1, 4, n),
                              Y[ys["rh"]][0, upd])
        return fail is None

    if kind != "adaptive-gains":
        X, Y = _run(funcs, X0, n_total, step_inputs, P, dt, check, tm)
    else:
        X, Y = _run_with_provider(funcs[1], X0, n_total, step_inputs, P, dt, check, tm,
                                  provider, xs, n)  # type: ignore[arg-type]
    fail = _first_failure(Y[ys["norm"]][0], Y[ys["fin"]][0], limit, n_steps, gains_ok(Y))
    stop = fail[0] if fail else n_total
    if fail and fail[1] == "kernel":
        j = fail[0]
        raise KernelOverflowError(
            f"the kernels computed at t = {j * dt:.4g} s from the estimates are not finite "
            f"(max |c_hat| = {np.abs(Y[ys['ch'], j]).max():.3g}, r_hat = "
            f"{Y[ys['rh'], j][0]:.3g}); use smaller projection bounds or a finer grid.")
    rec = Recorder()
    for k in rec_idx[rec_idx < stop]:
        U_k = float(Y[ys["U"], k][0])
        gain = (Y[ys["Ku"], k], Y[ys["Km"], k])
        if k == 0:
            id_rec = id_initial
            ident.apply_bc(id_rec, Y[ys["u_post"], 0], Y[ys["m_post"], 0], U_k)
            y_rec, V1 = Measurement(u_init, m_init), ident.lyapunov(id_rec, u_init, m_init, c, r)
        else:
            id_rec = {"uh": Y[ys["uh_post"], k], "mh": Y[ys["mh_post"], k],
                      "ch": Y[ys["ch"], k].reshape(4, n), "rh": float(Y[ys["rh"], k][0])}
            y_rec, V1 = Measurement(Y[ys["u_post"], k], Y[ys["m_post"], k]), float(
                Y[ys["V1"], k][0])
        rec.add(k * dt, y_rec, U_k,
                ControllerRecord(gain=gain, u_hat=id_rec["uh"].copy(), m_hat=id_rec["mh"].copy(),
                                 c_hat=id_rec["ch"].copy(), r_hat=id_rec["rh"], V1=V1), {})
    last = min(stop, n_total - 1) if fail else n_total - 1
    if fail and fail[1] == "fin":
        last = fail[0] - 1
    clips = ClipCount(crossings=int(Y[ys["crossings"], last][0]),
                      violations=int(Y[ys["violations"], last][0]))
    controller.clips = clips  # as after a numpy run
    result = rec.result(x, controller.name, p.label(sch.name), clips, dt)
    return finish(result, fail, Y[ys["norm"]][0])


def _record_calls(provider: object, c: NDArray[np.float64], r: NDArray[np.float64]) -> None:
    """Tell ``provider`` of the evaluations of its network at ``c`` (B, 4, n), ``r`` (B,) made
    in the generated step, if it keeps count (``record_calls``)."""
    record = getattr(provider, "record_calls", None)
    if callable(record):
        record(c, r)


def _run_with_provider(f1: _Chunk, X0: NDArray[np.float64], n_total: int,
                       inputs: Callable[[int, int], NDArray[np.float64]],
                       P: NDArray[np.float64], dt: float,
                       check: Callable[[NDArray[np.float64], int], bool], tm: dict,
                       provider: object, xs: dict[str, slice], n: int
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The adaptive loop one compiled step per call, the gains from ``provider`` in Python."""
    X = np.array(X0, dtype=float)
    gain = (X[xs["Ku"]], X[xs["Km"]])
    P = np.ascontiguousarray(P, dtype=float)
    dta = np.array([dt], dtype=float)
    Ys = []
    for k in range(n_total):
        S = inputs(k, 1)[:, 0]
        if S[0]:
            t0 = time.perf_counter()
            Ku, Km = checked_gains(provider,  # type: ignore[arg-type]
                                   X[xs["ch"]].reshape(4, n), float(X[xs["rh"]][0]))
            tm["kernel"] = tm.get("kernel", 0.0) + time.perf_counter() - t0
            gain = (np.asarray(Ku, dtype=float), np.asarray(Km, dtype=float))
        t0 = time.perf_counter()
        X, Y = f1(X, np.concatenate([S, gain[0], gain[1]])[:, None], P, dta)
        tm["compiled"] = tm.get("compiled", 0.0) + time.perf_counter() - t0
        Ys.append(Y)
        if not check(Y, k):
            break
    return X, np.hstack(Ys)
