"""Cost and accuracy of the Richardson modes of ``solve_kernels`` (issue 11, section 3).

``python benchmarks/richardson.py`` prints, for the paper's 2x2 plant (lam = mu = 1), the
compiled solve time of the plain kernels, of ``extrapolate=True`` and of
``error_estimate=True``, of the plain gains (``KernelSolver.gain``) and of the extrapolated
gains alone (``extrapolated_gains``) (best of interleaved repetitions), and the relative sup
error of the plain and the extrapolated kernels against an extrapolated numpy reference at
N = 3200.
"""

from __future__ import annotations

import argparse

import numpy as np
from kernels import interleaved  # the sibling benchmark script (benchmarks/ on sys.path)

from hyperno import KernelSolver, paper_2x2_plant, solve_kernels
from hyperno.discretize import extrapolated_gains


def best(fns: list, reps: int) -> list[float]:
    """Best wall time of each ``fn()``, interleaved as in ``kernels.py``."""
    return [b for b, _ in interleaved(fns, reps)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[200, 400, 800])
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--ref", type=int, default=3200, help="reference grid (extrapolated numpy)")
    ap.add_argument("--smoke", action="store_true",
                    help="CI: N = 40, 80 against a reference at N = 320, 2 repetitions")
    args = ap.parse_args()
    if args.smoke:
        args.sizes, args.reps, args.ref = [40, 80], 2, 320
    plant = paper_2x2_plant()
    ref = solve_kernels(plant, args.ref, backend="numpy", extrapolate=True)
    print("| N | plain | extrapolate | ratio | error_estimate | ratio | plain rel err Ku/Km "
          "| extrapolated rel err Ku/Km | estimate of extrapolated Ku/Km (rel) "
          "| gains (KernelSolver.gain) | extrapolated_gains (/ gain) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for N in args.sizes:
        if args.ref % N or N % 4:
            raise SystemExit(f"N = {N}: sizes must divide {args.ref} (the reference) and be "
                             "multiples of 4")
        kinds = [{}, {"extrapolate": True}, {"error_estimate": True}]
        for kw in kinds:  # compile / load once
            solve_kernels(plant, N, **kw)
        solver = KernelSolver(plant.lam, plant.mu, N)
        c = plant.sample(solver.x)
        solver.gain(c, plant.r)
        fns = [lambda kw=kw, N=N: solve_kernels(plant, N, **kw) for kw in kinds]
        fns += [lambda s=solver, c=c: s.gain(c, plant.r),
                lambda s=solver, c=c: extrapolated_gains(s, c, plant.r)]
        # plain and extrapolate interleaved with each other only: each then starts with the
        # other's dropped output buffers in cache (timed after the 3 ms error_estimate solve,
        # the plain solve's writes would miss the cache and flatter the ratio)
        t = best(fns[:2], args.reps) + best(fns[2:], args.reps)
        s = args.ref // N
        errs = []
        for sol in (solve_kernels(plant, N), solve_kernels(plant, N, extrapolate=True)):
            rel = [np.nanmax(np.abs(getattr(sol, k) - getattr(ref, k)[::s, ::s]))
                   / np.nanmax(np.abs(getattr(ref, k))) for k in ("Ku", "Km")]
            errs.append(f"{rel[0]:.1e}/{rel[1]:.1e}")
        est = solve_kernels(plant, N, extrapolate=True, error_estimate=True).error_estimate
        print(f"| {N} | {t[0] * 1e3:.2f} ms | {t[1] * 1e3:.2f} ms | {t[1] / t[0]:.2f}x "
              f"| {t[2] * 1e3:.2f} ms | {t[2] / t[0]:.2f}x | {errs[0]} | {errs[1]} "
              f"| {est.Ku_rel:.1e}/{est.Km_rel:.1e} | {t[3] * 1e3:.3f} ms | {t[4] * 1e3:.3f} ms "
              f"({t[4] / t[3]:.2f}x) |")


if __name__ == "__main__":
    main()
