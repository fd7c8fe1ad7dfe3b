"""Cost and accuracy of the Richardson modes of ``solve_kernels`` (issue 11, section 3).

``python benchmarks/richardson.py`` prints, for the paper's 2x2 plant (lam = mu = 1), the
compiled solve time of the plain kernels, of ``extrapolate=True`` and of
``error_estimate=True``, of the plain gains (``KernelSolver.gain``) and of the extrapolated
gains alone (``extrapolated_gains``) (best of interleaved repetitions), and the relative sup
error of the plain and the extrapolated kernels against an extrapolated numpy reference at
N = 3200. A second table splits the one-pass extrapolation into its C parts (issue 21): the
fine march and the coarse march alone (the floor: what any extrapolation must march) against
the one-pass C call (both marches and the class-wise correction), interleaved in one loop.
"""

from __future__ import annotations

import argparse
import ctypes

import numpy as np
from kernels import interleaved  # the sibling benchmark script (benchmarks/ on sys.path)

from hyperno import KernelSolver, paper_2x2_plant, solve_kernels
from hyperno.discretize import extrapolated_gains, flat_buffers
from hyperno.discretize.kernels import _march
from hyperno.discretize.kernels._goursat import characteristic_classes


def best(fns: list, reps: int) -> list[float]:
    """Best wall time of each ``fn()``, interleaved as in ``kernels.py``."""
    return [b for b, _ in interleaved(fns, reps)]


def c_parts(plant, N: int, reps: int) -> tuple[float, float, float, float] | None:
    """Best times of the C fine march and the C coarse march (``hyperno_solve``, each writing
    its triangle into reused, padded buffers) and of the one-pass extrapolation
    (``hyperno_solve_extrapolated``, into reused buffers), called straight through ctypes with
    prepared arguments (no Python around them), interleaved with the plain solve; None without
    the C march."""
    fine, half = KernelSolver(plant.lam, plant.mu, N), KernelSolver(plant.lam, plant.mu, N // 2)
    lib = _march._library()
    if lib is None:
        return None
    c = np.ascontiguousarray(plant.sample(fine.x))
    ch = np.ascontiguousarray(c[:, ::2])
    M = characteristic_classes(plant.lam, plant.mu)
    pf, ph = _march._plan(fine.scheme, lib), _march._plan(half.scheme, lib)
    gf, gh = _march._grid(pf, fine.scheme, plant.r), _march._grid(ph, half.scheme, plant.r)
    rf, rh = ctypes.byref(gf), ctypes.byref(gh)
    bf, bh, bx = flat_buffers(N, 2), flat_buffers(N // 2, 2), flat_buffers(N, 2)
    for o in (*bf, *bh, *bx):
        o[:] = np.nan  # padded: the timed calls write the triangles only
    of, oh, ox = ([o.ctypes.data + 8 * n for o in b] for b, n in ((bf, N), (bh, N // 2), (bx, N)))
    wf, wh = np.empty(pf.doubles), np.empty(ph.doubles)
    wx = np.empty(int(lib.hyperno_solve_extrapolated_doubles(rf, rh)))
    at = (ctypes.c_long * 2)()
    cp, chp = c.ctypes.data, ch.ctypes.data
    wfp, whp, wxp = wf.ctypes.data, wh.ctypes.data, wx.ctypes.data
    fns = [lambda: lib.hyperno_solve(rf, cp, of[0], of[1], 0, wfp),
           lambda: lib.hyperno_solve(rh, chp, oh[0], oh[1], 0, whp),
           lambda: lib.hyperno_solve_extrapolated(rf, rh, M, cp, ox[0], ox[1], 0, wxp, at),
           lambda: solve_kernels(plant, N)]
    return tuple(best(fns, reps))  # type: ignore[return-value]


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
    print("\nOne-pass extrapolation in C (the C calls alone, best of interleaved repetitions; "
          "floor = fine + coarse march, correction = one pass - floor; ratios to the fine "
          "march):\n")
    print("| N | fine march | coarse march | floor | one pass (C) | correction | plain solve "
          "(same loop) |")
    print("|---|---|---|---|---|---|---|")
    for N in args.sizes:
        parts = c_parts(plant, N, args.reps)
        if parts is None:
            print(f"| {N} | no C compiler | | | | | |")
            continue
        f, h, x, p = parts
        print(f"| {N} | {f * 1e3:.3f} ms | {h * 1e3:.3f} ms ({h / f:.2f}) | {(f + h) * 1e3:.3f} ms "
              f"({(f + h) / f:.2f}) | {x * 1e3:.3f} ms ({x / f:.2f}) | {(x - f - h) * 1e3:.3f} ms "
              f"({(x - f - h) / f:.2f}) | {p * 1e3:.3f} ms |")


if __name__ == "__main__":
    main()
