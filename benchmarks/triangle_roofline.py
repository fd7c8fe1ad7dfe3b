"""The full kernel triangle at N = 1000 against the plain-numpy march, and its memory roofline
(issue 21, section 3).

``python benchmarks/triangle_roofline.py`` times, interleaved in one run (best of ``--reps``):

* the compiled full triangle ``KernelSolver.triangle`` (the C march of
  ``discretize/kernels/_march.py``; pooled output, as ``solve_kernels``) and into reused
  buffers, the C march storing only the last row, the CasADi-generated triangle and gains (the
  compiled solver before issue 21; ``KernelSolver.gain`` still), and the plain-numpy march
  (``march_numpy``, the same scheme);
* numpy's own memory bandwidth on the triangle's output size: ``fill`` (write only) and
  ``copyto`` (read + write) of two arrays of the solver's output layout.

The solver must write ``2 (N + (N+1)^2)`` float64 (16 MB at N = 1000, more than this VM's
cache); what it reads besides is a few rows and the coefficients (kB), which stay in cache. So
the triangle cannot be faster than writing its output once, and ``triangle - gain`` (what the
stores of the whole triangle add to the march) against the ``fill`` time says how close the
solver is to that limit. ``--smoke``: N = 100.
"""

from __future__ import annotations

import argparse
import os
import platform
from datetime import date

import numpy as np
from kernels import cpu_name, interleaved  # the sibling benchmark script

from hyperno import paper_2x2_plant
from hyperno.discretize import KernelSolver, march_numpy
from hyperno.discretize.kernels._march import march_c

TARGET = 15.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--N", type=int, default=1000)
    ap.add_argument("--reps", type=int, default=15)
    args = ap.parse_args()
    N, reps = (100, 3) if args.smoke else (args.N, args.reps)
    plant = paper_2x2_plant()
    solver = KernelSolver(1.0, 1.0, N)
    x = solver.x
    c = plant.sample(x)
    r = plant.r
    out = solver.output_buffers()
    solver.triangle(c, r)  # compile / load
    n_out = 2 * out[0].size
    bytes_out = 8 * n_out
    a, b = [np.ones_like(o) for o in out], [np.empty_like(o) for o in out]

    def fill() -> None:
        for o in b:
            o.fill(1.0)

    def copy() -> None:
        for s, d in zip(a, b, strict=True):
            np.copyto(d, s)

    casadi = solver._functions(False)  # the CasADi-generated triangle (before issue 21)
    casadi.triangle(c, r)
    names = ["triangle", "triangle, reused buffers", "gains only", "triangle, CasADi C",
             "gains, CasADi C (KernelSolver.gain)", "numpy march", "numpy fill", "numpy copyto"]
    fns = [lambda: solver.triangle(c, r), lambda: solver.triangle(c, r, out=out),
           lambda: march_c(solver.scheme, c, r, None), lambda: casadi.triangle(c, r),
           lambda: solver.gain(c, r), lambda: march_numpy(solver.scheme, c, r, None, 0.0),
           fill, copy]
    t = {nm: best for nm, (best, _) in zip(names, interleaved(fns, reps), strict=True)}
    load = os.getloadavg()[0]
    print(f"# full triangle and roofline, N = {N}, {date.today()}, {cpu_name()}, "
          f"{platform.python_version()}, load {load:.1f}" + (" (smoke)" if args.smoke else ""))
    print("| what | ms | note |")
    print("|---|---|---|")
    ratio = t["numpy march"] / t["triangle"]
    verdict = "met" if ratio >= TARGET else "not met"
    for nm in names:
        note = ""
        if nm == "triangle":
            note = f"numpy march / triangle = {ratio:.1f}x (target >= {TARGET:g}x: {verdict})"
        elif nm == "numpy fill":
            note = (f"write bandwidth {bytes_out / t[nm] / 1e9:.1f} GB/s on {bytes_out / 1e6:.1f} "
                    "MB (the triangle's output)")
        elif nm == "numpy copyto":
            note = f"copy bandwidth {2 * bytes_out / t[nm] / 1e9:.1f} GB/s (read + write)"
        elif nm == "gains only":
            note = "the C march without the triangle's stores (last row only)"
        elif nm == "triangle, CasADi C":
            note = f"numpy march / this = {t['numpy march'] / t[nm]:.1f}x"
        print(f"| {nm} | {t[nm] * 1e3:.2f} | {note} |")
    tri = t["triangle"]
    stores = tri - t["gains only"]
    read_kb = 8 * 6 * (N + 1) / 1e3
    half = 8 * 2 * (N + 1) * (N + 2) / 2  # the lower triangles: what a padded pooled buffer gets
    fill_half = t["numpy fill"] * half / bytes_out
    print(f"\nbytes written per solve: {bytes_out / 1e6:.1f} MB into fresh buffers (``out=``: "
          f"every row with its NaN past the end), {half / 1e6:.1f} MB into the pooled buffers "
          f"``solve_kernels`` uses (their NaN written once); read ~{read_kb:.0f} kB "
          f"(coefficients and live rows). At numpy's fill bandwidth these take "
          f"{t['numpy fill'] * 1e3:.2f} / {fill_half * 1e3:.2f} ms. The triangle "
          f"({tri * 1e3:.2f} ms, pooled) is {tri / fill_half:.1f}x its own write limit and "
          f"{tri / t['numpy fill']:.1f}x that of the full layout; the C march alone (last row "
          f"only) takes {t['gains only'] * 1e3:.2f} ms ({t['gains only'] / tri:.0%} of the "
          f"triangle), the stores add {max(stores, 0.0) * 1e3:.2f} ms. At the write limit the "
          f"triangle would be {t['numpy march'] / fill_half:.0f}x the numpy march.")


if __name__ == "__main__":
    main()
