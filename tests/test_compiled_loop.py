"""The compiled closed loop (discretize/compiled/_compiled_loop.py) against the numpy
``simulate``: the
same samples to 1e-10, the same ClipCount, the same blow-up; and the SX local flow against
the numpy one."""

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest

from hyperno import (
    SCENARIOS,
    AdaptationOptions,
    AdaptiveBackstepping,
    Backstepping,
    OpenLoop,
    SimulationBlowUp,
    simulate,
)
from hyperno._validation import HypernoError, ParameterError
from hyperno.discretize import (
    LOOP_BACKENDS,
    CompiledLoopError,
    ExactKernels,
    HeldPolicy,
    simulate_compiled,
)
from hyperno.discretize.compiled._casadi_step import damped_flow_sx
from hyperno.discretize.loop._identifier import damped_flow

FIELDS = ("t", "u", "m", "U", "u_hat", "m_hat", "c_hat", "r_hat", "Ku1", "Km1", "V1")
N = 10


def compare(a, b, tol: float = 1e-10) -> dict:
    """Max abs difference per field; the two results must hold the same fields and shapes."""
    errs = {}
    for f in FIELDS:
        A, B = getattr(a, f), getattr(b, f)
        assert (A is None) == (B is None), f
        if A is None:
            continue
        assert A.shape == B.shape, (f, A.shape, B.shape)
        errs[f] = float(np.max(np.abs(A - B)))
    assert max(errs.values()) <= tol, errs
    assert a.clips == b.clips
    assert (a.controller, a.scheme, a.dt) == (b.controller, b.scheme, b.dt)
    assert a.dt is not None
    return errs


def run_both(ctrl, scheme: str, T: float = 0.5, record_every: int = 3, **kw):
    sc = SCENARIOS["paper-2x2"]()
    args = dict(T=T, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, scheme=scheme,
                record_every=record_every, **kw)
    return simulate(sc.plant, ctrl, **args), simulate(sc.plant, ctrl, backend="compiled", **args)


@pytest.mark.parametrize("scheme", ["upwind2", "upwind1"])
@pytest.mark.parametrize("which", ["open-loop", "backstepping", "adaptive"])
def test_compiled_loop_matches_numpy(scheme: str, which: str) -> None:
    """Open loop, backstepping and adaptive backstepping on paper-2x2: every recorded sample
    equal to the numpy loop to 1e-10 (measured: <= 1e-13), and the same ClipCount, which is
    not trivially zero."""
    sc = SCENARIOS["paper-2x2"]()
    ctrl = {"open-loop": OpenLoop(), "backstepping": Backstepping(),
            "adaptive": AdaptiveBackstepping(options=sc.adaptation)}[which]
    a = simulate(sc.plant, ctrl, T=0.5, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, scheme=scheme,
                 record_every=3)
    clips_numpy = getattr(ctrl, "clips", None)
    b = simulate(sc.plant, ctrl, T=0.5, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, scheme=scheme,
                 record_every=3, backend="compiled")
    compare(a, b)
    assert b.dt == sc.dt
    if which == "adaptive":
        assert a.clips.crossings > 0
        assert ctrl.clips == clips_numpy == b.clips  # the controller's record of the last run
        assert a.t.size == b.t.size == 35  # 100 steps, every 3rd and the last


@dataclass(frozen=True)
class WrappedExact:
    """A provider that is not an ExactKernels: the compiled loop must call it from Python."""

    inner: ExactKernels
    calls: list

    def gains(self, c, r):
        self.calls.append(float(r))
        return self.inner.gains(c, r)


def test_compiled_loop_other_provider_and_kernel_every() -> None:
    """A provider other than ExactKernels is called once per kernel update (kernel_every = 3)
    and gives the numpy result to 1e-10; so does the composed kernel with kernel_every = 3 and
    an identifier started at the measured state."""
    calls: list = []
    prov = WrappedExact(ExactKernels.for_grid(1.0, 1.0, N), calls)
    opt = AdaptationOptions(c_bounds=(1.5, 1.5, 3.0, 1.5), r_bound=6.0,
                            identifier_init="measured")
    a, b = run_both(AdaptiveBackstepping(provider=prov, options=opt, kernel_every=3),
                    "upwind2", T=0.1, record_every=1)
    compare(a, b)
    n_steps = 20
    updates = len(range(0, n_steps + 1, 3))
    assert len(calls) == 2 * updates  # numpy, then compiled (its first from Python as well)
    a, b = run_both(AdaptiveBackstepping(options=opt, kernel_every=3), "upwind2", T=0.1,
                    record_every=1)
    compare(a, b)
    assert np.array_equal(b.Ku1[1], b.Ku1[2]) and not np.array_equal(b.Ku1[3], b.Ku1[2])


@pytest.mark.parametrize("which", ["open-loop", "adaptive"])
def test_compiled_loop_blowup_as_numpy(which: str) -> None:
    """The open-loop unstable plant with a small blow-up factor: both loops stop at the same
    time with the same message and the same partial result."""
    sc = SCENARIOS["paper-2x2"]()
    ctrl = OpenLoop() if which == "open-loop" else AdaptiveBackstepping(options=sc.adaptation)
    excs = []
    for backend in LOOP_BACKENDS:
        with pytest.raises(SimulationBlowUp) as info:
            simulate(sc.plant, ctrl, T=2.0, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, blowup=1.2,
                     record_every=1, backend=backend)
        excs.append(info.value)
    assert str(excs[0]) == str(excs[1])
    assert "t = " in str(excs[0])
    compare(excs[0].result, excs[1].result)


def test_compiled_loop_rejects_delay_and_bad_input() -> None:
    sc = SCENARIOS["paper-2x2"]()
    kw = dict(T=0.1, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0)
    with pytest.raises(CompiledLoopError, match="delay = 0.01"):
        simulate_compiled(sc.plant, Backstepping(), delay=0.01, **kw)
    with pytest.raises(ValueError, match="not a whole number of steps"):
        simulate_compiled(sc.plant, OpenLoop(), **{**kw, "T": 0.0125})
    with pytest.raises(TypeError, match="controller must be"):
        simulate_compiled(sc.plant, "adaptive", **kw)


class MyBackstepping(Backstepping):
    """A user's subclass: it may change what a step does, so the compiled loop refuses it."""

    def control(self, y):
        return 2.0 * super().control(y)


@pytest.mark.parametrize("ctrl", [HeldPolicy(lambda obs: 0.0), MyBackstepping()],
                         ids=["HeldPolicy", "subclass"])
def test_compiled_backend_rejects_other_controllers(ctrl) -> None:
    """A controller the compiled loop does not run: a CompiledLoopError (a ParameterError)
    naming the controller and the numpy backend; the numpy backend runs it."""
    sc = SCENARIOS["paper-2x2"]()
    kw = dict(T=0.1, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0)
    with pytest.raises(CompiledLoopError) as info:
        simulate(sc.plant, ctrl, backend="compiled", **kw)
    err = info.value
    assert isinstance(err, ParameterError) and isinstance(err, HypernoError)
    assert err.name == "controller" and err.value is ctrl
    assert type(ctrl).__name__ in str(err) and "backend='numpy'" in str(err)
    assert "AdaptiveBackstepping" in str(err)
    res = simulate(sc.plant, ctrl, **kw)  # numpy backend: fine
    assert res.t.size == 21 and np.all(np.isfinite(res.u))


def test_simulate_backend_choice() -> None:
    """An unknown backend: a ParameterError naming it and listing the choices, before any
    work (a bad plant is not even looked at)."""
    assert LOOP_BACKENDS == ("numpy", "compiled")
    sc = SCENARIOS["paper-2x2"]()
    with pytest.raises(ParameterError, match="backend = 'C' is out of range; allowed: one of "
                       "'numpy', 'compiled'") as info:
        simulate("not a plant", OpenLoop(), T=0.1, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0,
                 backend="C")
    assert info.value.name == "backend"
    with pytest.raises(CompiledLoopError, match="delay = 0.01"):
        simulate(sc.plant, Backstepping(), T=0.1, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0,
                 delay=0.01, backend="compiled")


def test_damped_flow_sx_matches_numpy() -> None:
    """The real-arithmetic SX flow against the complex numpy one, over- and under-damped,
    near the double root and k = 0 (relative 1e-12; measured 4e-14)."""
    rng = np.random.default_rng(0)
    n = 300
    e0, q0 = rng.normal(size=n), 10 * rng.normal(size=n)
    om2 = np.abs(rng.normal(size=n)) * 10.0 ** rng.uniform(-14, 7, size=n)
    om2[:10] = 0.0
    E0, Q0, W2 = (ca.SX.sym(s, n) for s in "eqo")
    K, H = ca.SX.sym("k"), ca.SX.sym("h")
    f = ca.Function("flow", [E0, Q0, W2, K, H], list(damped_flow_sx(E0, Q0, K, W2, H)))
    for k in (0.0, 1e-9, 0.3, 30.0, 2000.0):
        for h in (1e-7, 0.005, 0.02):
            e_sx, E_sx = (np.array(v).ravel() for v in f(e0, q0, om2, k, h))
            e_np, E_np = damped_flow(e0, q0, k, om2, h)
            assert np.max(np.abs(e_sx - e_np) / (1 + np.abs(e_np))) < 1e-12, (k, h)
            assert np.max(np.abs(E_sx - E_np) / (h + np.abs(E_np))) < 1e-12, (k, h)


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["upwind2", "upwind1"])
def test_compiled_adaptive_matches_numpy_n20(scheme: str) -> None:
    """The benchmark grid (N = 20), 2 s of the paper-2x2 transient: 1e-10."""
    sc = SCENARIOS["paper-2x2"]()
    ctrl = AdaptiveBackstepping(options=sc.adaptation)
    args = dict(T=2.0, dt=sc.dt, N=20, u0=sc.u0, m0=sc.m0, scheme=scheme, record_every=10)
    compare(simulate(sc.plant, ctrl, **args), simulate_compiled(sc.plant, ctrl, **args))


@pytest.mark.slow
def test_compiled_loop_unequal_speeds() -> None:
    """lam != mu (the kernel stencil and the CFL change with lam/mu): backstepping and
    adaptive backstepping equal to the numpy loop to 1e-10."""
    from hyperno import Plant2x2

    plant = Plant2x2(lam=1.5, mu=0.75, c1=0.5, c3=lambda x: np.sin(1 - 5 * x) + 1, r=1.5)
    opt = AdaptationOptions(c_bounds=(1.0, 0.5, 3.0, 0.5), r_bound=3.0)
    for ctrl in (Backstepping(), AdaptiveBackstepping(options=opt)):
        args = dict(T=0.4, dt=0.01, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                    m0=lambda x: x, record_every=4)
        compare(simulate(plant, ctrl, **args), simulate_compiled(plant, ctrl, **args))
