"""Standalone C export of the kernel solver: source, header, an example program and a Makefile."""

from __future__ import annotations

from pathlib import Path

from hyperno.discretize import GoursatScheme, build_kernel_functions
from hyperno.symbolic import KernelForm, generate_c

from ._outputs import check_output_dir
from ._scenarios import PAPER_R, PAPER_SIGMA

EXAMPLE_C = r"""/* Example: evaluate the hyperno kernel gains K(1, xi) for the paper-2x2 plant.
 * Build:  {gcc}
 * Prints one line per grid point: xi_j  Ku(1, xi_j)  Km(1, xi_j)
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "{name}.h"

#define N {N}

int main(void) {{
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
  for (int j = 0; j <= N; ++j) printf("%.17g %.17g %.17g\n", (double)j / N, Ku[j], Km[j]);
  free(arg); free(res); free(iw); free(w);
  return 0;
}}
"""

MAKEFILE = """# Build the example that prints K(1, xi) for the paper-2x2 plant.
example: {name}.c example.c {name}.h
\t{gcc_cmd}
"""


def export_c(out: Path, N: int, *, lam: float = 1.0, mu: float = 1.0,
             kernel_form: KernelForm = "corrected", name: str = "hyperno_kernels") -> list[Path]:
    """Write ``name.c``, ``name.h``, ``example.c`` and a ``Makefile`` into ``out``.

    The library has two functions: ``name`` (the whole triangle, rows in storage order) and
    ``name_gain`` (``K(1, xi)``), both with inputs ``c1, c2, c3, c4`` (length ``N+1``) and ``r``.
    ``gcc -O2 out/*.c -lm`` builds the example.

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
    out.mkdir(parents=True, exist_ok=True)
    src = generate_c([tri, gain], name, out, with_header=True)
    gcc = f"gcc -O2 {out}/*.c -lm -o {out}/example"
    s1, s2, s3, s4 = PAPER_SIGMA
    example = out / "example.c"
    example.write_text(EXAMPLE_C.format(gcc=gcc, name=name, N=N, r=PAPER_R, s1=s1, s2=s2, s3=s3,
                                        s4=s4, fn=f"{name}_gain"))
    makefile = out / "Makefile"
    makefile.write_text(MAKEFILE.format(name=name, gcc_cmd=f"gcc -O2 {name}.c example.c -lm "
                                                              "-o example"))
    return [src, out / f"{name}.h", example, makefile]
