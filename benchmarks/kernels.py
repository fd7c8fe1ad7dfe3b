"""Benchmark of the kernel solver: compiled C against plain numpy, and the cost of compiling.

Run ``python benchmarks/kernels.py`` for the full table (N up to 2000) or ``--smoke`` for the tiny
CI version. Timings are the best of several repetitions measured in this run; the ratios compare
numbers taken minutes apart on the same machine. Append the printed table to
``benchmarks/RESULTS.md`` with the date and the machine.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from datetime import date

import numpy as np

from hyperno import paper_2x2_plant
from hyperno.discretize import (
    CompiledKernelFunctions,
    GoursatScheme,
    KernelSolver,
    flat_buffers,
    march_numpy,
)

TARGETS = {"tri_1000_ms": 5.0, "tri_100_us": 100.0, "compile_1000_s": 20.0}


def best(fn, reps: int) -> tuple[float, float]:
    """Best and median wall time of ``fn()`` over ``reps`` calls, in seconds."""
    return interleaved([fn], reps)[0]


def interleaved(fns: list, reps: int) -> list[tuple[float, float]]:
    """Best and median wall time of each ``fn()`` over ``reps`` rounds, in seconds; every round
    calls each function once, so that all see the same (noisy) state of the machine."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(reps):
        for fn, ts in zip(fns, times, strict=True):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
    return [(min(ts), statistics.median(ts)) for ts in times]


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="tiny run for CI")
    ap.add_argument("--sizes", type=int, nargs="+", help="grid sizes N (default: all)")
    args = ap.parse_args()
    sizes = [20, 50] if args.smoke else [20, 50, 100, 200, 500, 1000, 2000]
    sizes = args.sizes or sizes
    plant = paper_2x2_plant()
    print(f"# kernel solver benchmark, {date.today()}, {cpu_name()}, "
          f"{platform.python_implementation()} {platform.python_version()}")
    print("| N | compile s | C source kB | cache load s | compiled triangle | triangle, reused "
          "buffers | reused, median | triangle, new arrays | compiled gain | solver triangle | "
          "solver gain | numpy triangle | numpy / compiled |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    results = {}
    with tempfile.TemporaryDirectory() as cache:
        for N in sizes:
            scheme = GoursatScheme(1.0, 1.0, N)
            x = np.arange(N + 1) / N
            c = plant.sample(x)
            t = time.perf_counter()
            fns = CompiledKernelFunctions(scheme, False, cache_dir=cache)
            compile_s = time.perf_counter() - t
            t = time.perf_counter()
            CompiledKernelFunctions(scheme, False, cache_dir=cache)
            load_s = time.perf_counter() - t
            # compiled calls are cheap: enough repetitions for a best-of on a noisy machine
            reps = 3 if args.smoke else max(30, min(2000, int(2e5 / N**1.5)))
            bufs = flat_buffers(N, 2)
            # "compiled triangle": the default call, the previous result dropped (large outputs
            # are recycled by the solver's pool). "new arrays": new output memory every call,
            # as when all results are kept. Both on their own: zeroing new pages (16 MB at
            # N = 1000) evicts the caches and slows whatever runs next.
            tri, _ = best(lambda f=fns, c=c: f.triangle(c, plant.r), reps)
            tri_new, _ = best(lambda f=fns, c=c, N=N: f.triangle(c, plant.r,
                                                                 out=flat_buffers(N, 2)), reps)
            # "solver": the public KernelSolver calls, with their checks of inputs and results
            solver = KernelSolver(1.0, 1.0, N, cache_dir=cache)
            (tri_reuse, tri_reuse_med), (gain, _), (s_tri, _), (s_gain, _) = interleaved(
                [lambda f=fns, c=c, b=bufs: f.triangle(c, plant.r, out=b),
                 lambda f=fns, c=c: f.gain(c, plant.r),
                 lambda s=solver, c=c: s.triangle(c, plant.r),
                 lambda s=solver, c=c: s.gain(c, plant.r)], reps)
            nreps = 2 if N >= 1000 else max(2, min(reps, int(2e5 / N**1.5)) // 20)
            npy, _ = best(lambda s=scheme, c=c: march_numpy(s, c, plant.r), nreps)
            results[N] = (tri, tri_reuse, tri_new, compile_s)

            def fmt(s: float) -> str:
                return f"{s * 1e6:.1f} us" if s < 1e-3 else f"{s * 1e3:.2f} ms"

            print(f"| {N} | {compile_s:.2f} | {fns.library.source_bytes / 1e3:.0f} | "
                  f"{load_s:.3f} | {fmt(tri)} | {fmt(tri_reuse)} | {fmt(tri_reuse_med)} | "
                  f"{fmt(tri_new)} | {fmt(gain)} | {fmt(s_tri)} | {fmt(s_gain)} | {fmt(npy)} | "
                  f"{npy / tri:.0f}x |")
    if not args.smoke and 100 in results and 1000 in results:
        tri1000, reuse1000, new1000, comp1000 = results[1000]
        tri100, reuse100, new100, _ = results[100]
        checks = [
            ("triangle N=1000 <= 5 ms, default call", tri1000 * 1e3, TARGETS["tri_1000_ms"]),
            ("triangle N=1000 <= 5 ms, reused buffers", reuse1000 * 1e3, TARGETS["tri_1000_ms"]),
            ("triangle N=1000 <= 5 ms, new arrays", new1000 * 1e3, TARGETS["tri_1000_ms"]),
            ("triangle N=100 <= 100 us, default call", tri100 * 1e6, TARGETS["tri_100_us"]),
            ("triangle N=100 <= 100 us, reused buffers", reuse100 * 1e6, TARGETS["tri_100_us"]),
            ("triangle N=100 <= 100 us, new arrays", new100 * 1e6, TARGETS["tri_100_us"]),
            ("compile N=1000 <= 20 s", comp1000, TARGETS["compile_1000_s"]),
        ]
        for name, value, target in checks:
            verdict = "met" if value <= target else f"MISSED by {value / target:.2f}x"
            print(f"target {name}: measured {value:.3g} -> {verdict}")


if __name__ == "__main__":
    main()
