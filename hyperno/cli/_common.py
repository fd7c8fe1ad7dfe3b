"""What the subcommands share: argument types, the help formatter, the CLI's error, progress
and memory estimates, compile notices, and the one error report and logging set-up of
:func:`hyperno.cli.main`. Imports no subcommand."""


import argparse
import contextlib
import logging
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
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
# 28.9 s at 2000, 76.6 s at 4000, fitted as a + b N + c N^2 (s). Wall time with an empty cache
# under load 5-5.5 from parallel work (2026-12-22, the first KernelSolver.gain in a fresh
# process): 1.6 s at N = 20, 9.1 s at 200, 31.6 s at 1000, i.e. up to COMPILE_LOAD_FACTOR times
# the idle fit (which overstates small grids: its constant).
COMPILE_S = (3.0, 0.01, 2.5e-6)
COMPILE_LOAD_FACTOR = 2.0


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
                action.required or "(default" in (action.help or ""):
            # "is": a default of 0 is shown; a help that states its default says it once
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
    2-core machine (:data:`COMPILE_LOAD_FACTOR` times that on one loaded by parallel work)."""
    a, b, c = COMPILE_S
    return a + b * N + c * N**2


def seconds_text(s: float) -> str:
    """``"about 23 s"``, or ``"about 4 minutes"`` from 90 s on."""
    return f"about {s / 60:.0f} minutes" if s >= 90 else f"about {s:.0f} s"


CODEGEN_LOGGER = "hyperno.symbolic._codegen"


class _SameCompileNotice(logging.Filter):
    """Drops the library's own ``compiling hyperno_kernels_N<N> ...`` message once, after the
    command line has announced that compilation (with its time estimate) itself."""

    def __init__(self, N: int, library: str = "hyperno_kernels") -> None:
        super().__init__()
        self.library = f"{library}_N{N}"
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
        log.info("compiling the kernel solver for N = %d (first time for this grid, cached "
                 "afterwards): %s on an idle 2-core machine, up to %s on one loaded by parallel "
                 "work (it grows with N)%s", N, seconds_text(est),
                 seconds_text(COMPILE_LOAD_FACTOR * est).removeprefix("about "),
                 "; --backend numpy needs no compile" if est > 60 else "")
        logging.getLogger(CODEGEN_LOGGER).addFilter(_SameCompileNotice(N))



def add_command(subparsers: argparse._SubParsersAction, name: str, help_: str,
                func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
    """Register subcommand ``name`` running ``func``; its description is ``help_`` as a
    sentence."""
    sp = subparsers.add_parser(name, help=help_, description=help_[0].upper() + help_[1:] + ".",
                               formatter_class=_HelpFormatter)
    sp.set_defaults(func=func)
    return sp


# --------------------------------------------------------------------------------------------
# errors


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


def _debug_traceback(debug: bool) -> None:
    if debug:
        traceback.print_exc(file=sys.stderr)


