"""The ``hyperno`` parser and entry point: registers each subcommand's module and runs the chosen
one under one error report.

Exit status: 0 on success; 1 when a closed-loop simulation blew up; 2 for an error in the input
or the environment (a bad option value, an unwritable output path, a missing C compiler, too
little memory), reported in one line; 3 for an internal error (a bug), also reported in one
line. ``--debug`` (or ``-v``) shows debug messages and the full traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hyperno._validation import HypernoError

from . import _codegen, _dataset, _kernel, _reproduce, _rl, _simulate, _train
from ._common import (
    EXIT_ERROR,
    EXIT_INTERNAL,
    ArgumentParser,
    _compiler_message,
    _debug_traceback,
    _HelpFormatter,
    _logging_to_stderr,
    _report,
)
from .verify import _bounds, _certify

SUBCOMMANDS = (_kernel, _simulate, _codegen, _dataset, _train, _bounds, _rl, _reproduce,
               _certify)
"""The subcommand modules, in the order ``hyperno --help`` lists them; each has
``add_subcommand(subparsers) -> ArgumentParser``."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``hyperno`` command."""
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
    for module in SUBCOMMANDS:
        sp = module.add_subcommand(sub)
        sp.formatter_class = _HelpFormatter
        sp.add_argument("-v", "--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show debug messages, and the full traceback of an error")
    return p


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



if __name__ == "__main__":
    sys.exit(main())
