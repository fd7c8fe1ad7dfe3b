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


def per_step(N: int, net, repeat: int) -> dict[str, float]:
    """us per step of a 256-step chunk, kernel update at every step (``k``) or never (``0``),
    for the exact kernels and the network (weights constant / input)."""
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
    if N <= INPUT_MAX_N:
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


def monitored_run(T: float, repeat: int, epochs: int, every: int = 10) -> dict:
    """The whole N = 20 run of :func:`whole_run` with the network (compiled backend, the
    network inside the generated step) against the same network wrapped in
    ``MonitoredKernels(every=10)``: the compiled backend calls any provider without a
    ``gain_network()`` from Python at each kernel update (the monitor, and through it the
    network in torch), with a fresh margin at every check (``margin_every=1``) and with
    ``margin_every=50, margin_travel=0.05`` (the setting of ``benchmarks/margin_adaptive.py``);
    CPU time, and the monitor's largest difference from the numpy backend. (The shipped
    ``paper-2x2-loop`` is a ``scaled`` model, which the generated step cannot hold.)"""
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
