"""Standalone C export of the kernel solver, or of a trained gain network: source, header, an
example program and a Makefile.

Both libraries export a gain function with the same signature (inputs ``c1, c2, c3, c4``,
``N+1`` samples each, and ``r``; outputs ``Ku(1, xi_j)``, ``Km(1, xi_j)``), so one example
program serves both: it prints the gains of the paper-2x2 plant, or with the argument ``time``
the time of one call (microseconds, best of 7 blocks).
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from hyperno._scenarios import PAPER_R, PAPER_SIGMA
from hyperno.discretize import GoursatScheme, build_kernel_functions
from hyperno.symbolic import KernelForm, generate_c

from ._common import EXIT_OK, CLIError, _grid_size, _positive_float, add_command, progress
from ._outputs import add_overwrite, check_output_dir, refuse_existing

EXAMPLE_C = r"""/* Example: evaluate the {what} K(1, xi) for the paper-2x2 plant.
 * Build:  {gcc}
 * Prints one line per grid point: xi_j  Ku(1, xi_j)  Km(1, xi_j)
 * With the argument "time": the time of one call in microseconds (best of 7 blocks).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "{name}.h"

#define N {N}

static double now(void) {{
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}}

int main(int argc, char **argv) {{
  static casadi_real c1[N + 1], c2[N + 1], c3[N + 1], c4[N + 1], Ku[N + 1], Km[N + 1];
  casadi_real r = {r!r};
  for (int i = 0; i <= N; ++i) {{
    double x = (double)i / N;
    c1[i] = cos({s1!r} * acos(x));
    c2[i] = cos({s2!r} * acos(x));
    c3[i] = sin(1.0 - {s3!r} * x) + 1.0;
    c4[i] = cos({s4!r} * x);
  }}
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  if ({fn}_work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
  const casadi_real **arg = malloc(sz_arg * sizeof(*arg));
  casadi_real **res = malloc(sz_res * sizeof(*res));
  casadi_int *iw = malloc((sz_iw > 0 ? sz_iw : 1) * sizeof(*iw));
  casadi_real *w = malloc((sz_w > 0 ? sz_w : 1) * sizeof(*w));
  if (!arg || !res || !iw || !w) return 2;
  arg[0] = c1; arg[1] = c2; arg[2] = c3; arg[3] = c4; arg[4] = &r;
  res[0] = Ku; res[1] = Km;
  if ({fn}(arg, res, iw, w, 0)) return 3;
  if (argc > 1 && strcmp(argv[1], "time") == 0) {{
    double best = 1e30;
    int reps = 2000;
    for (int b = 0; b < 7; ++b) {{
      double t0 = now();
      for (int k = 0; k < reps; ++k) {fn}(arg, res, iw, w, 0);
      double t = (now() - t0) / reps;
      if (t < best) best = t;
    }}
    printf("%.3f us per call\n", 1e6 * best);
    return 0;
  }}
  for (int j = 0; j <= N; ++j) printf("%.17g %.17g %.17g\n", (double)j / N, Ku[j], Km[j]);
  free(arg); free(res); free(iw); free(w);
  return 0;
}}
"""

MAKEFILE = """# Build the example that prints the {what} K(1, xi) for the paper-2x2 plant.
example: {name}.c example.c {name}.h
\t{gcc_cmd}
"""


def _write_library(out: Path, functions: list, name: str, fn: str, N: int, what: str
                   ) -> list[Path]:
    """Write ``name.c``/``name.h`` for ``functions``, ``example.c`` calling ``fn`` on the
    paper-2x2 plant's coefficients sampled on ``N`` intervals, and a ``Makefile``."""
    out.mkdir(parents=True, exist_ok=True)
    src = generate_c(functions, name, out, with_header=True)
    gcc = build_command(out)
    s1, s2, s3, s4 = PAPER_SIGMA
    example = out / "example.c"
    example.write_text(EXAMPLE_C.format(gcc=gcc, name=name, N=N, r=PAPER_R, s1=s1, s2=s2, s3=s3,
                                        s4=s4, fn=fn, what=what))
    makefile = out / "Makefile"
    makefile.write_text(MAKEFILE.format(name=name, what=what,
                                        gcc_cmd=f"gcc -O2 {name}.c example.c -lm -o example"))
    return [src, out / f"{name}.h", example, makefile]


def build_command(out: Path) -> str:
    """The shell command that builds the example in ``out`` (the path shell-quoted; the
    ``*.c`` outside the quotes, so that the shell expands it)."""
    q = shlex.quote(str(out))
    return f"gcc -O2 {q}/*.c -lm -o {q}/example"


def _library_files(out: Path, name: str) -> list[Path]:
    """The files :func:`_write_library` writes into ``out`` for the library ``name``."""
    return [out / f"{name}.c", out / f"{name}.h", out / "example.c", out / "Makefile"]


def export_c(out: Path, N: int, *, lam: float = 1.0, mu: float = 1.0,
             kernel_form: KernelForm = "corrected", name: str = "hyperno_kernels") -> list[Path]:
    """Write ``name.c``, ``name.h``, ``example.c`` and a ``Makefile`` into ``out``.

    The library has two functions: ``name`` (the whole triangle, rows in storage order) and
    ``name_gain`` (``K(1, xi)``), both with inputs ``c1, c2, c3, c4`` (length ``N+1``) and ``r``.
    ``gcc -O2 out/*.c -lm -o out/example`` builds the example.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    NotADirectoryError, PermissionError
        ``out`` is a file, or cannot be created or written (checked before any work).
    """
    out = check_output_dir(out, what="output folder")
    scheme = GoursatScheme(lam, mu, N, kernel_form)
    tri, gain = build_kernel_functions(scheme, names=(name, f"{name}_gain"))
    return _write_library(out, [tri, gain], name, f"{name}_gain", N, "hyperno kernel gains")


def export_network_c(out: Path, model_path: str | Path, *, name: str = "hyperno_net"
                     ) -> tuple[list[Path], object]:
    """Write the trained gain network of checkpoint ``model_path`` as C into ``out``.

    The library has one function, ``name_gain``, with the signature of the kernel solver's gain
    function (inputs ``c1..c4`` of length ``N+1`` and ``r``; outputs ``Ku``, ``Km``); see
    :func:`hyperno.learn._export.network_gain_function`. ``gcc -O2 out/*.c -lm -o
    out/example`` builds the example.

    Returns
    -------
    (list of Path, Checkpoint)
        The files written and the loaded checkpoint.

    Raises
    ------
    CheckpointError
        The checkpoint is missing, truncated, of another format or hyperno version.
    ExportError
        The checkpoint's preset cannot be exported (only ``gain``, and ``scaled`` without a
        coarse prior, such as the shipped ``paper-2x2-loop``).
    """
    from hyperno.learn._export import network_gain_function
    from hyperno.learn._train import load_checkpoint

    out = check_output_dir(out, what="--out")
    ck = load_checkpoint(model_path)
    f = network_gain_function(ck.model, name=f"{name}_gain")
    files = _write_library(out, [f], name, f"{name}_gain", ck.config.N,
                           f"gains of the trained network {Path(model_path).name}")
    return files, ck


def run_codegen_model(args: object) -> int:
    """``hyperno codegen --model CKPT --out DIR``: write the network's C (see
    :func:`export_network_c`); refuse the kernel solver's options, which the checkpoint fixes."""

    given = [f"--{k.replace('_', '-')}" for k in ("N", "lam", "mu")
             if getattr(args, k) is not None]
    if args.kernel_form != "corrected":  # type: ignore[attr-defined]
        given.append("--kernel-form")
    if given:
        raise CLIError(f"{', '.join(given)} cannot be combined with --model: the network's grid "
                       f"and transport speeds are those of its checkpoint "
                       f"{args.model}.")  # type: ignore[attr-defined]
    refuse_existing(_library_files(Path(args.out), "hyperno_net"),  # type: ignore[attr-defined]
                    what="--out", overwrite=args.overwrite)  # type: ignore[attr-defined]
    files, ck = export_network_c(args.out, args.model)  # type: ignore[attr-defined]
    for f in files:
        print(f"wrote {f} ({f.stat().st_size} bytes)")
    from hyperno.learn._export import multiply_adds

    cfg = ck.config
    print(f"network: preset {cfg.preset!r}, N = {cfg.N}, width {cfg.width}, depth {cfg.depth}, "
          f"{cfg.activation}; {multiply_adds(ck.model)} multiply-adds per call")
    out = Path(args.out)  # type: ignore[attr-defined]
    print(f"build the example with: {build_command(out)}  (then "
          f"{shlex.quote(str(out / 'example'))} time prints the time of one call)")
    return 0


# --------------------------------------------------------------------------------------------
# the subcommand


def _cmd_codegen(args: argparse.Namespace) -> int:
    from ._outputs import check_output_dir

    if args.model is not None:
        return run_codegen_model(args)
    out = check_output_dir(args.out, what="--out")
    refuse_existing(_library_files(out, "hyperno_kernels"), what="--out",
                    overwrite=args.overwrite)
    N, lam, mu = (200 if args.N is None else args.N, 1.0 if args.lam is None else args.lam,
                  1.0 if args.mu is None else args.mu)
    with progress(f"generating C for N = {N}"):
        files = export_c(out, N, lam=lam, mu=mu, kernel_form=args.kernel_form)
    for f in files:
        print(f"wrote {f} ({f.stat().st_size} bytes)")
    print(f"build the example with: {build_command(out)}  (then "
          f"{shlex.quote(str(out / 'example'))} time prints the time of one call)")
    return EXIT_OK



def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``codegen`` on ``subparsers``; returns its parser."""
    from hyperno.symbolic import KERNEL_FORMS

    c = add_command(
        subparsers, "codegen",
        "write standalone C for the kernel solver (or, with --model, a "
        "trained gain network), an example and a Makefile", _cmd_codegen)
    c.add_argument("--N", type=_grid_size, default=None,
                   help="grid intervals (>= 2); default 200 (with --model: the checkpoint's)")
    c.add_argument("--out", required=True, metavar="DIR",
                   help="folder to write the C files into (created if missing)")
    add_overwrite(c, "the C files, example and Makefile in --out")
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

    return c
