"""``hyperno kernel``: solve a preset's kernels, check and plot them."""

from __future__ import annotations

import argparse
import time

import numpy as np

from ._common import (
    EXIT_OK,
    _announce_compile,
    _grid_size,
    add_command,
    available_memory,
    check_kernel_memory,
    progress,
)
from ._outputs import add_overwrite


def _cmd_kernel(args: argparse.Namespace) -> int:
    from hyperno import PRESETS, solve_kernels
    from hyperno.verify import kernel_pde_residual

    from ._outputs import image_path, refuse_existing

    plot = image_path(args.plot, what="--plot") if args.plot else None
    if plot is not None:
        refuse_existing([plot], what="--plot", overwrite=args.overwrite)
    check_kernel_memory(args.N, plot=plot is not None, available=available_memory())
    plant = PRESETS[args.preset]()
    t0 = time.perf_counter()  # the first solve's time includes any build below
    if args.backend == "compiled":
        from hyperno.discretize.kernels._march import c_march_available

        # the plain triangle is the C march: one library for every grid, announced by its own
        # build; the per-grid CasADi library (announced here) only where the march can't build
        if not c_march_available():
            _announce_compile(args.N)
    with progress("building (or loading) and running the kernel solver"
                  if args.backend == "compiled" else "solving the kernels"):
        sol = solve_kernels(plant, args.N, kernel_form=args.kernel_form, backend=args.backend)
    t1 = time.perf_counter()
    del sol  # so the second solve can reuse its memory
    with progress("solving the kernels again (the solve alone, for its time)"):
        t2 = time.perf_counter()
        sol = solve_kernels(plant, args.N, kernel_form=args.kernel_form, backend=args.backend)
        t3 = time.perf_counter()
    from hyperno.verify._checks import RESIDUAL_MIN_N

    res_u = res_m = float("nan")
    if args.N >= RESIDUAL_MIN_N:
        with progress("checking the residual of the kernel PDEs"):
            res_u, res_m = kernel_pde_residual(sol)
    print(f"preset {args.preset}: lam = {plant.lam:g}, mu = {plant.mu:g}, r = {plant.r:g}; "
          f"N = {args.N}, {args.kernel_form} form, {args.backend} backend")
    print(f"first solve (incl. build/compile or cache load) {t1 - t0:.3f} s, "
          f"second solve {1e3 * (t3 - t2):.3f} ms")
    print(f"max |Ku| = {np.nanmax(np.abs(sol.Ku)):.6g}, max |Km| = {np.nanmax(np.abs(sol.Km)):.6g}")
    print(f"Ku(1, 0) = {sol.Ku[-1, 0]:.10g}, Km(1, 0) = {sol.Km[-1, 0]:.10g}")
    print("residual of the corrected kernel PDEs (centred differences): "
          + (f"{res_u:.3e} (Ku), {res_m:.3e} (Km)" if args.N >= RESIDUAL_MIN_N
             else f"not checked (no interior points below N = {RESIDUAL_MIN_N})"))
    if args.N >= RESIDUAL_MIN_N:
        print("  acceptable: a second-order residual, about 4x smaller each time N doubles "
              "(paper-2x2: 0.18, 0.046, 0.012 for Ku at N = 100, 200, 400); one of order 1 that "
              "does not fall with N means the equations solved are not these (the printed form: "
              "5.5 and 20 there, ERRATA item 1)")
    if plot is not None:
        from hyperno._plots import plot_kernels

        with progress("plotting the kernels"):
            written = plot_kernels(sol, plot, title=f"{args.preset} kernels, N = {args.N}")
        print(f"wrote {written}")
    return EXIT_OK



def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``kernel`` on ``subparsers``; returns its parser."""
    from hyperno import PRESETS
    from hyperno.discretize import BACKENDS
    from hyperno.symbolic import KERNEL_FORMS

    k = add_command(
        subparsers, "kernel",
        "solve the backstepping kernels of a preset, check and plot them",
        _cmd_kernel)
    k.add_argument("--preset", choices=list(PRESETS), default="paper-2x2",
                   help="the plant (hyperno.PRESETS)")
    k.add_argument("--N", type=_grid_size, default=200,
                   help="grid intervals of the unit interval (>= 2); memory grows as (N+1)^2")
    k.add_argument("--kernel-form", choices=list(KERNEL_FORMS), default="corrected",
                   help="the kernel equations: corrected (ERRATA item 1) or as printed")
    k.add_argument("--backend", choices=list(BACKENDS), default="compiled",
                   help="generated C (needs a C compiler; compiled once per grid, cached) or "
                        "plain numpy")
    k.add_argument("--plot", metavar="FILE",
                   help="write a figure of Ku and Km to FILE (.png added if FILE has no "
                        "suffix)")
    add_overwrite(k, "the --plot file")

    return k
