"""Command-line interface: ``hyperno kernel`` and ``hyperno codegen``."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 2, got {text!r}") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"N must be >= 2, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _cmd_kernel(args: argparse.Namespace) -> int:
    from hyperno import PRESETS, solve_kernels
    from hyperno.verify import kernel_pde_residual

    plant = PRESETS[args.preset]()
    t0 = time.perf_counter()
    sol = solve_kernels(plant, args.N, kernel_form=args.kernel_form, backend=args.backend)
    t1 = time.perf_counter()
    sol = solve_kernels(plant, args.N, kernel_form=args.kernel_form, backend=args.backend)
    t2 = time.perf_counter()
    res_u, res_m = kernel_pde_residual(sol)
    print(f"preset {args.preset}: lam = {plant.lam:g}, mu = {plant.mu:g}, r = {plant.r:g}; "
          f"N = {args.N}, {args.kernel_form} form, {args.backend} backend")
    print(f"first solve (incl. build/compile or cache load) {t1 - t0:.3f} s, "
          f"second solve {1e3 * (t2 - t1):.3f} ms")
    print(f"max |Ku| = {np.nanmax(np.abs(sol.Ku)):.6g}, max |Km| = {np.nanmax(np.abs(sol.Km)):.6g}")
    print(f"Ku(1, 0) = {sol.Ku[-1, 0]:.10g}, Km(1, 0) = {sol.Km[-1, 0]:.10g}")
    print(f"residual of the corrected kernel PDEs (centred differences): "
          f"{res_u:.3e} (Ku), {res_m:.3e} (Km)")
    if args.plot:
        from ._plots import plot_kernels

        path = plot_kernels(sol, args.plot, title=f"{args.preset} kernels, N = {args.N}")
        print(f"wrote {path}")
    return 0


def _cmd_codegen(args: argparse.Namespace) -> int:
    from ._codegen_cli import export_c

    files = export_c(Path(args.out), args.N, lam=args.lam, mu=args.mu,
                     kernel_form=args.kernel_form)
    for f in files:
        print(f"wrote {f} ({f.stat().st_size} bytes)")
    print(f"build the example with: gcc -O2 {args.out}/*.c -lm -o {args.out}/example")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``hyperno`` command."""
    from hyperno import PRESETS

    p = argparse.ArgumentParser(prog="hyperno", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    k = sub.add_parser("kernel", help="solve the backstepping kernels of a preset and plot them")
    k.add_argument("--preset", choices=sorted(PRESETS), default="paper-2x2")
    k.add_argument("--N", type=_positive_int, default=200, help="grid intervals (default 200)")
    k.add_argument("--kernel-form", choices=["corrected", "as_printed"], default="corrected")
    k.add_argument("--backend", choices=["compiled", "numpy"], default="compiled")
    k.add_argument("--plot", metavar="PNG", help="write a figure of Ku and Km")
    k.set_defaults(func=_cmd_kernel)

    c = sub.add_parser("codegen", help="write standalone C for the kernel solver and an example")
    c.add_argument("--N", type=_positive_int, default=200)
    c.add_argument("--out", required=True, metavar="DIR")
    c.add_argument("--lam", type=_positive_float, default=1.0)
    c.add_argument("--mu", type=_positive_float, default=1.0)
    c.add_argument("--kernel-form", choices=["corrected", "as_printed"], default="corrected")
    c.set_defaults(func=_cmd_codegen)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hyperno`` command."""
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("hyperno").setLevel(logging.INFO)  # say when a solver is being compiled
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
