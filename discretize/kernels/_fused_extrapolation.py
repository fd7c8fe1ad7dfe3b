r"""The Richardson extrapolation of one kernel (:func:`._richardson.extrapolate_kernel`) as one
pass of hand-written C, for up to two characteristic classes (``M <= 2``: ``lam = mu``, or a
fractional ``lam/mu``).

The numpy path builds the grid difference ``D``, the class term ``E_1``, the corrections and the
fine-grid interpolation as separate whole-array passes (about 7 passes over the fine arrays per
kernel, 2.8x a plain solve at ``N = 400``). Every one of those steps is local along a row of the
``N/2`` grid (in ``(i, k)`` storage), except that rows 0-2 take ``E_1`` of row 3, so the C walks
the coarse rows once, in place: for coarse row ``a`` it forms ``D`` and ``E_1`` of that row (two
short passes over ``N/2``-long rows), then in one pass over fine rows ``2a - 1`` and ``2a`` the
corrections of row ``a``, adds them to fine row ``2a`` and their mean with those of row
``a - 1`` to fine row ``2a - 1``, keeping row ``a``'s for the next step
(:func:`._march.march_extrapolated` calls it right after its march made those rows, while they
are in cache).
The loops handle four coarse (eight fine) positions at a time as GCC/Clang vector values, the
same operations lane by lane as the numpy path in its order, so the result is equal bit for bit
(``tests/test_fused_extrapolation.py``); issue 21 (third session) measured this pass at about
0.6x the fine march it corrects, against 0.9x for the previous version (per-row scalar steps and
separate loops for the corrections and for each output row). Out of place, the fine kernel is
copied first (NaN past each row's end); in place (``out`` the fine kernel's own storage, as
:func:`._richardson.richardson_solution` calls it) the NaN past each row's end stay NaN.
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

/* four doubles as one value (GCC/Clang vector extensions: AVX with -march=native where the
   machine has it, SSE halves or scalars elsewhere); elementwise IEEE operations, so every
   lane rounds as the scalar code does */
typedef double v4d __attribute__((vector_size(32)));
#define XPAD 8  /* padding of the scratch rows: fused_row runs in whole blocks past a row's end */
typedef long long v4l __attribute__((vector_size(32)));
static inline v4d ld4(const double *p) { v4d v; __builtin_memcpy(&v, p, sizeof v); return v; }
static inline void st4(double *p, v4d v) { __builtin_memcpy(p, &v, sizeof v); }
#if defined(__clang__) || __GNUC__ >= 12
#define SHUF4(x, y, i, j, k, l) __builtin_shufflevector(x, y, i, j, k, l)
#else
#define SHUF4(x, y, i, j, k, l) __builtin_shuffle(x, y, (v4l){i, j, k, l})
#endif

/* the corrections at coarse position b: class 0 (A, even fine k) and class 1 (u, odd fine
   k), from D and E_1 there (M = 1: one class, A = u = -D / 3) */
static inline __attribute__((always_inline)) void classes(int M, int b, double d, double e,
                                                          double *A, double *u) {
    if (M == 1) {
        *A = *u = d * (-1.0 / 3.0);
    } else {
        double a = (b & 1) ? (d - 8.0 * e) * (-1.0 / 3.0) : d * (-1.0 / 3.0);
        *A = a;
        *u = a - e;
    }
}

/* E_1 of row 3 (M = 2; needs m >= 4); f: fine row 6, h: coarse row 3 */
static void e_row3(const double *f, const double *h, double *d, double *e3) {
    for (int b = 0; b <= 3; b++) d[b] = h[b] - f[2 * b];
    e3[0] = (d[0] - 1.5 * d[1] + 0.5 * d[3]) * (-1.0 / 8.0);
    e3[1] = (d[1] + (-0.5 * (d[0] + d[2]))) * (1.0 / 8.0);
    e3[2] = (d[2] + (-0.5 * (d[1] + d[3]))) * (-1.0 / 8.0);
    e3[3] = (d[3] - 1.5 * d[2] + 0.5 * d[0]) * (1.0 / 8.0);
}

/* Coarse row a, in place. fe: fine row 2a as the march left it, fo: fine row 2a - 1 as the
   march left it (NULL: none), h: coarse row a, Ra: the corrections of coarse row a - 1 at
   fine k <= 2a - 2. Writes the corrections of row a (-(a h^2 + e_c h^3) of the class of each
   fine position k <= 2a: class 0 at coarse b for k = 2b, the mean of class 1 at b and b + 1
   for k = 2b + 1) into Rb, adds them to fe, and the mean of Ra and Rb to fo at k <= 2a - 2
   (its diagonal k = 2a - 1 is the caller's); returns class 1 at b = a. e3: E_1 of row 3 (rows
   0-2 take it); d, e: scratch of m + XPAD; Ra, Rb: n + XPAD. Two passes over the coarse row
   (D; E_1), then one over both fine rows, four coarse positions (eight fine ones) at a time,
   in whole blocks: a block that passes a row's end reads h's padding (XPAD) and adds to fe,
   fo past their ends, where they hold NaN (the sum stays NaN), inside their storage (n
   values; the last blocks of the last rows are done one position at a time). The same
   operations, lane by lane, as the numpy passes. */
static inline __attribute__((always_inline)) double fused_row(
        int M, int n, int a, double *restrict fe, double *restrict fo, const double *restrict h,
        const double *restrict e3, double *restrict d, double *restrict e,
        const double *restrict Ra, double *restrict Rb) {
    int b = 0;
    /* D = h - fe[2b] in whole blocks (past the row's end: fe's padding, h's XPAD), inside
       fe's storage */
    for (; b <= a && 2 * b + 8 <= n; b += 4)
        st4(d + b, ld4(h + b) - SHUF4(ld4(fe + 2 * b), ld4(fe + 2 * b + 4), 0, 2, 4, 6));
    for (; b <= a; b++) d[b] = h[b] - fe[2 * b];
    if (M == 2) {
        if (a < 3) {
            for (b = 0; b <= a; b++) e[b] = e3[b];
        } else {
            /* (-1)^(b+1) (D - (D[b-1] + D[b+1]) / 2) / 8 inside the row; from b = 1 (odd) four
               at a time: lanes odd, even, odd, even */
            const v4d sg = {1.0 / 8.0, -1.0 / 8.0, 1.0 / 8.0, -1.0 / 8.0};
            e[0] = (d[0] - 1.5 * d[1] + 0.5 * d[3]) * (-1.0 / 8.0);
            for (b = 1; b < a; b += 4)
                st4(e + b, (ld4(d + b) + (-0.5 * (ld4(d + b - 1) + ld4(d + b + 1)))) * sg);
            e[a] = (d[a] - 1.5 * d[a - 1] + 0.5 * d[a - 3])
                   * ((a & 1) ? (1.0 / 8.0) : (-1.0 / 8.0));
        }
    }
    /* lanes b .. b + 3 (even, odd, even, odd) and b + 1 .. b + 4 */
    b = 0;
    if (fo) {
        for (; b <= a && 2 * b + 8 <= n; b += 4) {
            v4d d0 = ld4(d + b), d1 = ld4(d + b + 1), A0, u0, A1, u1;
            if (M == 1) {
                A0 = u0 = d0 * (-1.0 / 3.0);
                A1 = u1 = d1 * (-1.0 / 3.0);
            } else {
                v4d e0 = ld4(e + b), e1 = ld4(e + b + 1);
                A0 = SHUF4(d0, d0 - 8.0 * e0, 0, 5, 2, 7) * (-1.0 / 3.0);
                A1 = SHUF4(d1 - 8.0 * e1, d1, 0, 5, 2, 7) * (-1.0 / 3.0);
                u0 = A0 - e0;
                u1 = A1 - e1;
            }
            v4d v = 0.5 * (u0 + u1);
            v4d lo = SHUF4(A0, v, 0, 4, 1, 5), hi = SHUF4(A0, v, 2, 6, 3, 7);
            const int k = 2 * b;
            st4(Rb + k, lo);
            st4(Rb + k + 4, hi);
            st4(fe + k, ld4(fe + k) + lo);
            st4(fe + k + 4, ld4(fe + k + 4) + hi);
            st4(fo + k, 0.5 * (ld4(Ra + k) + lo) + ld4(fo + k));
            st4(fo + k + 4, 0.5 * (ld4(Ra + k + 4) + hi) + ld4(fo + k + 4));
        }
    }
    double A, u;
    if (b > a) {
        classes(M, a, d[a], M == 2 ? e[a] : 0.0, &A, &u);
        return u;
    }
    classes(M, b, d[b], M == 2 ? e[b] : 0.0, &A, &u);
    for (;; b++) {
        const int k = 2 * b;
        Rb[k] = A;
        fe[k] = fe[k] + A;
        if (fo && k <= 2 * a - 2) fo[k] = 0.5 * (Ra[k] + A) + fo[k];
        if (b == a) break;
        double An, un;
        classes(M, b + 1, d[b + 1], M == 2 ? e[b + 1] : 0.0, &An, &un);
        double v = 0.5 * (u + un);
        Rb[k + 1] = v;
        fe[k + 1] = fe[k + 1] + v;
        if (fo && k + 1 <= 2 * a - 2) fo[k + 1] = 0.5 * (Ra[k + 1] + v) + fo[k + 1];
        A = An;
        u = un;
    }
    return u;
}

/* the pass of one kernel, coarse row by coarse row (so that a caller can interleave it with
   the marches that make its rows): scratch, the corrections of the last two coarse rows and
   class 1 at the end of the last one */
typedef struct { double *d, *e, *Ra, *Rb; double ua; double e3[4]; } xrows;

/* the work of one kernel's pass: D, E_1 (m + XPAD each), Ra, Rb (n + XPAD each) */
static long x_doubles(int N) { return 2L * (N / 2 + 1 + XPAD) + 2L * (N + 1 + XPAD); }

static void x_init(xrows *x, int N, double *work) {
    const int n = N + 1, m = N / 2 + 1;
    x->d = work;
    x->e = work + m + XPAD;
    x->Ra = x->e + m + XPAD;
    x->Rb = x->Ra + n + XPAD;
    for (long j = 0; j < x_doubles(N); j++) work[j] = 0.0;  /* no stale subnormals */
}

/* coarse row a (>= 1) in place: fine rows 2a - 1 and 2a finished; needs fine rows <= 2a as
   the march left them, except rows < 2a - 1, and coarse row a (h) */
static void x_row(xrows *x, int N, int M, double *F, const double *h, int a) {
    const int n = N + 1;
    double *fe = F + 2L * a * n, *fo = fe - n;
    const double raw = fo[2 * a - 1];  /* the diagonal of row 2a - 1 */
    double ub = M == 1 ? fused_row(1, n, a, fe, fo, h, x->e3, x->d, x->e, x->Ra, x->Rb)
                       : fused_row(2, n, a, fe, fo, h, x->e3, x->d, x->e, x->Ra, x->Rb);
    fo[2 * a - 1] = raw + 0.5 * (x->ua + ub);
    x->ua = ub;
    double *t = x->Ra; x->Ra = x->Rb; x->Rb = t;
}

/* coarse row 0 in place (fine row 0); M = 2: first E_1 of row 3 from fine row 6 and coarse
   row 3 (h3) as the march left them */
static void x_start(xrows *x, int N, int M, double *F, const double *h0, const double *h3) {
    const int n = N + 1;
    if (M == 2) e_row3(F + 6L * n, h3, x->d, x->e3);
    x->ua = M == 1 ? fused_row(1, n, 0, F, 0, h0, x->e3, x->d, x->e, x->Rb, x->Ra)
                   : fused_row(2, n, 0, F, 0, h0, x->e3, x->d, x->e, x->Rb, x->Ra);
}

/* the work of hyperno_extrapolate and hyperno_extrapolate_last */
long hyperno_extrapolate_doubles(int N) { return x_doubles(N) + (N / 2 + 1 + XPAD); }

/* coarse row h (len values) into the padded scratch row s */
static void coarse_row(double *s, const double *h, int len) {
    for (int k = 0; k < len; k++) s[k] = h[k];
    for (int k = len; k < len + XPAD; k++) s[k] = 0.0;
}

/* F: fine rows (n x n, row i position k = i - j, NaN past k = i); H: coarse rows (m x m);
   out: n x n like F (F copied, NaN past each row's end), or F itself (in place: past each
   row's end F's NaN stay NaN); work: hyperno_extrapolate_doubles(N) doubles. */
void hyperno_extrapolate(int N, int M, const double *F, const double *H, double *out,
                         double *work) {
    const int n = N + 1, m = N / 2 + 1;
    if (out != F) {
        for (int i = 0; i < n; i++) {
            for (int k = 0; k <= i; k++) out[(long)i * n + k] = F[(long)i * n + k];
            for (int k = i + 1; k < n; k++) out[(long)i * n + k] = NAN;
        }
    }
    xrows x;
    x_init(&x, N, work);
    double *hs = work + x_doubles(N);
    coarse_row(hs, H, 1);
    x_start(&x, N, M, out, hs, H + 3L * m);
    for (int a = 1; a < m; a++) {
        coarse_row(hs, H + (long)a * m, a + 1);
        x_row(&x, N, M, out, hs, a);
    }
}

/* the extrapolated last row (x = 1) alone, from the last fine row f (n) and the last coarse
   row h (m): row N of hyperno_extrapolate's result (the same operations); needs M = 1, or
   M = 2 and m >= 4. work: hyperno_extrapolate_doubles(N) doubles. */
void hyperno_extrapolate_last(int N, int M, const double *f, const double *h, double *out,
                              double *work) {
    const int n = N + 1, m = N / 2 + 1;
    xrows x = {0};  /* e3 is read for rows 0-2 only, not here */
    x_init(&x, N, work);
    double *hs = work + x_doubles(N);
    coarse_row(hs, h, m);
    for (int k = 0; k < n; k++) out[k] = f[k];
    if (M == 1)
        fused_row(1, n, m - 1, out, 0, hs, x.e3, x.d, x.e, x.Ra, x.Rb);
    else
        fused_row(2, n, m - 1, out, 0, hs, x.e3, x.d, x.e, x.Ra, x.Rb);
}
"""


@functools.lru_cache(maxsize=1)
def _library() -> ctypes.CDLL | None:
    """The compiled pass (``hyperno_extrapolate`` and its work size), or None (logged once) if
    no compiler is available."""
    try:
        # no contraction into FMA: the numpy path's roundings, operation for operation
        lib = compile_c(SOURCE, "hyperno_extrapolate",
                        flags=(*DEFAULT_FLAGS, "-ffp-contract=off"))
    except CompilerError as exc:
        log.warning("the fused extrapolation could not be compiled (%s); using numpy", exc)
        return None
    dll = ctypes.CDLL(str(lib.path))
    p, i = ctypes.c_void_p, ctypes.c_int
    dll.hyperno_extrapolate.argtypes = [i, i, p, p, p, p]
    dll.hyperno_extrapolate.restype = None
    dll.hyperno_extrapolate_doubles.argtypes = [i]
    dll.hyperno_extrapolate_doubles.restype = ctypes.c_long
    return dll


def fused_extrapolation(F: NDArray[np.float64], H: NDArray[np.float64], M: int,
                        out: NDArray[np.float64]) -> bool:
    """Write the extrapolated kernel into ``out`` (n, n) from ``F`` (n, n) and ``H`` (m, m),
    all in ``(i, k)`` storage (:func:`._richardson.rows_by_k`), ``M`` in (1, 2); False (nothing
    written) if the C pass is not available."""
    lib = _library()
    if lib is None:
        return False
    N = F.shape[0] - 1
    m = N // 2 + 1
    if M not in (1, 2) or (M == 2 and m < 6) or H.shape != (m, m) or out.shape != F.shape:
        raise ValueError(f"fused extrapolation: M = {M}, shapes {F.shape}, {H.shape}")
    F = np.ascontiguousarray(F, dtype=np.float64)
    H = np.ascontiguousarray(H, dtype=np.float64)
    if not out.flags.c_contiguous or out.dtype != np.float64:
        raise ValueError("out must be C-contiguous float64")
    work = np.empty(lib.hyperno_extrapolate_doubles(N))
    lib.hyperno_extrapolate(N, M, F.ctypes.data, H.ctypes.data, out.ctypes.data,
                            work.ctypes.data)
    return True
