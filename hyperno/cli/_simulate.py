"""``hyperno simulate``: a scenario in open loop and under a controller, and its figures."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from ._common import (
    CODEGEN_LOGGER,
    EXIT_BLOWUP,
    EXIT_OK,
    CLIError,
    _announce_compile,
    _grid_size,
    _positive_float,
    _report,
    _SameCompileNotice,
    add_command,
    available_memory,
    check_kernel_memory,
    check_simulation_size,
    log,
    progress,
    record_every,
    seconds_text,
)
from ._outputs import add_overwrite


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
    from ._outputs import check_output_dir, refuse_existing

    no.check_model_options(args)
    out = check_output_dir(args.plot, what="--plot") if args.plot else None
    if out is not None:  # every figure of a scenario is named <scenario>_*.png
        refuse_existing(sorted(out.glob(f"{args.scenario}_*.png")), what="--plot",
                        overwrite=args.overwrite)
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
    # the run's own time checks (T a whole number of steps dt, ...), before any compile
    from hyperno.discretize.loop._driver import check_timing

    check_timing(T, dt, 1, 0.0)
    check_simulation_size(T, dt, N, arz=arz, runs=len(names), available=available_memory())
    provider = net = None
    if args.controller == no.NO:  # the network's loop beside the exact-kernel adaptive loop
        net = no.network_provider(args.model, N=N, lam=plant.lam, mu=plant.mu,
                                  scenario=args.scenario, on_ood=args.on_ood)
        names = ["adaptive", no.NO]
    monitor = None
    if args.monitor:
        if args.controller != no.NO or arz:
            raise CLIError("--monitor watches the network of --controller adaptive-no on the 2x2 "
                           "scenario; it does not apply here.")
        from hyperno.verify import MonitoredKernels

        monitor = MonitoredKernels(net, every=10, fraction=0.5, N=N, lam=plant.lam,
                                   mu=plant.mu, scheme=scheme, margin_every=50,
                                   margin_travel=0.05)
    if args.controller != "open-loop":
        # the controller's kernel solver needs at least the kernel triangles
        check_kernel_memory(N, plot=False, available=available_memory(), command="simulate")
        if args.backend == "compiled":
            _announce_compile(N)
        provider = ExactKernels.for_grid(plant.lam, plant.mu, N, backend=args.backend)
    built = None
    if args.loop == "compiled":
        # built (or loaded) here, before the runs, so that their times are the simulation's
        built = _build_compiled_loops(plant, N, scheme, names, exact=provider is not None)
    print(f"scenario {args.scenario}: "
          + (f"ARZ finite-volume scheme {sc.fv_scheme}" if arz else
             f"2x2 plant scheme {scheme}, {args.loop} loop")
          + f", dt = {dt:g} s, N = {N}, T = {T:g} s"
          + ("" if args.controller == "open-loop" else f", {args.backend} kernel solver"))
    if built is not None:
        if no.NO in names:
            built += ("; the network's loop is built (or loaded) in its run" if monitor is None
                      else "; the monitored network is called from Python at each kernel "
                      "update (the monitor's checks run outside the C step)")
        print(built)
    runs = {}
    blew_up: list[str] = []
    for name in names:
        t0 = time.perf_counter()
        ctrl = (_controller(name, sc.adaptation, provider) if name != no.NO else
                AdaptiveBackstepping(provider=monitor or net, options=sc.adaptation,
                                     name=no.NO))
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
        used = (f" ({net.fallback_count} of them used the exact gains instead)"
                if args.on_ood == "fallback" else "")
        print(f"network {args.model}: {net.ood_count} of {net.calls} gain evaluations out of "
              f"distribution{used}; gain error along its run: max relative "
              f"{errors['rel'].max():.3e} (at t = {errors['t'][np.argmax(errors['rel'])]:g} s), "
              f"max absolute {errors['abs'].max():.3e}")
        if monitor is not None:
            print(monitor.summary())
        if net.ood_count and args.on_ood == "count":
            log.warning("%d of %d network evaluations (%.0f %%) were outside the model's "
                        "training distribution: its gains there are extrapolations and the run "
                        "above is not a test of the model; --on-ood fallback uses the exact "
                        "gains there", net.ood_count, net.calls, 100 * net.ood_count / net.calls)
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


LOOP_KINDS = {"open-loop": "plant-input", "backstepping": "plant-gains",
              "adaptive": "adaptive-exact"}
"""The compiled loop library each controller of ``simulate --loop compiled`` runs (with the
exact kernels: the network's loop, adaptive-no, calls its provider from Python)."""

# Wall time of building one compiled closed loop (CasADi graph, C generation, gcc) with an
# empty cache, each in a fresh process, on the shared 2-core dev VM under load 4.7-6.2 from
# parallel work (2026-12-22, loop_functions' first call): the adaptive loop with the exact
# kernels composed in 16.6 s at N = 10, 17.0 and 24.7 s at N = 20, 42.6 s at N = 40, 144 s at
# N = 80; the plant-only loop (open loop, backstepping) 1.5 s at N = 20, 11.4 s at N = 80. The
# C grows as N^2 (the kernel scheme's triangle): least squares a + c N^2 (s) below, within 25 %
# of each of those builds. Earlier, at load 8-9, the adaptive loop took 56 s at N = 20 and 245 s
# at N = 80: the time depends on the machine and its load as much as on N.
# On an idle machine a build takes about its CPU time (gcc's and the process's): 8.7 s at
# N = 20 and 25.9 s at N = 40 against 13.7 s and 46.7 s of wall time at load 6 in the same runs,
# so LOOP_IDLE_FRACTION of the estimate.
LOOP_COMPILE_S = (12.6, 0.0204)
PLANT_LOOP_COMPILE_S = (0.9, 0.00164)
LOOP_IDLE_FRACTION = 0.6


def loop_compile_seconds(N: int, kind: str) -> float:
    """Rough wall time (s) of building the compiled loop ``kind`` for grid ``N`` on the shared
    2-core machine at load 5-6 (see :data:`LOOP_COMPILE_S`; an idle one takes less)."""
    a, c = PLANT_LOOP_COMPILE_S if kind.startswith("plant") else LOOP_COMPILE_S
    return a + c * N**2


def _build_compiled_loops(plant, N: int, scheme: str, names: list[str], *, exact: bool) -> str:
    """Build or load the compiled loops the runs ``names`` need, saying beforehand how long a
    build takes when a library is not in the cache; return the line that reports its time."""
    from hyperno.discretize.compiled._compiled_loop import loop_functions
    from hyperno.symbolic import default_cache_dir

    kinds = sorted({LOOP_KINDS[n] for n in names if n in LOOP_KINDS
                    and (exact or LOOP_KINDS[n] == "plant-input")})
    cache = default_cache_dir()

    def cached(kind: str) -> bool:
        try:
            return any(cache.glob(f"hyperno_loop_{kind.replace('-', '_')}_N{N}_*.so"))
        except OSError:
            return False

    missing = [k for k in kinds if not cached(k)]
    if missing:
        est = sum(loop_compile_seconds(N, k) for k in missing)
        log.info("compiling the C closed loop for N = %d (%s), first time for this grid only "
                 "(cached afterwards): %s on a 2-core machine loaded by parallel work, %s on an "
                 "idle one (it grows as N^2); --loop numpy needs no compile", N,
                 ", ".join(missing), seconds_text(est),
                 seconds_text(LOOP_IDLE_FRACTION * est).removeprefix("about "))
        for kind in missing:  # the library's own notice of the same build is left out
            logging.getLogger(CODEGEN_LOGGER).addFilter(
                _SameCompileNotice(N, f"hyperno_loop_{kind.replace('-', '_')}"))
    t0 = time.perf_counter()
    with progress(f"building the C closed loop for N = {N}" if missing
                  else f"loading the C closed loop for N = {N}"):
        for kind in kinds:
            loop_functions(plant.lam, plant.mu, N, scheme=scheme, kind=kind)
    return (f"compiled loop for N = {N}: {'built' if missing else 'loaded from the cache'} in "
            f"{time.perf_counter() - t0:.1f} s (apart from the run times below)")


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



def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``simulate`` on ``subparsers``; returns its parser."""
    from hyperno import SCENARIOS
    from hyperno.discretize import BACKENDS, LOOP_BACKENDS, SCHEMES

    from ._simulate_no import ON_OOD_CLI

    scenarios = {name: f() for name, f in SCENARIOS.items()}

    def per_scenario(attr: str, unit: str = "") -> str:
        return ", ".join(f"{getattr(sc, attr):g}{unit} for {name}"
                         for name, sc in scenarios.items())

    s = add_command(
        subparsers, "simulate",
        "run a scenario in open loop and under a controller, and plot it",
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
    s.add_argument("--on-ood", choices=list(ON_OOD_CLI), default="count",
                   help="--controller adaptive-no: what a gain evaluation whose estimates are "
                        "out of the network's training distribution does: count (use the "
                        "network's gains anyway, the default) or fallback (use the exact gains "
                        "for that step; the count of such steps is printed)")
    s.add_argument("--monitor", action="store_true",
                   help="with adaptive-no (2x2): wrap the network in "
                        "hyperno.verify.MonitoredKernels (every 10 steps the exact gains and the "
                        "frozen stability margin at the estimates; exact gains while the "
                        "network's error is at or above half the margin) and print its record")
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
    add_overwrite(s, "the scenario's figures in --plot")

    return s
