"""The gain network inside the compiled adaptive step: where it pays (issue 21, section 1).

``python benchmarks/network_loop.py`` measures, in one run, on the paper-2x2 adaptive loop:

* per adaptive step, at N = 20, 100, 400, the compiled step with the exact kernel scheme against
  the compiled step with a ``gain``-preset network (width 64, depth 3, trained briefly on the
  paper family: the timing does not depend on its accuracy), the network's weights written as
  constants and read from the parameter vector (the latter at N = 20 only,
  :data:`INPUT_MAX_N`): a chunk of 256 steps from a mid-transient
  state, with the kernel update at every step and without one; the difference is the kernel's
  share;
* the kernel alone, per call, outside the loop (the exact solver's compiled gains and the
  network's C), at the same grids;
* the shipped loop model ``paper-2x2-loop`` (``scaled`` preset, linear prior) in the whole run
  at N = 20 (:func:`shipped_run`): exact compiled, the model inside the compiled step, the
  model called from Python, per step in one run; its build with an empty cache; its share of
  a step;
* ``MonitoredKernels(every=10)`` around the network in the compiled backend at N = 20 (called
  from Python at each kernel update), against the network compiled alone (:func:`monitored_run`);
* the whole run ``simulate(..., backend="compiled")`` at N = 20 (T = 4 s, r estimated) with the
  exact kernels and with the network (a model trained for the run, as in
  ``tests/test_provider.py``), in CPU time, and its largest difference from the numpy backend
  with the same network evaluated in float64 (``NetworkKernels(backend="float64")``).

Times are the best of ``--repeat`` interleaved repetitions, in CPU time of this process (the VM
is shared). ``--smoke``: N = 20 only, a short run, for CI.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from datetime import date

import numpy as np
import torch

from hyperno import AdaptationOptions, AdaptiveBackstepping, paper_2x2_plant, simulate
from hyperno._scenarios import PAPER_SIGMA
from hyperno.discretize import PassiveIdentifier, adaptive_parameters
from hyperno.discretize.compiled._compiled_loop import CHUNKS, loop_functions
from hyperno.discretize.plants._transport import get_scheme
from hyperno.learn._deeponet import GainNetConfig
from hyperno.learn._provider import NetworkKernels
from hyperno.learn._train import TrainOptions, sample_paper_family, train

TARGET = 0.6
INPUT_MAX_N = 20
"""Largest grid at which the weights-as-input variant is built: its C reads every weight
column as a slice of the input (13 MB of library at N = 20, 2.6x slower there), so it is
measured where it is cheapest to build only."""
FIELDS = ("u", "m", "U", "u_hat", "m_hat", "c_hat", "r_hat", "Ku1", "Km1", "V1")


def model(N: int, draws: int, epochs: int, width: int = 64, depth: int = 3,
          r_range: tuple[float, float] | None = None):
    data = sample_paper_family(draws, N, rng=np.random.default_rng(0), sigma=PAPER_SIGMA,
                               **({"r_range": r_range} if r_range else {}))
    return train(config=GainNetConfig(N=N, width=width, depth=depth, n_basis=8), data=data,
                 options=TrainOptions(epochs=epochs, batch_size=32, lr=1e-2, lr_final=1e-4),
                 progress=False).model


def interleaved(fns: list, repeat: int) -> list[float]:
    """Best CPU seconds of each ``fn()``, the functions taking turns."""
    best = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.process_time()
            fn()
            best[i] = min(best[i], time.process_time() - t0)
    return best


def per_step(N: int, net, repeat: int, inputs: bool = True) -> dict[str, float]:
    """us per step of a 256-step chunk, kernel update at every step (``k``) or never (``0``),
    for the exact kernels and the network (weights constant / input; input only with
    ``inputs`` and N <= :data:`INPUT_MAX_N`)."""
    plant = paper_2x2_plant()
    n = N + 1
    x = np.arange(n) / N
    opt = AdaptationOptions(c_bounds=(3.0,) * 4, r_bound=6.0)
    ident = PassiveIdentifier(1.0, 1.0, x, get_scheme("upwind2"), opt)
    P0 = adaptive_parameters(plant.sample(x), plant.r, ident)
    spec = NetworkKernels(net).gain_network()
    variants = {"exact": (loop_functions(1.0, 1.0, N), P0),
                "net-const": (loop_functions(1.0, 1.0, N, kind="adaptive-network", network=spec,
                                             weights="constant"), P0)}
    if inputs and N <= INPUT_MAX_N:
        variants["net-input"] = (loop_functions(1.0, 1.0, N, kind="adaptive-network",
                                                network=spec, weights="input"),
                                 np.concatenate([P0, spec.weight_vector()]))
    K = CHUNKS[0]
    dt = np.array([0.005])
    calls, names = [], []
    for name, (funcs, P) in variants.items():
        chunk = funcs[K]
        X = np.zeros(chunk.X.size)
        X[:n], X[n:2 * n] = np.sin(2 * np.pi * x), x
        X[4 * n:8 * n] = plant.sample(x).ravel()
        X[8 * n] = 1.0
        S = np.zeros((2, K))
        S[0], S[1] = 1.0, dt[0]
        X, _ = chunk(X, S, P, dt)  # a realistic state: 256 steps into the transient
        for flag in (1.0, 0.0):
            Sf = S.copy()
            Sf[0] = flag
            calls.append(lambda c=chunk, X=X, S=Sf, P=P: c(X, S, P, dt))
            names.append(f"{name}-{'k' if flag else '0'}")
    t = interleaved(calls, repeat)
    return {nm: 1e6 * v / K for nm, v in zip(names, t, strict=True)}


def kernel_alone(N: int, net, repeat: int) -> tuple[float, float]:
    """us per call of the kernel alone, outside the loop: the exact solver's compiled gains
    (``KernelSolver.gain``) and the network's C (``hyperno codegen --model``'s Function, through
    the same buffered call)."""
    from hyperno import KernelSolver
    from hyperno.discretize.kernels._compiled import _Buffered
    from hyperno.learn._export import network_gain_function
    from hyperno.symbolic import compile_functions

    plant = paper_2x2_plant()
    x = np.arange(N + 1) / N
    c, r = plant.sample(x), plant.r
    solver = KernelSolver(1.0, 1.0, N)
    f = network_gain_function(net, name=f"bench_net_N{N}")
    g = _Buffered(compile_functions([f], f"bench_net_N{N}")[0][f.name()])
    outs = [np.empty(N + 1), np.empty(N + 1)]
    g.bind(outs)
    args = [np.ascontiguousarray(c[k]) for k in range(4)] + [np.array([r])]
    solver.gain(c, r)
    t = interleaved([lambda: solver.gain(c, r), lambda: g(args)], repeat * 20)
    return 1e6 * t[0], 1e6 * t[1]


def run_setup(T: float, epochs: int) -> tuple:
    """The whole N = 20 run's plant, network (width 64, depth 3, trained on r in [-0.5, 6.5]),
    adaptation options (r estimated) and ``simulate`` keywords."""
    N = 20
    x = np.arange(N + 1) / N
    plant = paper_2x2_plant()
    net = model(N, 400, epochs, width=64, depth=3, r_range=(-0.5, 6.5))
    opt = AdaptationOptions(c_bounds=(3.0,) * 4, r_bound=6.0, c_hat0=tuple(plant.sample(x)),
                            adapt=(False,) * 4 + (True,))
    kw = dict(T=T, dt=0.005, N=N, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x,
              record_every=20)
    return plant, net, opt, kw


def whole_run(T: float, repeat: int, epochs: int) -> dict:
    plant, net, opt, kw = run_setup(T, epochs)
    exact = AdaptiveBackstepping(options=opt)
    prov = NetworkKernels(net, on_ood="count")
    network = AdaptiveBackstepping(options=opt, provider=prov)
    for c in (exact, network):
        simulate(plant, c, backend="compiled", **{**kw, "T": 0.05})  # compile / load
    te, tn = interleaved([lambda: simulate(plant, exact, backend="compiled", **kw),
                          lambda: simulate(plant, network, backend="compiled", **kw)], repeat)
    ref = simulate(plant, AdaptiveBackstepping(options=opt, provider=NetworkKernels(
        net, backend="float64", on_ood="count")), **kw)
    got = simulate(plant, network, backend="compiled", **kw)
    diff = max(float(np.max(np.abs(getattr(ref, f) - getattr(got, f)))) for f in FIELDS)
    steps = round(T / 0.005) + 1
    return {"exact": 1e6 * te / steps, "net": 1e6 * tn / steps, "diff": diff,
            "ood": prov.ood_count}


class _PythonCalled:
    """A provider that hides its network's spec: the compiled backend calls ``gains`` from
    Python at each kernel update (the path of any provider without ``gain_network()``)."""

    def __init__(self, prov: NetworkKernels) -> None:
        self.prov = prov
        self.N = prov.N

    def gains(self, c, r):
        return self.prov.gains(c, r)


def shipped_run(T: float, repeat: int) -> dict:
    """The shipped loop model ``paper-2x2-loop`` (the ``scaled`` preset with the linear prior)
    on paper-2x2 with the scenario's adaptation (all five estimates adapted from zero, its
    projection box), N = 20, ``u0 = sin(2 pi x)``: the whole compiled run with the exact
    kernels, with the model inside the generated step, and with the model called from Python
    (torch, float32) at each kernel update, CPU us per step in one interleaved run; the build
    of the model's step with an empty cache (wall and CPU s); the model's share of a step
    (:func:`per_step`'s 256-step chunk with and without the kernel update at every step); the
    largest difference from the numpy backend with the model in float64."""
    import tempfile

    from hyperno import SCENARIOS
    from hyperno.learn import pretrained

    N = 20
    plant = paper_2x2_plant()
    a = SCENARIOS["paper-2x2"]().adaptation
    box = (a.c_bounds, a.r_bound)
    x = np.arange(N + 1) / N
    kw = dict(T=T, dt=0.005, N=N, u0=np.sin(2 * np.pi * x), m0=x, record_every=20)
    net = pretrained("paper-2x2-loop").model

    def prov(**k):
        return NetworkKernels(net, on_ood="count", box=box, **k)

    def run(p, backend="compiled"):
        return simulate(plant, AdaptiveBackstepping(options=a, provider=p), backend=backend,
                        **kw)

    old = os.environ.get("HYPERNO_CACHE_DIR")
    with tempfile.TemporaryDirectory() as tmp:  # the build with an empty cache
        os.environ["HYPERNO_CACHE_DIR"] = tmp
        try:
            tm: dict = {}
            w0, c0 = time.perf_counter(), time.process_time()
            simulate(plant, AdaptiveBackstepping(options=a, provider=prov()),
                     backend="compiled", timings=tm, **{**kw, "T": 0.05})
            build = (time.perf_counter() - w0, time.process_time() - c0, tm.get("build", 0.0))
        finally:
            if old is None:
                os.environ.pop("HYPERNO_CACHE_DIR")
            else:
                os.environ["HYPERNO_CACHE_DIR"] = old
    exact = AdaptiveBackstepping(options=a)
    simulate(plant, exact, backend="compiled", **{**kw, "T": 0.05})  # compile / load
    run(prov())  # into this process's cache (the default cache directory)
    p_c, p_py = prov(), _PythonCalled(prov())  # built once (the fold and the spec cached)
    t = interleaved([lambda: simulate(plant, exact, backend="compiled", **kw),
                     lambda: run(p_c), lambda: run(p_py)], repeat)
    p_got = prov()
    got = run(p_got)
    ref = run(prov(backend="float64"), "numpy")
    diff = max(float(np.max(np.abs(getattr(ref, f) - getattr(got, f)))) for f in FIELDS)
    steps = round(T / 0.005) + 1
    share = per_step(N, net, repeat, inputs=False)
    return {"exact": 1e6 * t[0] / steps, "net": 1e6 * t[1] / steps,
            "python": 1e6 * t[2] / steps, "build": build, "diff": diff,
            "ood": p_got.ood_count, "calls": p_got.calls, "share": share}


def monitored_run(T: float, repeat: int, epochs: int, every: int = 10) -> dict:
    """The whole N = 20 run of :func:`whole_run` with the network (compiled backend, the
    network inside the generated step) against the same network wrapped in
    ``MonitoredKernels(every=10)``: the compiled backend calls any provider without a
    ``gain_network()`` from Python at each kernel update (the monitor, and through it the
    network in torch), with a fresh margin at every check (``margin_every=1``) and with
    ``margin_every=50, margin_travel=0.05`` (the setting of ``benchmarks/margin_adaptive.py``);
    CPU time, and the monitor's largest difference from the numpy backend."""
    from hyperno.verify import MonitoredKernels

    N = 20
    plant, net, opt, kw = run_setup(T, epochs)
    settings = {"margin_every=1": {}, "margin_every=50, travel 0.05":
                {"margin_every": 50, "margin_travel": 0.05}}

    def run(prov, backend="compiled"):
        return simulate(plant, AdaptiveBackstepping(options=opt, provider=prov),
                        backend=backend, **kw)

    def monitor(opts):
        return MonitoredKernels(NetworkKernels(net, on_ood="count"), every=every, N=N,
                                **opts)

    run(NetworkKernels(net, on_ood="count"))  # compile / load
    fns = [lambda: run(NetworkKernels(net, on_ood="count"))]
    fns += [lambda o=o: run(monitor(o)) for o in settings.values()]
    t = interleaved(fns, repeat)
    steps = round(T / 0.005) + 1
    out = {"net": 1e6 * t[0] / steps}
    for (name, o), ti in zip(settings.items(), t[1:], strict=True):
        mon_c, mon_n = monitor(o), monitor(o)
        a, b = run(mon_c, "compiled"), run(mon_n, "numpy")
        diff = max(float(np.max(np.abs(getattr(a, f) - getattr(b, f)))) for f in FIELDS)
        out[name] = (1e6 * ti / steps, diff, mon_c.record.checks, mon_c.record.fallbacks,
                     len(mon_c.record.bound))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 100, 400],
                    help="grids of the per-step table (the loop compiled at each)")
    ap.add_argument("--kernel-sizes", type=int, nargs="+", default=[20, 100, 400],
                    help="grids of the kernel-alone table")
    args = ap.parse_args()
    torch.set_num_threads(1)
    sizes, T, epochs = ([20], 0.5, 5) if args.smoke else (args.sizes, 4.0, 25)
    ksizes = [20] if args.smoke else args.kernel_sizes
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# network in the compiled adaptive step, {date.today()}, "
          f"{platform.processor() or platform.machine()}, load {load:.1f}"
          + (" (smoke)" if args.smoke else ""))
    r = whole_run(T, args.repeat, epochs)
    ratio = r["net"] / r["exact"]
    verdict = "met" if ratio <= TARGET else "MISSED"
    print(f"\nwhole run, N = 20, T = {T:g} s: exact compiled {r['exact']:.1f} us/step, network "
          f"compiled {r['net']:.1f} us/step, ratio {ratio:.2f}x (target <= {TARGET}: {verdict}); "
          f"max diff from the numpy backend (float64 network) {r['diff']:.1e}; "
          f"{r['ood']} out-of-distribution calls")
    sh = shipped_run(T, args.repeat)
    k_us = sh["share"]["net-const-k"] - sh["share"]["net-const-0"]
    e_us = sh["share"]["exact-k"] - sh["share"]["exact-0"]
    print(f"\nshipped paper-2x2-loop (scaled, linear prior), N = 20, T = {T:g} s, the "
          f"scenario's adaptation from zero estimates:\n")
    print("| loop | us/step | / exact compiled |")
    print("|---|---|---|")
    for name, key in (("exact kernels, compiled", "exact"),
                      ("paper-2x2-loop in the compiled step", "net"),
                      ("paper-2x2-loop called from Python (torch)", "python")):
        print(f"| {name} | {sh[key]:.1f} | {sh[key] / sh['exact']:.2f}x |")
    bw, bc, bt = sh["build"]
    print(f"\nbuild of its step with an empty cache: {bw:.1f} s wall, {bc:.1f} s CPU of this "
          f"process (simulate's 'build' timing {bt:.1f} s; gcc runs in a child process); "
          f"the model's cost inside the compiled step: {k_us:.1f} us per kernel update (exact "
          f"kernel scheme: {e_us:.1f} us); max diff from the numpy backend (float64 model) "
          f"{sh['diff']:.1e}; {sh['calls']} model calls, {sh['ood']} out of distribution")
    mon = monitored_run(T, max(1, args.repeat // 2), epochs)
    print(f"\nMonitoredKernels(every=10) in the compiled backend, N = 20, T = {T:g} s "
          f"(network compiled alone: {mon['net']:.1f} us/step):\n")
    print("| monitor | us/step | / network compiled | gain calls | checks | fallbacks "
          "| max diff from numpy backend |")
    print("|---|---|---|---|---|---|---|")
    for name, v in mon.items():
        if name != "net":
            us, diff, checks, fbs, calls = v
            print(f"| {name} | {us:.1f} | {us / mon['net']:.1f}x | {calls} | {checks} | {fbs} "
                  f"| {diff:.1e} |")
    nets = {N: model(N, 40 if args.smoke else 100, 1) for N in sorted({*sizes, *ksizes})}
    print("\n| N | exact compiled gains us/call | network C us/call | network / exact |")
    print("|---|---|---|---|")
    for N in ksizes:
        e, g = kernel_alone(N, nets[N], args.repeat)
        print(f"| {N} | {e:.1f} | {g:.1f} | {g / e:.2f}x |")
    print("\nper adaptive step (a 256-step chunk):\n")
    print("| N | exact: step us | exact: kernel us (share) | net const: step us | net const: "
          "kernel us (share) | net input: step us | net input: kernel us | net const / exact |")
    print("|---|---|---|---|---|---|---|---|")
    for N in sizes:
        net = nets[N]
        t = per_step(N, net, args.repeat)

        def cell(v: str, t: dict = t) -> str:
            k = t[f"{v}-k"] - t[f"{v}-0"]
            return f"{t[f'{v}-k']:.1f} | {k:.1f} ({k / t[f'{v}-k']:.0%})"

        inp = (f"{t['net-input-k']:.1f} | {t['net-input-k'] - t['net-input-0']:.1f}"
               if "net-input-k" in t else "- | -")
        print(f"| {N} | {cell('exact')} | {cell('net-const')} | {inp} | "
              f"{t['net-const-k'] / t['exact-k']:.2f}x |")


if __name__ == "__main__":
    main()
