"""Command-line interface of hyperno: ``kernel``, ``simulate`` and ``codegen``.

Exit status: 0 on success; 1 when a closed-loop simulation blew up; 2 for an error in the input
or the environment (a bad option value, an unwritable output path, a missing C compiler, too
little memory), reported in one line; 3 for an internal error (a bug), also reported in one
line. ``--debug`` (or ``-v``) shows debug messages and the full traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import NoReturn

import numpy as np

from hyperno._validation import HypernoError

log = logging.getLogger("hyperno.cli")

EXIT_OK, EXIT_BLOWUP, EXIT_ERROR, EXIT_INTERNAL = 0, 1, 2, 3

HEARTBEAT_S = 5.0
"""A step still running after this many seconds logs that it is still running, and again after
twice as long each time (up to 12 times this); a step that took longer logs its duration."""

# Peak resident memory of `hyperno kernel --N N`, measured with getrusage (ru_maxrss of the child
# process) at N = 500 .. 6000 with the numpy backend and at N = 1000, 2000 with the compiled one
# (the same within 5 %) on the 2-core dev VM: 320 MB at N = 2000, 1081 MB at 4000, 2334 MB at
# 6000, i.e. about 80 MB + 63 bytes per grid point (N + 1)^2; --plot adds about 28 bytes per
# point (503, 1587, 3402 MB). The solve holds two float64 triangles (16 bytes per point); the
# residual check of the kernel PDEs (index arrays and temporaries over the triangle) takes the
# rest; the figure copies and meshes the triangles. The constants below are ~15 % above those
# slopes, so the estimate is an upper bound (tests/test_cli.py measures it). gcc's own peak
# while compiling (750 MB at N = 4000, linear in N) stays below the estimate at every N whose
# triangles fit in memory.
MEM_BASE_BYTES = 150e6
MEM_BYTES_PER_POINT = {"solve": 16.0, "check": 56.0, "plot": 36.0}

# Memory of the records of one closed-loop run of `hyperno simulate` (lists of per-step arrays
# stacked at the end, so the peak holds both), measured with tracemalloc (peak over the run)
# for the adaptive controller at N = 20 and 60 on the 2-core dev VM: 2x2 4.45 kB per recorded
# sample at N = 20 and 10.9 kB at N = 60, i.e. about 1.07 kB + 161 bytes per node; ARZ 5.3 and
# 13.0 kB, 1.29 kB + 192 bytes per node (its density and speed besides the loop's records).
# The constants are ~15 % above those slopes (tests/test_cli.py checks the bound).
SIM_RECORD_BYTES = {"2x2": (1300.0, 190.0), "arz": (1500.0, 225.0)}
RECORD_INTERVAL_S = {"2x2": 0.02, "arz": 1.0}
"""How often (s) ``simulate`` records the state; every step if ``dt`` is longer."""
MAX_STEPS = 10_000_000
"""The most time steps one ``hyperno simulate`` run may take: at the ~0.34 ms of an adaptive
step at N = 20 (benchmarks/closed_loop.py), about an hour."""

# CPU time of building a compiled kernel solver (CasADi graph, C generation and gcc -O3) on the
# 2-core dev VM, which is its wall time on an idle machine: 5.0 s at N = 200, 16.6 s at 1000,
# 28.9 s at 2000, 76.6 s at 4000, fitted as a + b N + c N^2 (s).
COMPILE_S = (3.0, 0.01, 2.5e-6)


# --------------------------------------------------------------------------------------------
# argument types and help


def _grid_size(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 2, got {text!r}") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"N must be >= 2, got {value}")
    return value


def _int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low``, with a message naming the bound."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}"
                                             ) from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
        return value

    return parse


def _float_arg(text: str, *, positive: bool) -> float:
    """An argparse value: a finite real number, and > 0 if ``positive``."""
    kind = "a positive number" if positive else "a number"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
    if not np.isfinite(value) or (positive and value <= 0):
        bound = "a finite number > 0" if positive else "a finite number"
        raise argparse.ArgumentTypeError(f"expected {bound}, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    """An argparse type: a finite real number > 0."""
    return _float_arg(text, positive=True)


def _finite_float(text: str) -> float:
    """An argparse type: a finite real number (NaN and infinities refused)."""
    return _float_arg(text, positive=False)


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: ...)`` after each option's help, except where there is no default."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if any(action.default is d for d in (None, False, argparse.SUPPRESS)) or \
                action.required:  # "is": a default of 0 is shown
            return action.help
        return super()._get_help_string(action)


class CLIError(HypernoError):
    """An error of the command line itself (not of the library); its message is the report."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with hyperno's one error shape: a usage error is the single line
    ``hyperno: error: <what>; see `hyperno <command> --help``` on stderr (no usage block) and
    exit status 2. Subcommand parsers made by ``add_subparsers`` inherit the class."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_ERROR, f"hyperno: error: {message}; see `{self.prog} --help`\n")


# --------------------------------------------------------------------------------------------
# progress, memory and compile-time estimates


@contextlib.contextmanager
def progress(what: str) -> Iterator[None]:
    """Log ``still <what> (N s so far)`` after :data:`HEARTBEAT_S` while the block runs (then at
    doubling intervals), and ``<what> took N s`` at the end if it took longer than that."""
    start = time.perf_counter()
    period = HEARTBEAT_S
    done = threading.Event()

    def beat() -> None:
        wait = period
        while not done.wait(wait):
            log.info("still %s (%.0f s so far)", what, time.perf_counter() - start)
            wait = min(2 * wait, 12 * period)  # 5, 15, 35, 75 s, ... then every minute

    thread = threading.Thread(target=beat, name="hyperno-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
        elapsed = time.perf_counter() - start
        if elapsed > period:
            log.info("%s took %.1f s", what, elapsed)


def available_memory() -> int | None:
    """Bytes of memory this process can still get: ``MemAvailable`` of ``/proc/meminfo``, or
    less if a cgroup limit is lower; None if neither can be read."""
    avail: int | None = None
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    try:  # cgroup v2 limit of a container
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
            room = max(0, int(limit) - used)
            avail = room if avail is None else min(avail, room)
    except (OSError, ValueError):
        pass
    return avail


def kernel_memory_bytes(N: int, *, plot: bool) -> float:
    """Estimated peak memory (bytes) of ``hyperno kernel --N N`` (with ``--plot`` if ``plot``)."""
    per_point = MEM_BYTES_PER_POINT["solve"] + MEM_BYTES_PER_POINT["check"]
    if plot:
        per_point += MEM_BYTES_PER_POINT["plot"]
    return MEM_BASE_BYTES + per_point * (N + 1) ** 2


def _bytes(b: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def check_kernel_memory(N: int, *, plot: bool, available: int | None,
                        command: str = "kernel") -> None:
    """Raise :class:`CLIError` if ``kernel --N N`` would need more memory than ``available``.

    ``command`` names the command that asks: ``"simulate"`` (whose controller solves the kernels
    but runs no residual check) gets a message about its kernel solver, bounded by the same
    estimate.
    """
    need = kernel_memory_bytes(N, plot=plot)
    if available is None:
        log.debug("cannot read the available memory; N = %d needs about %s", N, _bytes(need))
        return
    if need > available:
        per_point = (need - MEM_BASE_BYTES) / (N + 1) ** 2
        n_max = int(np.sqrt(max(available - MEM_BASE_BYTES, 0.0) / per_point)) - 1
        hint = f"use N <= {n_max}" if n_max >= 2 else "free some memory"
        if command == "simulate":
            raise CLIError(
                f"--N {N} needs about {_bytes(need)} of memory for the controller's kernel "
                f"solver (the two (N+1)^2 kernel triangles and its work arrays, bounded as for "
                f"`hyperno kernel`: about {per_point:.0f} bytes per grid point), but only "
                f"{_bytes(available)} is available; {hint}.")
        raise CLIError(
            f"--N {N} needs about {_bytes(need)} of memory (the two (N+1)^2 kernel triangles"
            f"{', ' if plot else ' and '}the residual check{' and the figure' if plot else ''}: "
            f"about {per_point:.0f} bytes per grid point), but only {_bytes(available)} is "
            f"available; {hint}.")


def record_every(dt: float, *, arz: bool) -> int:
    """Steps between the samples ``hyperno simulate`` records (:data:`RECORD_INTERVAL_S`)."""
    return max(1, int(round(RECORD_INTERVAL_S["arz" if arz else "2x2"] / dt)))


def simulation_memory_bytes(T: float, dt: float, N: int, *, arz: bool, runs: int) -> float:
    """Estimated peak memory (bytes) of ``runs`` closed-loop runs of ``hyperno simulate``
    recorded every :func:`record_every` steps (the records; the kernels are checked apart)."""
    base, per_node = SIM_RECORD_BYTES["arz" if arz else "2x2"]
    samples = round(T / dt) // record_every(dt, arz=arz) + 1
    return MEM_BASE_BYTES + runs * samples * (base + per_node * (N + 1))


def check_simulation_size(T: float, dt: float, N: int, *, arz: bool, runs: int,
                          available: int | None) -> None:
    """Raise :class:`CLIError` before any run if ``simulate`` would take more than
    :data:`MAX_STEPS` steps per run or its records more memory than ``available``."""
    steps = round(T / dt)
    if steps > MAX_STEPS:
        raise CLIError(
            f"--T {T:g} s at --dt {dt:g} s is {steps:.3g} time steps per run; the limit is "
            f"{MAX_STEPS:.0e} (about an hour of adaptive steps at N = 20): use "
            f"--T <= {MAX_STEPS * dt:.4g} or a larger --dt.")
    need = simulation_memory_bytes(T, dt, N, arz=arz, runs=runs)
    if available is not None and need > available:
        per_sample = (need - MEM_BASE_BYTES) / (runs * (steps // record_every(dt, arz=arz) + 1))
        fit = max(available - MEM_BASE_BYTES, 0.0) / (runs * per_sample)
        t_max = (fit - 1) * record_every(dt, arz=arz) * dt
        raise CLIError(
            f"--T {T:g} s at --dt {dt:g} s records {steps // record_every(dt, arz=arz) + 1:.3g} "
            f"samples per run ({runs} run{'s' if runs > 1 else ''}, about {_bytes(per_sample)} "
            f"each at N = {N}): about "
            f"{_bytes(need)} of memory, but only {_bytes(available)} is available; use "
            f"--T <= {max(t_max, 0.0):.4g}.")


def compile_seconds(N: int) -> float:
    """Rough wall time (s) of building a compiled kernel solver for grid ``N`` on an idle
    2-core machine."""
    a, b, c = COMPILE_S
    return a + b * N + c * N**2


CODEGEN_LOGGER = "hyperno.symbolic._codegen"


class _SameCompileNotice(logging.Filter):
    """Drops the library's own ``compiling hyperno_kernels_N<N> ...`` message once, after the
    command line has announced that compilation (with its time estimate) itself."""

    def __init__(self, N: int) -> None:
        super().__init__()
        self.library = f"hyperno_kernels_N{N}"
        self.pending = True

    def filter(self, record: logging.LogRecord) -> bool:
        if (self.pending and str(record.msg).startswith("compiling ") and record.args
                and str(record.args[0]) == self.library):  # type: ignore[index]
            self.pending = False
            return False
        return True


def _announce_compile(N: int) -> None:
    """Say up front that a compiled solver will be built, if none for ``N`` is in the cache;
    the library's own notice of that build is then left out (one notice, not two)."""
    from hyperno.symbolic import default_cache_dir

    cache = default_cache_dir()
    try:
        cached = any(cache.glob(f"hyperno_kernels_N{N}_*.so"))
    except OSError:
        cached = False
    if not cached:
        est = compile_seconds(N)
        log.info("compiling the kernel solver for N = %d (first time for this grid, ~%.0f s on "
                 "an idle 2-core machine; cached afterwards)%s", N, est,
                 "; --backend numpy needs no compile" if est > 60 else "")
        logging.getLogger(CODEGEN_LOGGER).addFilter(_SameCompileNotice(N))


# --------------------------------------------------------------------------------------------
# the commands


def _cmd_kernel(args: argparse.Namespace) -> int:
    from hyperno import PRESETS, solve_kernels
    from hyperno.verify import kernel_pde_residual

    from ._outputs import image_path

    plot = image_path(args.plot, what="--plot") if args.plot else None
    check_kernel_memory(args.N, plot=plot is not None, available=available_memory())
    plant = PRESETS[args.preset]()
    if args.backend == "compiled":
        _announce_compile(args.N)
    t0 = time.perf_counter()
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
    if plot is not None:
        from hyperno._plots import plot_kernels

        with progress("plotting the kernels"):
            written = plot_kernels(sol, plot, title=f"{args.preset} kernels, N = {args.N}")
        print(f"wrote {written}")
    return EXIT_OK


def _cmd_codegen(args: argparse.Namespace) -> int:
    from ._codegen import export_c, run_codegen_model
    from ._outputs import check_output_dir

    if args.model is not None:
        return run_codegen_model(args)
    out = check_output_dir(args.out, what="--out")
    N, lam, mu = (200 if args.N is None else args.N, 1.0 if args.lam is None else args.lam,
                  1.0 if args.mu is None else args.mu)
    with progress(f"generating C for N = {N}"):
        files = export_c(out, N, lam=lam, mu=mu, kernel_form=args.kernel_form)
    for f in files:
        print(f"wrote {f} ({f.stat().st_size} bytes)")
    print(f"build the example with: gcc -O2 {out}/*.c -lm -o {out}/example")
    return EXIT_OK


def _controller_classes() -> dict[str, type]:
    """The controllers by their ``name`` (``open-loop``, ``backstepping``, ``adaptive``)."""
    from hyperno.discretize import AdaptiveBackstepping, Backstepping, OpenLoop

    return {cls.name: cls for cls in (OpenLoop, Backstepping, AdaptiveBackstepping)}


def _controller(name: str, options: object, provider: object):
    from hyperno.discretize import AdaptiveBackstepping, OpenLoop

    cls = _controller_classes()[name]
    if cls is OpenLoop:
        return OpenLoop()
    if cls is AdaptiveBackstepping:
        return AdaptiveBackstepping(provider=provider, options=options)  # type: ignore[arg-type]
    return cls(provider=provider)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from hyperno import SCENARIOS, _plots
    from hyperno.discretize import (
        AdaptiveBackstepping,
        CompiledLoopError,
        ExactKernels,
        SimulationBlowUp,
        simulate,
        simulate_arz,
    )

    from . import _simulate_no as no
    from ._outputs import check_output_dir

    no.check_model_options(args)
    out = check_output_dir(args.plot, what="--plot") if args.plot else None
    sc = SCENARIOS[args.scenario]()
    arz = args.scenario == "paper-arz"
    T = args.T if args.T is not None else sc.T
    N = args.N if args.N is not None else sc.N
    dt = args.dt if args.dt is not None else sc.dt
    if arz and args.scheme is not None:
        raise CLIError(f"--scheme applies to the 2x2 scenario only; paper-arz runs its own "
                       f"finite-volume scheme, {sc.fv_scheme!r} (SCENARIOS['paper-arz']"
                       f"().fv_scheme).")
    if arz and args.loop != "numpy":
        raise CLIError(f"--loop {args.loop} applies to the 2x2 scenario only; paper-arz runs "
                       "the Python loop (--loop numpy).")
    scheme = args.scheme or "upwind2"
    names = ["open-loop", args.controller] if args.controller != "open-loop" else ["open-loop"]
    plant = sc.arz.to_plant2x2() if arz else sc.plant
    check_simulation_size(T, dt, N, arz=arz, runs=len(names), available=available_memory())
    provider = net = None
    if args.controller == no.NO:  # the network's loop beside the exact-kernel adaptive loop
        net = no.network_provider(args.model, N=N, lam=plant.lam, mu=plant.mu,
                                  scenario=args.scenario)
        names = ["adaptive", no.NO]
    if args.controller != "open-loop":
        # the controller's kernel solver needs at least the kernel triangles
        check_kernel_memory(N, plot=False, available=available_memory(), command="simulate")
        if args.backend == "compiled":
            _announce_compile(N)
        provider = ExactKernels.for_grid(plant.lam, plant.mu, N, backend=args.backend)
    print(f"scenario {args.scenario}: "
          + (f"ARZ finite-volume scheme {sc.fv_scheme}" if arz else
             f"2x2 plant scheme {scheme}, {args.loop} loop")
          + f", dt = {dt:g} s, N = {N}, T = {T:g} s"
          + ("" if args.controller == "open-loop" else f", {args.backend} kernel solver"))
    runs = {}
    blew_up: list[str] = []
    for name in names:
        t0 = time.perf_counter()
        ctrl = (_controller(name, sc.adaptation, provider) if name != no.NO else
                AdaptiveBackstepping(provider=net, options=sc.adaptation, name=no.NO))
        try:
            with progress(f"simulating {name} (T = {T:g} s, dt = {dt:g} s, N = {N})"):
                if arz:
                    res = simulate_arz(sc.arz, ctrl, T=T, dt=dt, N=N, rho0=sc.rho0, v0=sc.v0,
                                       record_every=record_every(dt, arz=True),
                                       fv_scheme=sc.fv_scheme)
                else:
                    res = simulate(sc.plant, ctrl, T=T, dt=dt, N=N, u0=sc.u0, m0=sc.m0,
                                   scheme=scheme, backend=args.loop,
                                   record_every=record_every(dt, arz=False))
            status = ""
        except CompiledLoopError as exc:
            raise CLIError(str(exc).replace("simulate(..., backend='numpy')", "--loop numpy")
                           ) from exc
        except SimulationBlowUp as exc:
            res = exc.result
            if res is None:
                raise
            if name == "open-loop":
                status = (" -- stopped at the blow-up limit: the open loop is unstable "
                          "(no control)")
            else:
                blew_up.append(name)
                status = f" -- stopped at the blow-up limit: the closed loop ({name}) blew up"
        elapsed = time.perf_counter() - t0
        if arz:
            dev = res.deviation(sc.arz)
            print(f"{name:>12}: deviation from (rho*, v*) {dev[0]:.3e} at t = 0 -> "
                  f"{dev[-1]:.3e} at t = {res.t[-1]:g} s ({elapsed:.2f} s){status}")
        else:
            nrm = res.norm()
            print(f"{name:>12}: ||(u, m)|| {nrm[0]:.3e} at t = 0 -> {nrm[-1]:.3e} at "
                  f"t = {res.t[-1]:g} s ({elapsed:.2f} s){status}")
        runs[name] = res
    errors = None
    if net is not None:
        res = runs[no.NO]
        errors = no.gain_errors_along(res.loop if arz else res, net, provider)
        print(f"network {args.model}: {net.ood_count} of {net.calls} gain evaluations out of "
              f"distribution; gain error along its run: max relative "
              f"{errors['rel'].max():.3e} (at t = {errors['t'][np.argmax(errors['rel'])]:g} s), "
              f"max absolute {errors['abs'].max():.3e}")
    if out is not None:
        with progress("writing the figures"):
            files = (_write_figures(args, sc, runs, out, _plots) if net is None else
                     no.write_figures(args.scenario, sc, runs, net, provider, errors, out))
        for f in files:
            print(f"wrote {f}")
    if blew_up:
        last = runs[blew_up[0]].t[-1]
        _report(f"the closed loop ({', '.join(blew_up)}) blew up after t = {last:g} s, at "
                f"dt = {dt:g} s and N = {N}: either the closed loop is unstable or its time "
                "stepping is unstable at this dt and N; try a smaller --dt or a larger --N.")
        return EXIT_BLOWUP
    return EXIT_OK


def _write_figures(args: argparse.Namespace, sc, runs: dict, out: Path, _plots) -> list[Path]:
    arz = args.scenario == "paper-arz"
    files = []
    for name, res in runs.items():
        stem = out / f"{args.scenario}_{name}"
        if arz:
            files.append(_plots.plot_arz_states(res, sc.arz, f"{stem}_states.png",
                                                title=f"ARZ, {name}"))
        else:
            files.append(_plots.plot_states_2x2(res, f"{stem}_states.png",
                                                title=f"paper-2x2, {name}"))
    loops = {k: (v.loop if arz else v) for k, v in runs.items()}
    files.append(_plots.plot_control(loops, out / f"{args.scenario}_control.png",
                                     ylabel="U(t) (m/s)" if arz else "U(t)"))
    res = runs[args.controller]
    if args.controller == "adaptive":
        if arz:
            files.append(_plots.plot_arz_estimate(res, sc.arz, out / f"{args.scenario}_c_hat.png"))
        else:
            files.append(_plots.plot_estimates_2x2(res, sc.plant.sample(res.x), sc.plant.r,
                                                   out / f"{args.scenario}_estimates.png"))
    return files


# --------------------------------------------------------------------------------------------
# the parser


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``hyperno`` command."""
    from hyperno import PRESETS, SCENARIOS
    from hyperno.discretize import BACKENDS, LOOP_BACKENDS, SCHEMES
    from hyperno.symbolic import KERNEL_FORMS

    common = ArgumentParser(add_help=False)
    common.add_argument("-v", "--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show debug messages, and the full traceback of an error")
    p = ArgumentParser(
        prog="hyperno", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Backstepping kernels, closed-loop simulations and standalone C for 2x2 "
                    "hyperbolic PDEs and ARZ traffic.",
        epilog="Run 'hyperno COMMAND --help' for the options of a command.\n\n"
               "Exit status: 0 success; 1 a closed-loop simulation blew up; 2 an error in the "
               "input\nor the environment (one line); 3 an internal error (one line; rerun with "
               "--debug).")
    p.add_argument("-v", "--debug", action="store_true", default=False,
                   help="show debug messages, and the full traceback of an error")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           title="commands")

    def command(name: str, help_: str, func: Callable[[argparse.Namespace], int]
                ) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_[0].upper() + help_[1:] + ".",
                            parents=[common], formatter_class=_HelpFormatter)
        sp.set_defaults(func=func)
        return sp

    k = command("kernel", "solve the backstepping kernels of a preset, check and plot them",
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

    scenarios = {name: f() for name, f in SCENARIOS.items()}

    def per_scenario(attr: str, unit: str = "") -> str:
        return ", ".join(f"{getattr(sc, attr):g}{unit} for {name}"
                         for name, sc in scenarios.items())

    s = command("simulate", "run a scenario in open loop and under a controller, and plot it",
                _cmd_simulate)
    s.add_argument("--scenario", choices=list(SCENARIOS), default="paper-2x2",
                   help="the set-up (hyperno.SCENARIOS)")
    s.add_argument("--controller", choices=[*_controller_classes(), "adaptive-no"],
                   default="adaptive",
                   help="the controller run after the open loop (open-loop: only the open "
                        "loop; adaptive-no: the adaptive loop with the gains of --model, beside "
                        "the exact-kernel adaptive loop, instead of the open loop)")
    s.add_argument("--model", metavar="CKPT", default=None,
                   help="checkpoint of a trained kernel operator ('hyperno train'), for "
                        "--controller adaptive-no; its grid N and speeds must be the run's")
    s.add_argument("--scheme", choices=list(SCHEMES), default=None,
                   help="plant scheme of the 2x2 scenario: upwind2 (second-order upwind with "
                        "RK4, the default) or upwind1 (first-order upwind with forward Euler); "
                        "not for paper-arz, which has its own")
    s.add_argument("--backend", choices=list(BACKENDS), default="compiled",
                   help="the controller's kernel solver, called from Python: generated C or "
                        "plain numpy (not the loop: see --loop; with --loop compiled the "
                        "adaptive controller's exact kernel updates run in the loop's C)")
    s.add_argument("--loop", choices=list(LOOP_BACKENDS), default="numpy",
                   help="the closed loop of the 2x2 scenario (the library's simulate(..., "
                        "backend=)): the Python driver, or every step as generated C (needs a "
                        "C compiler; compiled once per grid, cached); not for paper-arz")
    s.add_argument("--T", type=_positive_float,
                   help=f"horizon (s); default: {per_scenario('T', ' s')}")
    s.add_argument("--dt", type=_positive_float,
                   help=f"time step (s); default: {per_scenario('dt', ' s')}")
    s.add_argument("--N", type=_grid_size,
                   help=f"grid intervals (2x2) or cells (ARZ); default: {per_scenario('N')}")
    s.add_argument("--plot", metavar="DIR",
                   help="write the figures into the folder DIR (created if missing)")

    c = command("codegen", "write standalone C for the kernel solver (or, with --model, a "
                "trained gain network), an example and a Makefile", _cmd_codegen)
    c.add_argument("--N", type=_grid_size, default=None,
                   help="grid intervals (>= 2); default 200 (with --model: the checkpoint's)")
    c.add_argument("--out", required=True, metavar="DIR",
                   help="folder to write the C files into (created if missing)")
    c.add_argument("--lam", type=_positive_float, default=None,
                   help="transport speed lambda of u (> 0), fixed in the generated code; "
                        "default 1")
    c.add_argument("--mu", type=_positive_float, default=None,
                   help="transport speed mu of m (> 0), fixed in the generated code; default 1")
    c.add_argument("--model", metavar="CKPT", default=None,
                   help="write the gain network of this checkpoint (from 'hyperno train', "
                        "preset gain) instead of the kernel solver; its grid and speeds are "
                        "the checkpoint's")
    c.add_argument("--kernel-form", choices=list(KERNEL_FORMS), default="corrected",
                   help="the kernel equations: corrected (ERRATA item 1) or as printed")

    from ._bounds import add_subcommand as add_bounds
    from ._dataset import add_subcommand as add_dataset
    from ._reproduce import add_subcommand as add_reproduce
    from ._rl import add_subcommand as add_rl
    from ._train import add_subcommand as add_train

    for add in (add_dataset, add_train, add_bounds, add_rl, add_reproduce):
        sp = add(sub)
        sp.formatter_class = _HelpFormatter
        sp.add_argument("-v", "--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show debug messages, and the full traceback of an error")
    return p


# --------------------------------------------------------------------------------------------
# errors and the entry point


def _report(message: str, *, debug: bool = False) -> None:
    """Print ``hyperno: error: <first line>`` to stderr; further lines only with ``debug``."""
    lines = message.strip().splitlines() or ["(no message)"]
    print(f"hyperno: error: {lines[0]}", file=sys.stderr)
    if len(lines) > 1:
        if debug:
            print("\n".join(lines[1:]), file=sys.stderr)
        else:
            print(f"hyperno: ({len(lines) - 1} more lines of detail with --debug)",
                  file=sys.stderr)


def _compiler_message(exc: Exception, command: str, *, loop: str = "numpy") -> str:
    """The library's missing-compiler message, pointing at the command-line flag(s): with
    ``simulate --loop compiled`` the loop needs a compiler too, so both flags are named."""
    flags = "--loop numpy --backend numpy" if loop == "compiled" else "--backend numpy"
    msg = str(exc).replace("backend='numpy'", flags)
    if command in ("kernel", "simulate") and flags not in msg:
        first, _, rest = msg.partition("\n")
        msg = (f"{first.rstrip(' .:')}; or rerun with {flags} (needs no C compiler)"
               + (f"\n{rest}" if rest else ""))
    return msg


@contextlib.contextmanager
def _logging_to_stderr(debug: bool) -> Iterator[None]:
    """Send the ``hyperno`` loggers to stderr as ``hyperno: ...`` lines while the command runs
    (INFO, or DEBUG with ``--debug``), and restore the logger afterwards."""
    logger = logging.getLogger("hyperno")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter())
    saved = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG if debug else logging.INFO)
    logger.propagate = False
    try:
        yield
    finally:
        codegen = logging.getLogger(CODEGEN_LOGGER)
        for f in [f for f in codegen.filters if isinstance(f, _SameCompileNotice)]:
            codegen.removeFilter(f)
        logger.removeHandler(handler)
        logger.setLevel(saved[0])
        logger.propagate = saved[1]


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
        return f"hyperno: {level}{record.getMessage()}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hyperno`` command; returns the exit status."""
    from hyperno.symbolic import CompilerError

    args = build_parser().parse_args(argv)  # usage errors exit 2 here, in one line
    debug = bool(getattr(args, "debug", False))
    with _logging_to_stderr(debug):
        try:
            return int(args.func(args))
        except KeyboardInterrupt:
            print("hyperno: interrupted", file=sys.stderr)
            return 130
        except CompilerError as exc:
            _debug_traceback(debug)
            _report(_compiler_message(exc, args.command,
                                      loop=getattr(args, "loop", "numpy")), debug=debug)
        except (HypernoError, ValueError, OSError) as exc:
            # The expected failures, caught here and nowhere else: every error hyperno raises
            # on purpose (HypernoError: ParameterError and its room subclasses, CFLError,
            # UnknownNameError, DatasetError, CheckpointError, CLIError, ...), a ValueError of
            # a module that does not use hyperno._validation yet, and paths or files that
            # cannot be written (PermissionError, NotADirectoryError, ...).
            _debug_traceback(debug)
            _report(str(exc), debug=debug)
        except MemoryError as exc:
            _debug_traceback(debug)
            _report(f"out of memory{': ' + str(exc) if str(exc) else ''}; use a smaller --N.",
                    debug=debug)
        except Exception as exc:
            # Anything else is a bug. A user should still see one line, not a wall of
            # traceback, but the line must say that it is a bug and how to get the traceback
            # to report it; a distinct exit status (3) keeps it apart from input errors (2).
            # Catching it here rather than letting Python print the traceback loses nothing:
            # --debug prints the same traceback.
            _debug_traceback(debug)
            _report(f"internal error: {type(exc).__name__}: {exc}", debug=debug)
            if not debug:
                print("hyperno: this is a bug; rerun with --debug for the traceback",
                      file=sys.stderr)
            return EXIT_INTERNAL
    return EXIT_ERROR


def _debug_traceback(debug: bool) -> None:
    if debug:
        traceback.print_exc(file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
