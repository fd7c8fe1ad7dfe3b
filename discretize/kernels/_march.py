r"""The kernel scheme's row march (plain kernels, no rates) as one loop of hand-written C.

The CasADi-generated triangle (:mod:`._compiled`) calls a point Function per chunk of
:data:`._compiled.CHUNK` positions, a row Function per row and block Functions per block; each
row's kernels go through work vectors (the map's outputs, their concatenation, the next state)
before they reach the caller's buffer. At ``N = 1000`` that march costs ~4 ms and the stores of
the triangle another ~2 ms (``benchmarks/RESULTS.md``, issue 21), far from the ~1 ms it takes
to write the 16 MB of output once. This module runs the same scheme (:func:`._goursat.
point_update` without rates, the same formulas in the same order, no FMA contraction) as one C
loop over rows and positions: each point reads the coefficient windows, the previous row's
half-step values and writes its kernels straight into the output row (and its half-step values
into the next state), so the output is written once and nothing else leaves the cache. The
interior positions (past the near-diagonal ones, before the row's boundary ``xi = 0``) are a
separate loop without the masks, which the compiler vectorizes. The per-call vectors
(:func:`._goursat.call_data`: coefficients times ``q`` reversed, the boundary entry, the
near-diagonal foot data) are computed in C too (``hyperno_call_data``, numpy's operations in
its order), so the result equals :func:`._goursat.march_numpy` bit for bit
(``tests/test_kernel_march.py``).

``extrapolate=True`` (:func:`march_extrapolated`) runs the marches of grids ``N`` and ``N/2`` in
lockstep and corrects each pair of fine rows (the class-wise pass of
:mod:`._fused_extrapolation`, the same C) as soon as the rows it reads exist, while they are in
cache; :func:`extrapolate_last_row` corrects the last row alone (the extrapolated gains).

Positions past each row's end (``k > i``) hold NaN in the output layout (``triangle_view``
reads the upper triangle there); the march writes them unless told that the buffer already
holds them (a pooled buffer the march itself filled before, :class:`._compiled.OutputPool`).

One library serves every grid size (``N`` is an argument), so there is nothing to compile per
``N``. Where no C compiler is available :func:`march_c` returns ``None`` and the caller uses
the CasADi library.
"""

from __future__ import annotations

import ctypes
import functools
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import CompilerError, compile_c
from hyperno.symbolic._codegen import DEFAULT_FLAGS

from ._fused_extrapolation import SOURCE as EXTRAPOLATION_SOURCE
from ._goursat import GoursatScheme

log = logging.getLogger(__name__)

SOURCE = r"""
#include <math.h>

/* point_update (no rates) at one position; near: the foot is Z (k < nk); nb: 0 at xi = 0 */
static inline __attribute__((always_inline)) void point(
        int corrected, double w0, double w1, double w2, double g0, double g1, double g2,
        double z, double near, double qr, double bprev, double q1, double q2, double q3,
        double q4, double a21, double nb, double qc4x,
        double *ku, double *km, double *g, double *b) {
    double up = w0 * g0 + w1 * g1 + w2 * g2;
    double A = up + near * (z - up);
    double a11 = 1.0 - qr * (q1 - (corrected ? qc4x : q4));
    double a12 = -qr * q3;
    double a22 = corrected ? 1.0 - nb * (q4 - qc4x) : 1.0;
    double rhs2 = nb != 0.0 ? bprev : 0.0;
    double idet = 1.0 / (a11 * a22 - a12 * a21);
    double Ku = (A * a22 - a12 * rhs2) * idet;
    double Km = (a11 * rhs2 - a21 * A) * idet;
    double qFu, qFm;
    if (corrected) {
        qFu = (q1 - qc4x) * Ku + q3 * Km;
        qFm = q2 * Ku + (q4 - qc4x) * Km;
    } else {
        qFu = (q1 - q4) * Ku + q3 * Km;
        qFm = q2 * Ku;
    }
    *ku = Ku; *km = Km; *g = Ku + qFu; *b = Km + qFm;
}

/* interior positions k = lo .. hi-1 of a row: no masks (near 0, qr 1, nb 1); inlined with a
   constant `corrected`, so that the loop has no branch and vectorizes */
static inline __attribute__((always_inline)) void interior(
                     int corrected, double w0, double w1, double w2, int lo, int hi, int m,
                     const double *restrict gp, const double *restrict bp,
                     const double *restrict Q1, const double *restrict Q2,
                     const double *restrict Q3, const double *restrict Q4,
                     const double *restrict A21, double qc4x,
                     double *restrict ru, double *restrict rm,
                     double *restrict gn, double *restrict bn) {
    /* gp[k] is position k of the previous row (zeros before 0); the K^u foot nodes of
       position k are k - m - 1, k - m - 2, k - m - 3; Q*, A21 are this row's windows */
    for (int k = lo; k < hi; k++)
        point(corrected, w0, w1, w2, gp[k - m - 1], gp[k - m - 2], gp[k - m - 3], 0.0, 0.0,
              1.0, bp[k], Q1[k], Q2[k], Q3[k], Q4[k], A21[k], 1.0, qc4x, ru + k, rm + k,
              gn + k, bn + k);
}

/* call_data (_goursat.call_data without rates) of one grid: c = c1..c4 (4 x n, rows), q =
   h / (2 mu); Qk: the near-diagonal trapezoid weights Q[k] (nk), idx, wts: the cubic
   interpolation of diagonal data (nk x n x npts); d, kmd, v: scratch of n. Q1..Q4, A21 of
   length N + 1 + n, Z of nk n + n. The operations of the numpy version, in its order. */
void hyperno_call_data(int N, int nk, int npts, double lam, double mu, double q, double rho,
                       const double *c, const double *Qk, const long *idx, const double *wts,
                       double *Q1, double *Q2, double *Q3, double *Q4, double *A21, double *Z,
                       double *d, double *kmd, double *v) {
    const int n = N + 1;
    const double *c1 = c, *c2 = c + n, *c3 = c + 2 * n, *c4 = c + 3 * n;
    double *Q[4] = {Q1, Q2, Q3, Q4};
    for (int j = 0; j < 4; j++) {
        const double *cj = c + (long)j * n;
        for (int t = 0; t < n; t++) Q[j][t] = q * cj[N - t];
        for (int t = n; t < 2 * n; t++) Q[j][t] = 0.0;
    }
    for (int t = 0; t < N; t++) A21[t] = -Q2[t];
    A21[N] = -rho;
    for (int t = n; t < 2 * n; t++) A21[t] = 0.0;
    for (int i = 0; i < n; i++) d[i] = -c3[i] / (lam + mu);
    const double km0 = rho * d[0];
    /* incr = q (dKm[0:N] + dKm[1:n]), dKm = c2 d; Kmd = Km0 + [0, cumsum(incr)] */
    double acc = 0.0;
    kmd[0] = km0 + 0.0;
    for (int i = 0; i < N; i++) {
        double incr = q * (c2[i] * d[i] + c2[i + 1] * d[i + 1]);
        acc = i == 0 ? incr : acc + incr;
        kmd[i + 1] = km0 + acc;
    }
    for (int k = 0; k < nk; k++) {
        for (int i = 0; i < n; i++) {
            double fd = (c1[i] - c4[i]) * d[i] + c3[i] * kmd[i] + 0.0;
            v[i] = d[i] + Qk[k] * fd;
        }
        const long *ix = idx + (long)k * n * npts;
        const double *w = wts + (long)k * n * npts;
        for (int i = 0; i < n; i++) {
            double s = w[i * npts] * v[ix[i * npts]];
            for (int p = 1; p < npts; p++) s += w[i * npts + p] * v[ix[i * npts + p]];
            Z[(long)nk * i + k] = s;
        }
    }
    for (long t = (long)nk * n; t < (long)nk * n + n; t++) Z[t] = 0.0;
}

/* one grid's march: its per-call vectors and the two rows of state it alternates between */
typedef struct {
    int N, nk, m, corrected;
    double w0, w1, w2;
    const double *Q1, *Q2, *Q3, *Q4, *A21, *Z, *QR;
    double *ga, *gb, *ba, *bb;
} march_t;

/* work: 4 (n + m + 3) doubles */
static void march_init(march_t *s, int N, int nk, int m, double w0, double w1, double w2,
                       int corrected, const double *Q1, const double *Q2, const double *Q3,
                       const double *Q4, const double *A21, const double *Z, const double *QR,
                       double *work) {
    const int n = N + 1, gpad = m + 3;
    s->N = N; s->nk = nk; s->m = m; s->corrected = corrected;
    s->w0 = w0; s->w1 = w1; s->w2 = w2;
    s->Q1 = Q1; s->Q2 = Q2; s->Q3 = Q3; s->Q4 = Q4; s->A21 = A21; s->Z = Z; s->QR = QR;
    for (int j = 0; j < 4 * (n + gpad); j++) work[j] = 0.0;
    s->ga = work + gpad; s->gb = work + (n + gpad) + gpad;
    s->ba = work + 2 * (n + gpad); s->bb = work + 3 * (n + gpad);
}

/* row i (positions 0 .. i) into ru, rm; the rows must come in order 0, 1, ... */
static void march_row(march_t *s, int i, double *ru, double *rm) {
    const int N = s->N, nk = s->nk, m = s->m, corrected = s->corrected;
    const double w0 = s->w0, w1 = s->w1, w2 = s->w2;
    const double *Q1 = s->Q1, *Q2 = s->Q2, *Q3 = s->Q3, *Q4 = s->Q4, *A21 = s->A21;
    double *ga = s->ga, *gb = s->gb, *ba = s->ba, *bb = s->bb;
    const int t0 = N - i;  /* window start of this row */
    const double qc4x = Q4[t0];
    const double *z = s->Z + (long)nk * i;
    const int near_end = nk < i + 1 ? nk : i + 1;
    for (int k = 0; k < near_end; k++) {
        const int t = t0 + k;
        point(corrected, w0, w1, w2, ga[k - m - 1], ga[k - m - 2], ga[k - m - 3], z[k], 1.0,
              s->QR[k], ba[k], Q1[t], Q2[t], Q3[t], Q4[t], A21[t], k == i ? 0.0 : 1.0, qc4x,
              ru + k, rm + k, gb + k, bb + k);
    }
    if (i >= nk) {
        if (corrected)
            interior(1, w0, w1, w2, nk, i, m, ga, ba, Q1 + t0, Q2 + t0, Q3 + t0, Q4 + t0,
                     A21 + t0, qc4x, ru, rm, gb, bb);
        else
            interior(0, w0, w1, w2, nk, i, m, ga, ba, Q1 + t0, Q2 + t0, Q3 + t0, Q4 + t0,
                     A21 + t0, qc4x, ru, rm, gb, bb);
        const int t = N;
        point(corrected, w0, w1, w2, ga[i - m - 1], ga[i - m - 2], ga[i - m - 3], 0.0, 0.0,
              s->QR[i], ba[i], Q1[t], Q2[t], Q3[t], Q4[t], A21[t], 0.0, qc4x, ru + i, rm + i,
              gb + i, bb + i);
    }
    s->ga = gb; s->gb = ga; s->ba = bb; s->bb = ba;
}

#define MARCH_ARGS int N, int nk, int m, double w0, double w1, double w2, int corrected, \
    const double *Q1, const double *Q2, const double *Q3, const double *Q4, \
    const double *A21, const double *Z, const double *QR

/* The march. Q1..Q4, A21: call_data's vectors (length N + 1 + n), Z: its near-diagonal foot
   data (nk values per row), QR: the trapezoid weights over q (n). outu, outm: the rows, n * n
   each (row i at i * n, position k = i - j), or NULL for the last row only; pad: write NaN
   past each row's end. lastu, lastm: the last row (n each). work: 4 (n + m + 3) doubles. */
void hyperno_march(MARCH_ARGS, double *outu, double *outm, int pad, double *lastu,
                   double *lastm, double *work) {
    const int n = N + 1;
    march_t s;
    march_init(&s, N, nk, m, w0, w1, w2, corrected, Q1, Q2, Q3, Q4, A21, Z, QR, work);
    for (int i = 0; i < n; i++) {
        double *ru = outu ? outu + (long)i * n : lastu;
        double *rm = outm ? outm + (long)i * n : lastm;
        march_row(&s, i, ru, rm);
        if (pad && outu) {
            for (int k = i + 1; k < n; k++) { ru[k] = NAN; rm[k] = NAN; }
        }
    }
    if (outu) {
        for (int k = 0; k < n; k++) {
            lastu[k] = outu[(long)N * n + k];
            lastm[k] = outm[(long)N * n + k];
        }
    }
}

/* The extrapolated triangle (M <= 2 classes) in one pass: the marches of grid N (the
   arguments) and N/2 (the h-prefixed per-call vectors) in lockstep, and each pair of fine
   rows 2a - 1, 2a extrapolated in place (hyperno_extrapolate's x_row) as soon as the march
   made them, while they are still in cache. outu, outm: n * n each (as hyperno_march); hu, hm:
   a ring of 8 coarse rows each (8 (mh + XPAD), scratch); lastu, lastm and hlastu, hlastm: the
   unextrapolated last rows of both grids (for the caller's finiteness check). work:
   4 (n + m + 3) + 4 (mh + m + 3) + 2 x_doubles(N) doubles. */
void hyperno_march_extrapolated(MARCH_ARGS, const double *hQ1, const double *hQ2,
                                const double *hQ3, const double *hQ4, const double *hA21,
                                const double *hZ, const double *hQR, int hnk, int M,
                                double *outu, double *outm, int pad, double *hu, double *hm,
                                double *lastu, double *lastm, double *hlastu, double *hlastm,
                                double *work) {
    const int n = N + 1, Nh = N / 2, mh = Nh + 1;
    march_t fine, coarse;
    march_init(&fine, N, nk, m, w0, w1, w2, corrected, Q1, Q2, Q3, Q4, A21, Z, QR, work);
    double *w = work + 4 * (n + m + 3);
    march_init(&coarse, Nh, hnk, m, w0, w1, w2, corrected, hQ1, hQ2, hQ3, hQ4, hA21, hZ, hQR,
               w);
    w += 4 * (mh + m + 3);
    xrows xu, xm;
    x_init(&xu, N, w);
    x_init(&xm, N, w + x_doubles(N));
    int fi = 0, ci = 0;  /* the next rows to march */
    /* coarse row a in a ring of 8 rows (the pass reads row a, and 3 at the start; the march
       runs at most 3 rows ahead), zeros for XPAD past its end (read by whole blocks) */
#define HROW(H, a) ((H) + (long)((a) & 7) * (mh + XPAD))
#define UPTO(fr, cr) do { \
        for (; fi <= (fr) && fi < n; fi++) { \
            double *ru = outu + (long)fi * n, *rm = outm + (long)fi * n; \
            march_row(&fine, fi, ru, rm); \
            if (pad) for (int k = fi + 1; k < n; k++) { ru[k] = NAN; rm[k] = NAN; } \
        } \
        for (; ci <= (cr) && ci < mh; ci++) { \
            march_row(&coarse, ci, HROW(hu, ci), HROW(hm, ci)); \
            for (int k = ci + 1; k <= ci + XPAD; k++) \
                HROW(hu, ci)[k] = HROW(hm, ci)[k] = 0.0; \
        } \
    } while (0)
    UPTO(M == 2 ? 6 : 0, M == 2 ? 3 : 0);
    x_start(&xu, N, M, outu, HROW(hu, 0), HROW(hu, 3));
    x_start(&xm, N, M, outm, HROW(hm, 0), HROW(hm, 3));
    for (int a = 1; a < mh; a++) {
        UPTO(2 * a, a);
        if (a == mh - 1) {  /* the raw last rows, before the last fine row is corrected */
            for (int k = 0; k < n; k++) {
                lastu[k] = outu[(long)N * n + k];
                lastm[k] = outm[(long)N * n + k];
            }
            for (int k = 0; k < mh; k++) {
                hlastu[k] = HROW(hu, Nh)[k];
                hlastm[k] = HROW(hm, Nh)[k];
            }
        }
        x_row(&xu, N, M, outu, HROW(hu, a), a);
        x_row(&xm, N, M, outm, HROW(hm, a), a);
    }
#undef UPTO
#undef HROW
}

/* One call per solve (the per-call cost of a ctypes call and its pointers is tens of us at
   N = 20): the per-call vectors of a grid, its march, in a caller's buffer laid out as below.
   c: c1..c4 of this grid, cs apart (cs = 2: every second sample of the fine grid's rows, cn
   long). */
typedef struct {
    int N, nk, npts, m, corrected;
    double w0, w1, w2, lam, mu, q, rho;
    const double *Qk, *QR;
    const long *idx;
    const double *wts;
} grid_t;

static long grid_doubles(int N, int nk, int m) {
    const long n = N + 1;
    return 5 * 2 * n + (nk + 1) * n + 3 * n + 4 * (n + m + 3) + 2 * n + 4 * n;
}

/* layout: Q1..Q4, A21 (2n each), Z (nk n + n), scratch (3n), work (4 (n + m + 3)), the last
   rows (2n), c copied (4n) */
static double *grid_prepare(const grid_t *g, const double *c, int cs, int cn, double *buf) {
    const long n = g->N + 1;
    double *Z = buf + 10 * n, *sc = Z + (g->nk + 1) * n, *cc = sc + 3 * n + 4 * (n + g->m + 3)
                + 2 * n;
    const double *cp = c;
    if (cs != 1) {
        for (int j = 0; j < 4; j++)
            for (long i = 0; i < n; i++) cc[j * n + i] = c[(long)j * cn + i * cs];
        cp = cc;
    }
    hyperno_call_data(g->N, g->nk, g->npts, g->lam, g->mu, g->q, g->rho, cp, g->Qk, g->idx,
                      g->wts, buf, buf + 2 * n, buf + 4 * n, buf + 6 * n, buf + 8 * n, Z, sc,
                      sc + n, sc + 2 * n);
    return sc + 3 * n;  /* the march work; the last rows follow it */
}

#define GRID_MARCH_ARGS(g, buf) (g)->N, (g)->nk, (g)->m, (g)->w0, (g)->w1, (g)->w2, \
    (g)->corrected, (buf), (buf) + 2 * ((g)->N + 1), (buf) + 4 * ((g)->N + 1), \
    (buf) + 6 * ((g)->N + 1), (buf) + 8 * ((g)->N + 1), (buf) + 10 * ((g)->N + 1), (g)->QR

/* the plain march of grid g; buf: grid_doubles; the last rows at the returned offset */
long hyperno_solve(const grid_t *g, const double *c, double *outu, double *outm, int pad,
                   double *buf) {
    const long n = g->N + 1;
    double *work = grid_prepare(g, c, 1, (int)n, buf);
    double *last = work + 4 * (n + g->m + 3);
    hyperno_march(GRID_MARCH_ARGS(g, buf), outu, outm, pad, last, last + n, work);
    return last - buf;
}

long hyperno_solve_doubles(int N, int nk, int m) { return grid_doubles(N, nk, m); }

/* extrapolate=True: grids f (N) and h (N/2, c's every second sample) in one pass; buf:
   grid_doubles of both, then 2 x 8 (mh + XPAD) (the coarse rows' rings), then the work of
   hyperno_march_extrapolated: hyperno_solve_extrapolated_doubles in all. Returns the offsets of
   the fine and the coarse last rows (raw). */
long hyperno_solve_extrapolated_doubles(const grid_t *f, const grid_t *h) {
    const long n = f->N + 1, mh = h->N + 1;
    return grid_doubles(f->N, f->nk, f->m) + grid_doubles(h->N, h->nk, h->m)
           + 2 * 8 * (mh + XPAD) + 4 * (n + f->m + 3) + 4 * (mh + f->m + 3)
           + 2 * x_doubles(f->N);
}

void hyperno_solve_extrapolated(const grid_t *f, const grid_t *h, int M, const double *c,
                                double *outu, double *outm, int pad, double *buf,
                                long *last_at) {
    const long n = f->N + 1, mh = h->N + 1;
    double *fb = buf, *hb = buf + grid_doubles(f->N, f->nk, f->m);
    double *fw = grid_prepare(f, c, 1, (int)n, fb);
    double *hw = grid_prepare(h, c, 2, (int)n, hb);
    double *flast = fw + 4 * (n + f->m + 3), *hlast = hw + 4 * (mh + h->m + 3);
    double *coarse = hb + grid_doubles(h->N, h->nk, h->m);
    double *work = coarse + 2 * 8 * (mh + XPAD);
    hyperno_march_extrapolated(GRID_MARCH_ARGS(f, fb), hb, hb + 2 * mh, hb + 4 * mh, hb + 6 * mh,
                               hb + 8 * mh, hb + 10 * mh, h->QR, h->nk, M, outu, outm, pad,
                               coarse, coarse + 8 * (mh + XPAD), flast, flast + n, hlast,
                               hlast + mh, work);
    last_at[0] = flast - buf;
    last_at[1] = hlast - buf;
}
"""


class _Grid(ctypes.Structure):
    """``grid_t`` of the C source: one grid's constants (and ``rho``, set per call)."""

    _fields_ = [("N", ctypes.c_int), ("nk", ctypes.c_int), ("npts", ctypes.c_int),
                ("m", ctypes.c_int), ("corrected", ctypes.c_int), ("w0", ctypes.c_double),
                ("w1", ctypes.c_double), ("w2", ctypes.c_double), ("lam", ctypes.c_double),
                ("mu", ctypes.c_double), ("q", ctypes.c_double), ("rho", ctypes.c_double),
                ("Qk", ctypes.c_void_p), ("QR", ctypes.c_void_p), ("idx", ctypes.c_void_p),
                ("wts", ctypes.c_void_p)]


@functools.lru_cache(maxsize=1)
def _library() -> ctypes.CDLL | None:
    """The compiled march and extrapolation (``hyperno_solve``, ``hyperno_solve_extrapolated``,
    ``hyperno_extrapolate_last``), or None (logged once) if no compiler is available."""
    try:
        # no contraction into FMA: every loop variant (vectorized or not) rounds alike, so the
        # last row of a triangle equals the gains-only march bit for bit
        lib = compile_c(EXTRAPOLATION_SOURCE + SOURCE, "hyperno_march",
                        flags=(*DEFAULT_FLAGS, "-ffp-contract=off"))
    except CompilerError as exc:
        # the CasADi library gives the same kernels; its own build reports a missing compiler
        log.debug("the C kernel march could not be compiled (%s); using the CasADi library",
                  exc)
        return None
    dll = ctypes.CDLL(str(lib.path))
    p, i, g = ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(_Grid)
    for name, args, res in (("hyperno_solve", [g, p, p, p, i, p], ctypes.c_long),
                            ("hyperno_solve_extrapolated", [g, g, i, p, p, p, i, p, p], None),
                            ("hyperno_solve_doubles", [i, i, i], ctypes.c_long),
                            ("hyperno_solve_extrapolated_doubles", [g, g], ctypes.c_long),
                            ("hyperno_extrapolate_doubles", [i], ctypes.c_long),
                            ("hyperno_extrapolate_last", [i, i, p, p, p, p], None)):
        fn = getattr(dll, name)
        fn.argtypes = args
        fn.restype = res
    return dll


def c_march_available() -> bool:
    """Whether the C march can be used (built now, with its own notice, if not cached): the
    compiled backend's plain triangles then need no per-grid library."""
    return _library() is not None


@dataclass(frozen=True)
class _Plan:
    """One grid's constants for the C calls: the ``grid_t`` and the arrays it points at."""

    grid: _Grid
    doubles: int
    keep: tuple[NDArray[Any], ...]


_PLANS: dict[tuple[float, float, int, str], _Plan] = {}
_PAIR_DOUBLES: dict[tuple[float, float, int, str], int] = {}  # march_extrapolated's work


def _plan(scheme: GoursatScheme, lib: ctypes.CDLL) -> _Plan:
    """The cached :class:`_Plan` of ``scheme`` (per ``(lam, mu, N, form)``)."""
    key = (scheme.lam, scheme.mu, scheme.N, scheme.form)
    plan = _PLANS.get(key)
    if plan is None:
        N, n, nk, m = scheme.N, scheme.n, scheme.nk, scheme.m
        idx = np.ascontiguousarray(scheme.diag_idx[:nk], dtype=np.int64)
        wts = np.ascontiguousarray(scheme.diag_wts[:nk], dtype=np.float64)
        Qk = np.ascontiguousarray(scheme.Q, dtype=np.float64)
        QR = np.ones(n)  # _goursat.row_constants' QR
        QR[:nk] = scheme.Q[:nk] / scheme.q
        w0, w1, w2 = scheme.bw
        grid = _Grid(N, nk, idx.shape[-1], m, int(scheme.form == "corrected"), w0, w1, w2,
                     scheme.lam, scheme.mu, scheme.q, 0.0, Qk.ctypes.data, QR.ctypes.data,
                     idx.ctypes.data, wts.ctypes.data)
        plan = _PLANS.setdefault(key, _Plan(grid, int(lib.hyperno_solve_doubles(N, nk, m)),
                                            (idx, wts, Qk, QR)))
    return plan


def _grid(plan: _Plan, scheme: GoursatScheme, r: float) -> _Grid:
    """A copy of the plan's ``grid_t`` with this call's ``rho = lam r / mu``."""
    g = _Grid.from_buffer_copy(plan.grid)
    g.rho = scheme.lam * r / scheme.mu
    return g


def march_c(scheme: GoursatScheme, c: NDArray[np.float64], r: float,
            out: list[NDArray[np.float64]] | None, *, pad: bool = True
            ) -> list[NDArray[np.float64]] | None:
    """Run the scheme (plain kernels) in C.

    Parameters
    ----------
    scheme : GoursatScheme
    c : ndarray, shape (4, N+1)
        ``c1 .. c4`` on the grid (1/s), float64.
    r : float
    out : list of two ndarray, shape (N + (N+1)^2,), or None
        Flat buffers (:func:`._goursat.flat_buffers` layout) to write the triangle into; None
        for the last row only.
    pad : bool
        Write NaN past each row's end (False only for buffers that already hold them there).

    Returns
    -------
    list of ndarray or None
        The last row (``x = 1``) of ``Ku`` and ``Km`` in storage order, each ``(N+1,)``
        (position ``k`` is ``xi_{N-k}``); None (nothing written) if the C march is not
        available.
    """
    lib = _library()
    if lib is None:
        return None
    n = scheme.n
    plan = _plan(scheme, lib)
    c = np.ascontiguousarray(c, dtype=np.float64)
    buf = np.empty(plan.doubles)
    ptr = [None, None] if out is None else [o.ctypes.data + 8 * scheme.N for o in out]
    at = lib.hyperno_solve(ctypes.byref(_grid(plan, scheme, r)), c.ctypes.data, ptr[0], ptr[1],
                           int(pad), buf.ctypes.data)
    return [buf[at:at + n], buf[at + n:at + 2 * n]]


def march_extrapolated(fine: GoursatScheme, half: GoursatScheme, c: NDArray[np.float64],
                       r: float, M: int, out: list[NDArray[np.float64]], *, pad: bool = True
                       ) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]] | None:
    """The Richardson-extrapolated triangle (``M`` in (1, 2) classes) in one pass: the marches
    of grids ``N`` and ``N/2`` in lockstep and the class-wise correction of
    :func:`._fused_extrapolation.fused_extrapolation` applied to each pair of fine rows as soon
    as the rows it reads exist (the same operations: the result equals a fine solve, a coarse
    solve and that pass, bit for bit).

    Parameters
    ----------
    fine, half : GoursatScheme
        Grids ``N`` (even, ``N/2 >= 5`` for ``M = 2``) and ``N/2``.
    c : ndarray, shape (4, N+1)
        ``c1 .. c4`` on grid ``N`` (grid ``N/2`` takes every second sample).
    r : float
    M : int
    out : list of two ndarray, shape (N + (N+1)^2,)
        Flat buffers for the extrapolated ``Ku``, ``Km``.
    pad : bool
        As :func:`march_c`.

    Returns
    -------
    (last, half_last) or None
        The unextrapolated last rows of grid ``N`` and of grid ``N/2`` (storage order), for the
        finiteness check; None (nothing written) without the C library.
    """
    lib = _library()
    if lib is None:
        return None
    N, n, mh = fine.N, fine.n, half.n
    pf, ph = _plan(fine, lib), _plan(half, lib)
    c = np.ascontiguousarray(c, dtype=np.float64)
    gf, gh = _grid(pf, fine, r), _grid(ph, half, r)
    key = (fine.lam, fine.mu, fine.N, fine.form)
    size = _PAIR_DOUBLES.get(key)
    if size is None:
        size = _PAIR_DOUBLES.setdefault(key, int(lib.hyperno_solve_extrapolated_doubles(
            ctypes.byref(gf), ctypes.byref(gh))))
    buf = np.empty(size)
    at = (ctypes.c_long * 2)()
    lib.hyperno_solve_extrapolated(ctypes.byref(gf), ctypes.byref(gh), M, c.ctypes.data,
                                   out[0].ctypes.data + 8 * N, out[1].ctypes.data + 8 * N,
                                   int(pad), buf.ctypes.data, at)
    f, h = at[0], at[1]
    return [buf[f:f + n], buf[f + n:f + 2 * n]], [buf[h:h + mh], buf[h + mh:h + 2 * mh]]


def extrapolate_last_row(N: int, M: int, f: NDArray[np.float64], h: NDArray[np.float64]
                         ) -> NDArray[np.float64] | None:
    """Row ``N`` (``x = 1``) of the extrapolated kernel from the last rows of grids ``N`` (``f``,
    ``(N+1,)``) and ``N/2`` (``h``, ``(N/2+1,)``), storage order: the same operations as that
    row of :func:`march_extrapolated` (``M`` in (1, 2); ``N/2 >= 3`` for ``M = 2``); None
    without the C library."""
    lib = _library()
    if lib is None:
        return None
    out = np.empty(N + 1)
    work = np.empty(lib.hyperno_extrapolate_doubles(N))
    f = np.ascontiguousarray(f, dtype=np.float64)
    h = np.ascontiguousarray(h, dtype=np.float64)
    lib.hyperno_extrapolate_last(N, M, f.ctypes.data, h.ctypes.data, out.ctypes.data,
                                 work.ctypes.data)
    return out
