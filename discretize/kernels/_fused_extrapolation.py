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

/* corrections -(a h^2 + e_c h^3) of coarse row a, classes 0 (c0) and 1 (c1), positions b <= a;
   e3: E_1 of row 3 (for rows 0-2); d: scratch of 2 m */
static void corr_row(int N, int M, const double *F, const double *H, int a, const double *e3,
                     double *d, double *c0, double *c1) {
    const int n = N + 1, m = N / 2 + 1;
    const double *h = H + (long)a * m, *f = F + (long)(2 * a) * n;
    for (int b = 0; b <= a; b++) d[b] = h[b] - f[2 * b];
    if (M == 1) {
        for (int b = 0; b <= a; b++) { double v = d[b] * (-1.0 / 3.0); c0[b] = v; c1[b] = v; }
        return;
    }
    double *e = d + m;  /* E_1 of this row */
    if (a < 3) {
        for (int b = 0; b <= a; b++) e[b] = e3[b];
    } else {
        e[0] = (d[0] - 1.5 * d[1] + 0.5 * d[3]) * (-1.0 / 8.0);
        for (int b = 1; b < a; b++) e[b] = d[b] + (-0.5 * (d[b - 1] + d[b + 1]));
        e[a] = d[a] - 1.5 * d[a - 1] + 0.5 * d[a - 3];
        for (int b = 2; b < a; b += 2) e[b] *= -1.0 / 8.0;
        for (int b = 1; b < a; b += 2) e[b] *= 1.0 / 8.0;
        e[a] *= (a & 1) ? (1.0 / 8.0) : (-1.0 / 8.0);
    }
    for (int b = 0; b <= a; b += 2) {
        double A = d[b] * (-1.0 / 3.0);
        c0[b] = A;
        c1[b] = A - e[b];
    }
    for (int b = 1; b <= a; b += 2) {
        double A = (d[b] - 8.0 * e[b]) * (-1.0 / 3.0);
        c0[b] = A;
        c1[b] = A - e[b];
    }
}

/* E_1 of row 3 (M = 2; needs m >= 4) */
static void e_row3(int N, const double *F, const double *H, double *d, double *e3) {
    const int n = N + 1, m = N / 2 + 1;
    const double *h = H + 3L * m, *f = F + 6L * n;
    for (int b = 0; b <= 3; b++) d[b] = h[b] - f[2 * b];
    e3[0] = (d[0] - 1.5 * d[1] + 0.5 * d[3]) * (-1.0 / 8.0);
    e3[1] = (d[1] + (-0.5 * (d[0] + d[2]))) * (1.0 / 8.0);
    e3[2] = (d[2] + (-0.5 * (d[1] + d[3]))) * (-1.0 / 8.0);
    e3[3] = (d[3] - 1.5 * d[2] + 0.5 * d[0]) * (1.0 / 8.0);
}

/* the correction of every fine position k of a coarse row: c0 at even k, the mean of the two
   c1 neighbours at odd k (R[k], k <= 2a + 1; k = 2a + 1 reads past the row: replaced below) */
static void fine_row(int a, int n, const double *c0, const double *c1, double *R) {
    for (int b = 0; b <= a; b++) R[2 * b] = c0[b];
    for (int b = 0; b < a; b++) R[2 * b + 1] = 0.5 * (c1[b] + c1[b + 1]);
    if (2 * a + 1 < n) R[2 * a + 1] = NAN;
}

/* F: fine rows (n x n, row i position k = i - j, NaN past k = i); H: coarse rows (m x m);
   out: n x n like F, or F itself (in place); work: 6 m + 2 n doubles. */
void hyperno_extrapolate(int N, int M, const double *F, const double *H, double *out,
                         double *work) {
    const int n = N + 1, m = N / 2 + 1;
    double *d = work, e3[4];
    double *c0a = work + 2 * m, *c1a = work + 3 * m, *c0b = work + 4 * m, *c1b = work + 5 * m;
    double *Ra = work + 6 * m, *Rb = work + 6 * m + n;
    const int in_place = out == F;  /* then past each row's end F's NaN stay: not rewritten */
    if (M == 2) e_row3(N, F, H, d, e3);
    corr_row(N, M, F, H, 0, e3, d, c0a, c1a);
    fine_row(0, n, c0a, c1a, Ra);
    for (int a = 0; a < m; a++) {
        const int i = 2 * a;
        const double *f = F + (long)i * n;
        double *o = out + (long)i * n;
        for (int k = 0; k <= i; k++) o[k] = f[k] + Ra[k];
        if (!in_place) for (int k = i + 1; k < n; k++) o[k] = NAN;
        if (a == m - 1) break;
        corr_row(N, M, F, H, a + 1, e3, d, c0b, c1b);
        fine_row(a + 1, n, c0b, c1b, Rb);
        f += n;
        o += n;
        for (int k = 0; k <= i; k++) o[k] = 0.5 * (Ra[k] + Rb[k]) + f[k];
        o[i + 1] = f[i + 1] + 0.5 * (c1a[a] + c1b[a + 1]);
        if (!in_place) for (int k = i + 2; k < n; k++) o[k] = NAN;
        double *t = c0a; c0a = c0b; c0b = t;
        t = c1a; c1a = c1b; c1b = t;
        t = Ra; Ra = Rb; Rb = t;
    }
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
