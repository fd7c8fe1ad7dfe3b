"""Compiled closed loop: the numpy ``simulate`` and ``simulate_compiled`` in one run.

``python benchmarks/compiled_loop.py`` runs the paper-2x2 adaptive loop (kernels recomputed
by the exact solver at every step) at N = 20 and N = 40 for 10 s, both paths, and prints the
cost per adaptive step, the ratio, the largest difference of the recorded samples, and the
split of the compiled step into the kernel and the rest (the compiled chunk timed with and
without the kernel update). ``--smoke`` runs 0.5 s at N = 20 only, for CI. Each path is run
once to compile or load (that first call's wall time is printed: with an empty
``$HYPERNO_CACHE_DIR`` it is the compile), then timed: best of ``--repeat`` in CPU time of this
process (the VM is shared), and one run of the compiled path in wall-clock time. ``--N``
chooses the grids.
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import date

import numpy as np

from hyperno import SCENARIOS, AdaptiveBackstepping, simulate
from hyperno.discretize import (
    CHUNKS,
    PassiveIdentifier,
    adaptive_parameters,
    get_scheme,
    loop_functions,
    simulate_compiled,
)

TARGET_US = 40.0
FIELDS = ("u", "m", "U", "u_hat", "m_hat", "c_hat", "r_hat", "Ku1", "Km1", "V1")


def best(fn, repeat: int) -> tuple[float, object]:
    """Best of ``repeat`` runs in CPU seconds of this process (``time.process_time``: on the
    shared VM the wall clock also counts the time other processes hold the cores)."""
    out, t_best = None, float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        t_best = min(t_best, time.process_time() - t0)
    return t_best, out


def split_us(N: int, repeat: int) -> tuple[float, float]:
    """(kernel, rest) us per step of the compiled chunk, from a mid-transient state."""
    sc = SCENARIOS["paper-2x2"]()
    n = N + 1
    x = np.arange(n) / N
    chunk = loop_functions(1.0, 1.0, N)[CHUNKS[0]]
    K = chunk.K
    ident = PassiveIdentifier(1.0, 1.0, x, get_scheme("upwind2"), sc.adaptation)
    P = adaptive_parameters(sc.plant.sample(x), sc.plant.r, ident)
    X = np.zeros(chunk.X.size)
    X[:n], X[n:2 * n] = np.sin(2 * np.pi * x), x
    S = np.zeros((2, K))
    S[0], S[1] = 1.0, sc.dt
    dt = np.array([sc.dt])
    X, _ = chunk(X, S, P, dt)  # a realistic state: 256 steps into the transient
    times = []
    for flag in (1.0, 0.0):
        S[0] = flag
        times.append(best(lambda: chunk(X, S, P, dt), repeat)[0] * 1e6 / K)
    return times[0] - times[1], times[1]


def run(N: int, T: float, repeat: int) -> dict:
    sc = SCENARIOS["paper-2x2"]()
    ctrl = AdaptiveBackstepping(options=sc.adaptation)
    kw = dict(T=T, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, record_every=100)
    steps = round(T / sc.dt)
    first = []
    for f in (simulate, simulate_compiled):  # compile / load
        w0 = time.perf_counter()
        f(sc.plant, ctrl, **{**kw, "T": 10 * sc.dt})
        first.append(time.perf_counter() - w0)
    t_np, a = best(lambda: simulate(sc.plant, ctrl, **kw), repeat)
    t_c, b = best(lambda: simulate_compiled(sc.plant, ctrl, **kw), repeat)
    diff = max(float(np.max(np.abs(getattr(a, f) - getattr(b, f)))) for f in FIELDS)
    kernel, rest = split_us(N, repeat)
    w0 = time.perf_counter()
    simulate_compiled(sc.plant, ctrl, **kw)
    wall = time.perf_counter() - w0
    return {"steps": steps, "numpy": 1e6 * t_np / steps, "compiled": 1e6 * t_c / steps,
            "wall": 1e6 * wall / steps, "diff": diff, "kernel": kernel, "rest": rest,
            "clips": (a.clips, b.clips), "first": first[1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--N", type=int, nargs="+", default=[20, 40],
                    help="grids to run (10 s each; default 20 40)")
    args = ap.parse_args()
    cases = [(20, 0.5)] if args.smoke else [(N, 10.0) for N in args.N]
    print(f"# compiled closed loop, {date.today()}, {platform.processor() or platform.machine()}"
          f", CPython {platform.python_version()}" + (" (smoke)" if args.smoke else ""))
    print("| case | steps | numpy us/step | compiled us/step | ratio | target us | "
          "compiled wall us/step | C kernel us/step | C rest us/step | max diff | "
          "crossings numpy / compiled | first compiled call s (compile or load) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for N, T in cases:
        r = run(N, T, args.repeat)
        verdict = "" if N != 20 else (" (met)" if r["compiled"] <= TARGET_US else " (MISSED)")
        print(f"| paper-2x2 adaptive, N = {N}, T = {T:g} s | {r['steps']} | {r['numpy']:.1f} | "
              f"{r['compiled']:.1f}{verdict} | {r['numpy'] / r['compiled']:.1f} | "
              f"{TARGET_US:g} | {r['wall']:.1f} | {r['kernel']:.1f} | {r['rest']:.1f} | "
              f"{r['diff']:.1e} | {r['clips'][0].crossings} / {r['clips'][1].crossings} | "
              f"{r['first']:.1f} |")


if __name__ == "__main__":
    main()
