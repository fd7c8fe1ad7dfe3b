"""The kernel scheme as CasADi Functions and their compiled evaluation through the FunctionBuffer
interface (no copies of inputs or outputs).

Loop structure, inside out: a fused point Function (:data:`CHUNK` grid points of straight-line
``SX``), a ``map`` of it over a row, a row Function per state length, block Functions that call
the row Function for consecutive rows, and the top-level Function that prepares the per-call
vectors and calls the blocks."""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import compile_functions

from ._goursat import (
    CASADI_OPS,
    POINT_INPUTS,
    POINT_INPUTS_RATES,
    POINT_OUTPUTS,
    POINT_OUTPUTS_RATES,
    GoursatScheme,
    call_data,
    check_flat_buffers,
    flat_buffers,
    g_pad,
    kernel_names,
    next_state,
    point_inputs,
    point_update,
    row_constants,
    row_offsets,
    state_names,
    window_sizes,
)

COEFF_NAMES = ("c1", "c2", "c3", "c4")
RATE_NAMES = ("c1_t", "c2_t", "c3_t", "c4_t")
CHUNK = 8
"""Grid points per call of the fused point Function (the row loop is a ``map`` over chunks)."""


def function_names(scheme: GoursatScheme, with_rates: bool) -> tuple[str, str]:
    """Names of the triangle and the gain Functions for a scheme."""
    tag = "rates" if with_rates else "kernels"
    return f"hyperno_{tag}", f"hyperno_{tag}_gain"


def row_blocks(n: int, max_blocks: int = 16, min_block: int = 16) -> list[tuple[int, int]]:
    """Split rows ``0 .. n-1`` into at most ``max_blocks`` consecutive blocks ``(a, b)``."""
    size = max(min_block, -(-n // max_blocks))
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def _names(with_rates: bool) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """Per-point inputs, scalar inputs and outputs of the point Function."""
    pin = POINT_INPUTS + (POINT_INPUTS_RATES if with_rates else ())
    scalars = ("qc4x",) + (("qc4tx",) if with_rates else ())
    pout = POINT_OUTPUTS + (POINT_OUTPUTS_RATES if with_rates else ())
    return pin, scalars, pout


def _point_function(scheme: GoursatScheme, with_rates: bool, size: int) -> ca.Function:
    """:func:`point_update` at ``size`` consecutive positions, one straight-line ``SX`` body
    (one Function object per size, so that the generated C holds it once)."""
    return _point_function_cached(scheme.lam, scheme.mu, scheme.N, scheme.form, with_rates, size)


@functools.lru_cache(maxsize=64)
def _point_function_cached(lam: float, mu: float, N: int, form: str, with_rates: bool,
                           size: int) -> ca.Function:
    scheme = GoursatScheme(lam, mu, N, form)  # type: ignore[arg-type]
    pin, scalars, pout = _names(with_rates)
    p = {name: ca.SX.sym(name, size) for name in pin}
    sc = {name: ca.SX.sym(name) for name in scalars}
    out = point_update(CASADI_OPS, scheme, p, sc["qc4x"], sc.get("qc4tx"))
    return ca.Function(f"points{size}", [*p.values(), *sc.values()], [out[o] for o in pout],
                       [*pin, *scalars], [f"{o}_out" for o in pout])


# Vectors a row reads through windows: per call (call_data) and constant (row_constants).
WINDOWED = ("Q1", "Q2", "Q3", "Q4", "A21", "Z", "NB", "PN", "QR", "NEAR")
WINDOWED_RATES = ("Qt1", "Qt2", "Qt3", "Qt4", "RT", "Zt")


def _windowed(with_rates: bool) -> tuple[str, ...]:
    return WINDOWED + (WINDOWED_RATES if with_rates else ())


def _row_function(scheme: GoursatScheme, with_rates: bool, L: int) -> ca.Function:
    """One row on positions ``0 .. L-1``: a ``map`` of the point Function over chunks of
    :data:`CHUNK` positions, plus one call for the remainder.

    Inputs: the state (``G`` of length ``L + g_pad``, ``B`` of length ``L``, and the rates) and
    the row's windows of length ``L`` (:data:`WINDOWED`). Outputs: the new state, then the
    row's kernels (``L`` each, NaN at padding). All windows are function inputs, so slicing
    them in the generated C is pointer arithmetic, not a copy.
    """
    pad = g_pad(scheme)
    pin, _, pout = _names(with_rates)
    st = [ca.MX.sym(name, L + (pad if name.startswith("G") else 0))
          for name in state_names(with_rates)]
    win = {name: ca.MX.sym(name, L) for name in _windowed(with_rates)}
    # point_inputs slices the state; the windows are already this row's (offset 0).
    p = point_inputs(scheme, L, st, win, dict.fromkeys(win, 0), with_rates)
    sc = [win["Q4"][0]] + ([win["Qt4"][0]] if with_rates else [])
    n_main, rem = divmod(L, CHUNK)
    parts: list[list[ca.MX]] = []
    if n_main:
        fmap = _point_function(scheme, with_rates, CHUNK).map(n_main, "serial")
        args = [ca.reshape(p[name][0:n_main * CHUNK], CHUNK, n_main) for name in pin]
        parts.append([ca.vec(o) for o in fmap.call(args + sc)])
    if rem:
        frem = _point_function(scheme, with_rates, rem)
        parts.append(frem.call([p[name][n_main * CHUNK:L] for name in pin] + sc))
    res = {name: ca.vertcat(*[part[j] for part in parts]) for j, name in enumerate(pout)}
    kernels = [res[name] for name in kernel_names(with_rates)]
    return ca.Function(f"row_L{L}", [*st, *win.values()],
                       next_state(CASADI_OPS, scheme, res, with_rates) + kernels)


def block_layout(scheme: GoursatScheme) -> list[tuple[int, int, int]]:
    """Blocks ``(a, b, L)``: rows ``a .. b-1`` are marched on positions ``0 .. L-1``, ``L`` the
    smallest multiple of :data:`CHUNK` >= ``b`` (at most ``n``), since row ``i`` only has
    positions ``k <= i``."""
    n = scheme.n
    return [(a, b, min(CHUNK * -(-b // CHUNK), n)) for a, b in row_blocks(n)]


def _block_function(scheme: GoursatScheme, with_rates: bool, a: int, b: int, L: int,
                    outputs: bool) -> ca.Function:
    """Rows ``a .. b-1``: calls of the row Function on the rows' windows.

    Inputs: the state and the full vectors of :data:`WINDOWED`. Outputs:
    the state after row ``b - 1``, its kernels (``L`` each) and, if ``outputs``, the rows'
    kernels stacked as ``(n, b - a)`` matrices in storage order.
    """
    n = scheme.n
    row = _row_function(scheme, with_rates, L)
    n_state = len(state_names(with_rates))
    names = _windowed(with_rates)
    st0 = [ca.MX.sym(nm, row.sparsity_in(j)) for j, nm in enumerate(state_names(with_rates))]
    full = {nm: ca.MX.sym(nm, window_sizes(scheme, with_rates)[nm]) for nm in names}
    st = st0
    kern: list[list[ca.MX]] = []
    last: list[ca.MX] = []
    for i in range(a, b):
        off = row_offsets(scheme, i)
        wins = [full[nm][off[nm]:off[nm] + L] for nm in names]
        res = row.call([*st, *wins])
        st, last = res[:n_state], res[n_state:]
        kern.append(last)
    nan_tail = ca.MX(ca.DM.nan(n - L, 1)) if n > L else None  # uniform: generated as one fill
    stacked = []
    if outputs:
        for j in range(len(last)):
            cols = [ca.vertcat(r[j], nan_tail) if nan_tail is not None else r[j] for r in kern]
            stacked.append(ca.horzcat(*cols))
    return ca.Function(f"rows_{a}_{b}", [*st0, *full.values()], [*st, *last, *stacked])


def _march(scheme: GoursatScheme, with_rates: bool, inputs: dict[str, ca.MX],
           outputs: bool) -> tuple[list[ca.MX], list[ca.MX]]:
    """All rows: calls of the block Functions of :func:`block_layout`.

    Returns the last row's kernels (each of length ``n``, storage order) and, if ``outputs``,
    the stacked rows as ``(n, n)`` matrices.
    """
    n, pad = scheme.n, g_pad(scheme)
    names = _windowed(with_rates)
    full = [inputs[nm] for nm in names]
    st = [ca.MX(ca.DM.zeros(pad if nm.startswith("G") else 0)) for nm in state_names(with_rates)]
    L_old = 0
    stacked: list[list[ca.MX]] = []
    last: list[ca.MX] = []
    for a, b, L in block_layout(scheme):
        st = [ca.vertcat(s_, ca.DM.zeros(L - L_old)) for s_ in st]
        L_old = L
        block = _block_function(scheme, with_rates, a, b, L, outputs)
        res = block.call([*st, *full])
        ns, nkern = len(st), len(kernel_names(with_rates))
        st, last = res[:ns], res[ns:ns + nkern]
        stacked.append(res[ns + nkern:])
    tri = [ca.horzcat(*[blk[j] for blk in stacked]) for j in range(len(last))] if outputs else []
    return [k[0:n] for k in last], tri


def build_kernel_functions(scheme: GoursatScheme, with_rates: bool = False,
                           names: tuple[str, str] | None = None) -> tuple[ca.Function, ca.Function]:
    """The scheme as two CasADi Functions.

    Both take ``c1, c2, c3, c4`` (each ``(n,)``, 1/s) and ``r`` (and, with rates, ``c1_t .. c4_t``
    and ``r_t``). The triangle Function returns the stacked rows of each kernel, an ``(n, n)``
    matrix in storage order (column ``i`` is row ``i``, see ``point_update``); the gain Function
    returns only ``K(1, xi_j)``, each ``(n,)``.

    Loop structure: a row is a ``map`` of one fused point Function (:data:`CHUNK` grid points of
    straight-line ``SX``, see :func:`point_update`) over the row; rows are calls of a row
    Function inside block Functions (:func:`block_layout`), so the generated C grows with the
    number of rows only through these calls. Every row reads its coefficient windows, its
    near-diagonal data and its masks as slices of a few per-call vectors (:func:`call_data`),
    which the generated C passes as pointers, so a row costs one fused pass over its points
    plus the copies of its outputs. (CasADi's ``fold``/``mapaccum`` would store the whole state
    history, and a row of ``MX`` vector operations makes ~50 passes over memory; both were
    measured slower, see ``benchmarks/RESULTS.md``.)
    """
    n = scheme.n
    tri_name, gain_name = names or function_names(scheme, with_rates)
    c = [ca.MX.sym(nm, n) for nm in COEFF_NAMES]
    r = ca.MX.sym("r")
    inputs, in_names = [*c, r], [*COEFF_NAMES, "r"]
    ct = r_t = None
    if with_rates:
        ct = [ca.MX.sym(nm, n) for nm in RATE_NAMES]
        r_t = ca.MX.sym("r_t")
        inputs += [*ct, r_t]
        in_names += [*RATE_NAMES, "r_t"]
    data = call_data(CASADI_OPS, scheme, tuple(c), r, tuple(ct) if ct else None, r_t)
    data.update({k: ca.MX(ca.DM(v)) for k, v in row_constants(scheme).items()})
    out_names = ["Ku", "Km"] + (["Ku_t", "Km_t"] if with_rates else [])

    _, stacked = _march(scheme, with_rates, data, outputs=True)
    triangle = ca.Function(tri_name, inputs, stacked, in_names, out_names)
    last, _ = _march(scheme, with_rates, data, outputs=False)
    gain = ca.Function(gain_name, inputs, [k[::-1] for k in last], in_names,
                       [o + "_1" for o in out_names])
    return triangle, gain


@dataclass
class _Buffered:
    """A Function evaluated through its FunctionBuffer on caller-owned numpy arrays."""

    f: ca.Function
    buf: object = field(init=False)
    trigger: object = field(init=False)

    def __post_init__(self) -> None:
        self.buf, self.trigger = self.f.buffer()

    def __call__(self, args: list[NDArray[np.float64]],
                 outs: list[NDArray[np.float64]]) -> list[NDArray[np.float64]]:
        for i, a in enumerate(args):
            self.buf.set_arg(i, a)
        for i, o in enumerate(outs):
            self.buf.set_res(i, o)
        self.trigger()
        if self.buf.ret() != 0:
            raise RuntimeError(f"compiled function {self.f.name()} returned {self.buf.ret()}")
        return outs


@dataclass
class CompiledKernelFunctions:
    """Compiled triangle and gain Functions for one scheme, evaluated without copies."""

    scheme: GoursatScheme
    with_rates: bool
    cache_dir: Path | None = None
    library: object = field(init=False)
    build_seconds: float = field(init=False)
    _tri: _Buffered = field(init=False, repr=False)
    _gain: _Buffered = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t0 = time.perf_counter()
        tri, gain = build_kernel_functions(self.scheme, self.with_rates)
        loaded, self.library = compile_functions(
            [tri, gain], f"hyperno_{'rates' if self.with_rates else 'kernels'}_N{self.scheme.N}",
            cache_dir=self.cache_dir)
        self.build_seconds = time.perf_counter() - t0
        self._tri = _Buffered(loaded[tri.name()])
        self._gain = _Buffered(loaded[gain.name()])

    def _args(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None,
              r_t: float) -> list[NDArray[np.float64]]:
        args = [np.ascontiguousarray(ci, dtype=np.float64) for ci in c]
        args.append(np.array([r], dtype=np.float64))
        if self.with_rates:
            if ct is None:
                raise ValueError("this solver marches the rate system: pass ct and r_t")
            args += [np.ascontiguousarray(ci, dtype=np.float64) for ci in ct]
            args.append(np.array([r_t], dtype=np.float64))
        return args

    def triangle(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None = None,
                 r_t: float = 0.0, out: list[NDArray[np.float64]] | None = None
                 ) -> list[NDArray[np.float64]]:
        """Stacked kernel rows, one flat ``(N + n * n,)`` array per kernel (``N`` NaN first; see
        ``triangle_view``), written into ``out`` if given (see :func:`flat_buffers`)."""
        N = self.scheme.N
        count = 4 if self.with_rates else 2
        if out is None:
            out = flat_buffers(N, count)
        else:
            check_flat_buffers(out, N, count)
        self._tri(self._args(c, r, ct, r_t), [o[N:] for o in out])
        return out

    def gain(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None = None,
             r_t: float = 0.0) -> list[NDArray[np.float64]]:
        """``K(1, xi_j)`` for each kernel, each ``(n,)``."""
        n = self.scheme.n
        outs = [np.empty(n) for _ in range(4 if self.with_rates else 2)]
        return self._gain(self._args(c, r, ct, r_t), outs)
