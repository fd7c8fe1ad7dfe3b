r"""The Richardson extrapolation of one kernel (:func:`._richardson.extrapolate_kernel`) as one
pass of hand-written C, for up to two characteristic classes (``M <= 2``: ``lam = mu``, or a
fractional ``lam/mu``).

The numpy path builds the grid difference ``D``, the class term ``E_1``, the corrections and the
fine-grid interpolation as separate whole-array passes (about 7 passes over the fine arrays per
kernel, 2.8x a plain solve at ``N = 400``). Every one of those steps is local along a row of the
``N/2`` grid (in ``(i, k)`` storage), except that rows 0-2 take ``E_1`` of row 3, so the C walks
the coarse rows once: it forms the corrections of coarse row ``a + 1`` from ``D`` of that row
alone, and writes fine rows ``2a`` and ``2a + 1`` from the corrections of coarse rows ``a`` and
``a + 1``. It reads each kernel once and writes the result once, with the same operations in the
same order as the numpy path (``tests/test_fused_extrapolation.py`` compares the two bit for
bit). In place (``out`` the fine kernel's own storage, as :func:`._richardson.richardson_solution`
calls it) it touches only the triangle: the NaN past each row's end are already there.
"""

from __future__ import annotations

import ctypes
import functools
import logging

import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import CompilerError, compile_c
from hyperno.symbolic._codegen import DEFAULT_FLAGS

log = logging.getLogger(__name__)

SOURCE = r"""
#include <math.h>

/* the corrections -(a h^2 + e_c h^3) of coarse row a at every fine position k <= 2a + 1:
   R[2b] = class 0 at coarse position b, R[2b + 1] = the mean of class 1 at b and b + 1
   (k = 2a + 1 reads past the row: NaN, replaced by the caller); c1: class 1 at b <= a.
   f: fine row 2a, h: coarse row a (both in (i, k) storage); e3: E_1 of row 3 (for rows
   0-2); d: scratch of 2 m. Three passes over the row (D, E_1, the classes and R). */
static void corr_row(int N, int M, const double *f, const double *h, int a, const double *e3,
                     double *d, double *c1, double *R) {
    const int n = N + 1, m = N / 2 + 1;
    for (int b = 0; b <= a; b++) d[b] = h[b] - f[2 * b];
    if (M == 1) {
        for (int b = 0; b <= a; b++) { double v = d[b] * (-1.0 / 3.0); R[2 * b] = v; c1[b] = v; }
    } else {
        double *e = d + m;  /* E_1 of this row */
        if (a < 3) {
            for (int b = 0; b <= a; b++) e[b] = e3[b];
        } else {
            e[0] = (d[0] - 1.5 * d[1] + 0.5 * d[3]) * (-1.0 / 8.0);
            for (int b = 1; b < a; b++)
                e[b] = (d[b] + (-0.5 * (d[b - 1] + d[b + 1])))
                       * ((b & 1) ? (1.0 / 8.0) : (-1.0 / 8.0));
            e[a] = (d[a] - 1.5 * d[a - 1] + 0.5 * d[a - 3])
                   * ((a & 1) ? (1.0 / 8.0) : (-1.0 / 8.0));
        }
        /* b in pairs (even: A = D / -3, odd: (D - 8 E_1) / -3), and R at 4p .. 4p + 2 */
        int b = 0;
        for (; b + 1 <= a; b += 2) {
            double A0 = d[b] * (-1.0 / 3.0), A1 = (d[b + 1] - 8.0 * e[b + 1]) * (-1.0 / 3.0);
            double u0 = A0 - e[b], u1 = A1 - e[b + 1];
            c1[b] = u0;
            c1[b + 1] = u1;
            R[2 * b] = A0;
            R[2 * b + 1] = 0.5 * (u0 + u1);
            R[2 * b + 2] = A1;
        }
        if (b == a) {
            double A0 = d[b] * (-1.0 / 3.0);
            c1[b] = A0 - e[b];
            R[2 * b] = A0;
        }
        for (b = 1; b < a; b += 2) R[2 * b + 1] = 0.5 * (c1[b] + c1[b + 1]);
        if (2 * a + 1 < n) R[2 * a + 1] = NAN;
        return;
    }
    for (int b = 0; b < a; b++) R[2 * b + 1] = 0.5 * (c1[b] + c1[b + 1]);
    if (2 * a + 1 < n) R[2 * a + 1] = NAN;
}

/* E_1 of row 3 (M = 2; needs m >= 4); f: fine row 6, h: coarse row 3 */
static void e_row3(const double *f, const double *h, double *d, double *e3) {
    for (int b = 0; b <= 3; b++) d[b] = h[b] - f[2 * b];
    e3[0] = (d[0] - 1.5 * d[1] + 0.5 * d[3]) * (-1.0 / 8.0);
    e3[1] = (d[1] + (-0.5 * (d[0] + d[2]))) * (1.0 / 8.0);
    e3[2] = (d[2] + (-0.5 * (d[1] + d[3]))) * (-1.0 / 8.0);
    e3[3] = (d[3] - 1.5 * d[2] + 0.5 * d[0]) * (1.0 / 8.0);
}

/* the pass of one kernel, coarse row by coarse row (so that a caller can interleave it with
   the marches that make its rows) */
typedef struct { double *d, *c1a, *c1b, *Ra, *Rb; double e3[4]; } xrows;

/* work: 6 m + 2 n doubles */
static void x_init(xrows *x, int N, double *work) {
    const int n = N + 1, m = N / 2 + 1;
    x->d = work;
    x->c1a = work + 2 * m; x->c1b = work + 3 * m;
    x->Ra = work + 6 * m; x->Rb = work + 6 * m + n;
}

/* needs fine row 0 and coarse row 0 (h0; M = 2: fine row 6 and coarse row 3, h3, too) */
static void x_start(xrows *x, int N, int M, const double *F, const double *h0,
                    const double *h3) {
    const int n = N + 1;
    if (M == 2) e_row3(F + 6L * n, h3, x->d, x->e3);
    corr_row(N, M, F, h0, 0, x->e3, x->d, x->c1a, x->Ra);
}

/* fine rows 2a and 2a + 1 into out; needs fine rows <= 2a + 2 and coarse row a + 1 (hnext;
   unused for the last coarse row) */
static void x_rows(xrows *x, int N, int M, const double *F, const double *hnext, double *out,
                   int in_place, int a) {
    const int n = N + 1, m = N / 2 + 1;
    const int i = 2 * a;
    const double *f = F + (long)i * n;
    double *o = out + (long)i * n;
    const double *Ra = x->Ra;
    /* in place, o and f are the same row: loops on o alone (a runtime overlap check would
       send a loop over both to its scalar version) */
    if (in_place) {
        for (int k = 0; k <= i; k++) o[k] = o[k] + Ra[k];
    } else {
        for (int k = 0; k <= i; k++) o[k] = f[k] + Ra[k];
        for (int k = i + 1; k < n; k++) o[k] = NAN;
    }
    if (a == m - 1) return;
    corr_row(N, M, F + (long)(i + 2) * n, hnext, a + 1, x->e3, x->d, x->c1b, x->Rb);
    const double *Rb = x->Rb;
    f += n;
    o += n;
    if (in_place) {
        for (int k = 0; k <= i; k++) o[k] = 0.5 * (Ra[k] + Rb[k]) + o[k];
    } else {
        for (int k = 0; k <= i; k++) o[k] = 0.5 * (Ra[k] + Rb[k]) + f[k];
        for (int k = i + 2; k < n; k++) o[k] = NAN;
    }
    o[i + 1] = f[i + 1] + 0.5 * (x->c1a[a] + x->c1b[a + 1]);
    double *t = x->c1a; x->c1a = x->c1b; x->c1b = t;
    t = x->Ra; x->Ra = x->Rb; x->Rb = t;
}

/* F: fine rows (n x n, row i position k = i - j, NaN past k = i); H: coarse rows (m x m);
   out: n x n like F, or F itself (in place: past each row's end F's NaN stay, not rewritten);
   work: 6 m + 2 n doubles. */
void hyperno_extrapolate(int N, int M, const double *F, const double *H, double *out,
                         double *work) {
    const int m = N / 2 + 1;
    xrows x;
    x_init(&x, N, work);
    x_start(&x, N, M, F, H, H + 3L * m);
    for (int a = 0; a < m; a++)
        x_rows(&x, N, M, F, a + 1 < m ? H + (long)(a + 1) * m : H, out, out == F, a);
}

/* the extrapolated last row (x = 1) alone, from the last fine row f (n) and the last coarse
   row h (m): row N of hyperno_extrapolate's result (the same operations); needs M = 1, or
   M = 2 and m >= 4. work: 6 m + 2 n doubles. */
void hyperno_extrapolate_last(int N, int M, const double *f, const double *h, double *out,
                              double *work) {
    const int n = N + 1, m = N / 2 + 1;
    xrows x = {0};  /* e3 is read for rows 0-2 only, not here */
    x_init(&x, N, work);
    corr_row(N, M, f, h, m - 1, x.e3, x.d, x.c1a, x.Ra);
    for (int k = 0; k < n; k++) out[k] = f[k] + x.Ra[k];
}
"""


@functools.lru_cache(maxsize=1)
def _library() -> ctypes._CFuncPtr | None:
    """The compiled pass, or None (logged once) if no compiler is available."""
    try:
        # no contraction into FMA: the numpy path's roundings, operation for operation
        lib = compile_c(SOURCE, "hyperno_extrapolate",
                        flags=(*DEFAULT_FLAGS, "-ffp-contract=off"))
    except CompilerError as exc:
        log.warning("the fused extrapolation could not be compiled (%s); using numpy", exc)
        return None
    f = ctypes.CDLL(str(lib.path)).hyperno_extrapolate
    p = ctypes.c_void_p
    f.argtypes = [ctypes.c_int, ctypes.c_int, p, p, p, p]
    f.restype = None
    return f


def fused_extrapolation(F: NDArray[np.float64], H: NDArray[np.float64], M: int,
                        out: NDArray[np.float64]) -> bool:
    """Write the extrapolated kernel into ``out`` (n, n) from ``F`` (n, n) and ``H`` (m, m),
    all in ``(i, k)`` storage (:func:`._richardson.rows_by_k`), ``M`` in (1, 2); False (nothing
    written) if the C pass is not available."""
    f = _library()
    if f is None:
        return False
    N = F.shape[0] - 1
    m = N // 2 + 1
    if M not in (1, 2) or (M == 2 and m < 6) or H.shape != (m, m) or out.shape != F.shape:
        raise ValueError(f"fused extrapolation: M = {M}, shapes {F.shape}, {H.shape}")
    F = np.ascontiguousarray(F, dtype=np.float64)
    H = np.ascontiguousarray(H, dtype=np.float64)
    if not out.flags.c_contiguous or out.dtype != np.float64:
        raise ValueError("out must be C-contiguous float64")
    work = np.empty(6 * m + 2 * (N + 1))
    f(N, M, F.ctypes.data, H.ctypes.data, out.ctypes.data, work.ctypes.data)
    return True
