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


def _controller(name: str, options: object):
    from hyperno.discretize import AdaptiveBackstepping, Backstepping, OpenLoop

    return {"open-loop": OpenLoop(), "backstepping": Backstepping(),
            "adaptive": AdaptiveBackstepping(options=options)}[name]  # type: ignore[arg-type]


def _cmd_simulate(args: argparse.Namespace) -> int:
    from hyperno import SCENARIOS
    from hyperno.discretize import SimulationBlowUp, simulate, simulate_arz

    from . import _plots

    sc = SCENARIOS[args.scenario]()
    T = args.T if args.T is not None else sc.T
    N = args.N if args.N is not None else sc.N
    dt = args.dt if args.dt is not None else sc.dt
    out = Path(args.plot) if args.plot else None
    names = ["open-loop", args.controller] if args.controller != "open-loop" else ["open-loop"]
    runs = {}
    for name in names:
        t0 = time.perf_counter()
        ctrl = _controller(name, sc.adaptation)
        try:
            if args.scenario == "paper-arz":
                res = simulate_arz(sc.arz, ctrl, T=T, dt=dt, N=N, rho0=sc.rho0, v0=sc.v0,
                                   record_every=max(1, int(round(1.0 / dt))))
            else:
                res = simulate(sc.plant, ctrl, T=T, dt=dt, N=N, u0=sc.u0, m0=sc.m0,
                               scheme=args.scheme, record_every=max(1, int(round(0.02 / dt))))
            status = ""
        except SimulationBlowUp as exc:
            res, status = exc.result, f" -- stopped: {exc}"
        if args.scenario == "paper-arz":
            dev = res.deviation(sc.arz)
            print(f"{name:>12}: deviation from (rho*, v*) {dev[0]:.3e} at t = 0 -> "
                  f"{dev[-1]:.3e} at t = {res.t[-1]:g} s ({time.perf_counter() - t0:.2f} s)"
                  f"{status}")
        else:
            nrm = res.norm()
            print(f"{name:>12}: ||(u, m)|| {nrm[0]:.3e} at t = 0 -> {nrm[-1]:.3e} at "
                  f"t = {res.t[-1]:g} s ({time.perf_counter() - t0:.2f} s){status}")
        runs[name] = res
    if out is not None:
        files = []
        for name, res in runs.items():
            stem = out / f"{args.scenario}_{name}"
            if args.scenario == "paper-arz":
                files.append(_plots.plot_arz_states(res, sc.arz, f"{stem}_states.png",
                                                    title=f"ARZ, {name}"))
            else:
                files.append(_plots.plot_states_2x2(res, f"{stem}_states.png",
                                                    title=f"paper-2x2, {name}"))
        loops = {k: (v.loop if args.scenario == "paper-arz" else v) for k, v in runs.items()}
        files.append(_plots.plot_control(loops, out / f"{args.scenario}_control.png",
                                         ylabel="U(t) (m/s)" if args.scenario == "paper-arz"
                                         else "U(t)"))
        res = runs[args.controller]
        if args.controller == "adaptive":
            if args.scenario == "paper-arz":
                files.append(_plots.plot_arz_estimate(res, sc.arz,
                                                      out / f"{args.scenario}_c_hat.png"))
            else:
                x = res.x
                files.append(_plots.plot_estimates_2x2(res, sc.plant.sample(x), sc.plant.r,
                                                       out / f"{args.scenario}_estimates.png"))
        for f in files:
            print(f"wrote {f}")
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

    s = sub.add_parser("simulate", help="run a scenario in open and closed loop and plot it")
    s.add_argument("--scenario", choices=["paper-2x2", "paper-arz"], default="paper-2x2")
    s.add_argument("--controller", choices=["open-loop", "backstepping", "adaptive"],
                   default="adaptive")
    s.add_argument("--scheme", choices=["upwind2", "upwind1"], default="upwind2",
                   help="plant scheme of the 2x2 scenario")
    s.add_argument("--T", type=_positive_float, help="horizon (s); default from the scenario")
    s.add_argument("--dt", type=_positive_float, help="time step (s)")
    s.add_argument("--N", type=_positive_int, help="grid intervals / cells")
    s.add_argument("--plot", metavar="DIR", help="write the figures into DIR")
    s.set_defaults(func=_cmd_simulate)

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
