"""The kernel scheme as CasADi Functions and their compiled evaluation through the FunctionBuffer
interface (no copies of inputs or outputs).

Loop structure, inside out: fused point Functions (:data:`CHUNK` grid points of straight-line
``SX``; a general body and an interior body with the masks folded in as constants), ``map``-ped
over the segments of a row (:func:`row_segments`), a row Function per block, block Functions that
call the row Function for consecutive rows, and the top-level Functions that prepare the
per-call vectors and call the blocks: the blocks Function (one output per block, which the
compiled backend binds to the block's rows in the caller's buffer), the triangle Function (the
same, assembled into one ``(n, n)`` output per kernel; for code generation) and the gain
Function (the last row only)."""

from __future__ import annotations

import functools
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError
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


def row_blocks(n: int, max_blocks: int = 32, min_block: int = 16) -> list[tuple[int, int]]:
    """Split rows ``0 .. n-1`` into at most ``max_blocks`` consecutive blocks ``(a, b)``."""
    size = max(min_block, -(-n // max_blocks))
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def _names(with_rates: bool) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """Per-point inputs, scalar inputs and outputs of the point Function."""
    pin = POINT_INPUTS + (POINT_INPUTS_RATES if with_rates else ())
    scalars = ("qc4x",) + (("qc4tx",) if with_rates else ())
    pout = POINT_OUTPUTS + (POINT_OUTPUTS_RATES if with_rates else ())
    return pin, scalars, pout


# Per-point inputs that are constant at interior positions (past the near-diagonal positions,
# before the boundary xi = 0 and the padding), and their values there; A21 is -Q2 there.
INTERIOR_CONSTANTS = {"NEAR": 0.0, "QR": 1.0, "NB": 1.0, "PN": 0.0, "Z": 0.0, "Zt": 0.0,
                      "RT": 0.0}


def _point_inputs_used(with_rates: bool, interior: bool) -> tuple[str, ...]:
    """Names of the per-point inputs of the point Function (fewer at interior positions)."""
    pin = _names(with_rates)[0]
    if not interior:
        return pin
    return tuple(nm for nm in pin if nm not in INTERIOR_CONSTANTS and nm != "A21")


def _point_function(scheme: GoursatScheme, with_rates: bool, size: int,
                    interior: bool = False) -> ca.Function:
    """:func:`point_update` at ``size`` consecutive positions, one straight-line ``SX`` body
    (one Function object per size, so that the generated C holds it once).

    With ``interior``, the inputs of :data:`INTERIOR_CONSTANTS` (and ``A21 = -Q2``) are
    constants, which CasADi folds into the expressions: the interior body reads 6 fewer
    inputs per point and has about a third fewer operations."""
    return _point_function_cached(scheme.lam, scheme.mu, scheme.N, scheme.form, with_rates, size,
                                  interior)


@functools.lru_cache(maxsize=64)
def _point_function_cached(lam: float, mu: float, N: int, form: str, with_rates: bool,
                           size: int, interior: bool) -> ca.Function:
    scheme = GoursatScheme(lam, mu, N, form)  # type: ignore[arg-type]
    _, scalars, pout = _names(with_rates)
    used = _point_inputs_used(with_rates, interior)
    p = {name: ca.SX.sym(name, size) for name in used}
    if interior:
        p.update({nm: ca.SX(v) for nm, v in INTERIOR_CONSTANTS.items()})
        p["A21"] = -p["Q2"]
    sc = {name: ca.SX.sym(name) for name in scalars}
    out = point_update(CASADI_OPS, scheme, p, sc["qc4x"], sc.get("qc4tx"))
    tag = "interior" if interior else "points"
    return ca.Function(f"{tag}{size}", [*(p[nm] for nm in used), *sc.values()],
                       [out[o] for o in pout], [*used, *scalars], [f"{o}_out" for o in pout])


# Vectors a row reads through windows: per call (call_data) and constant (row_constants).
WINDOWED = ("Q1", "Q2", "Q3", "Q4", "A21", "Z", "NB", "PN", "QR", "NEAR")
WINDOWED_RATES = ("Qt1", "Qt2", "Qt3", "Qt4", "RT", "Zt")


def _windowed(with_rates: bool) -> tuple[str, ...]:
    return WINDOWED + (WINDOWED_RATES if with_rates else ())


def row_segments(scheme: GoursatScheme, a: int, L: int) -> list[tuple[int, int, bool]]:
    """Segments ``(start, stop, interior)`` of positions ``0 .. L-1`` for the rows ``i >= a``
    of a block: whole chunks of :data:`CHUNK` positions, interior where no row of the block has
    a near-diagonal position (``k < nk``), its boundary (``k = i``) or padding (``k > i``)."""
    n_main = L // CHUNK
    head = min(-(-scheme.nk // CHUNK), n_main)
    tail = max(head, min(a // CHUNK, n_main))
    segs = [(0, head * CHUNK, False), (head * CHUNK, tail * CHUNK, True),
            (tail * CHUNK, n_main * CHUNK, False), (n_main * CHUNK, L, False)]
    return [seg for seg in segs if seg[1] > seg[0]]


def _row_function(scheme: GoursatScheme, with_rates: bool, a: int, L: int) -> ca.Function:
    """One row on positions ``0 .. L-1``, for the rows ``i >= a`` of a block: per segment of
    :func:`row_segments`, a ``map`` of the point Function (general or interior) over its
    chunks (a single call for a remainder shorter than a chunk).

    Inputs: the state (``G`` of length ``L + g_pad``, ``B`` of length ``L``, and the rates) and
    the row's windows of length ``L`` (:data:`WINDOWED`). Outputs: the new state, then the
    row's kernels (``L`` each, NaN at padding). All windows are function inputs, so slicing
    them in the generated C is pointer arithmetic, not a copy.
    """
    pad = g_pad(scheme)
    pout = _names(with_rates)[2]
    st = [ca.MX.sym(name, L + (pad if name.startswith("G") else 0))
          for name in state_names(with_rates)]
    win = {name: ca.MX.sym(name, L) for name in _windowed(with_rates)}
    # point_inputs slices the state; the windows are already this row's (offset 0).
    p = point_inputs(scheme, L, st, win, dict.fromkeys(win, 0), with_rates)
    sc = [win["Q4"][0]] + ([win["Qt4"][0]] if with_rates else [])
    parts: list[list[ca.MX]] = []
    for start, stop, interior in row_segments(scheme, a, L):
        used = _point_inputs_used(with_rates, interior)
        count, rem = divmod(stop - start, CHUNK)
        if rem:  # only the last segment, shorter than a chunk
            f = _point_function(scheme, with_rates, rem, interior)
            parts.append(f.call([p[name][start:stop] for name in used] + sc))
        else:
            fmap = _point_function(scheme, with_rates, CHUNK, interior).map(count, "serial")
            args = [ca.reshape(p[name][start:stop], CHUNK, count) for name in used]
            parts.append([ca.vec(o) for o in fmap.call(args + sc)])
    res = {name: ca.vertcat(*[part[j] for part in parts]) for j, name in enumerate(pout)}
    kernels = [res[name] for name in kernel_names(with_rates)]
    return ca.Function(f"row_{a}_L{L}", [*st, *win.values()],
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
    row = _row_function(scheme, with_rates, a, L)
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
           outputs: bool) -> tuple[list[ca.MX], list[list[ca.MX]]]:
    """All rows: calls of the block Functions of :func:`block_layout`.

    Returns the last row's kernels (each of length ``n``, storage order) and, if ``outputs``,
    for each block ``(a, b, L)`` its rows of each kernel as ``(n, b - a)`` matrices.
    """
    pad = g_pad(scheme)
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
        if outputs:
            stacked.append(res[ns + nkern:])
    return [k[0:scheme.n] for k in last], stacked


def output_names(with_rates: bool) -> list[str]:
    """Names of the kernels the Functions return."""
    return ["Ku", "Km"] + (["Ku_t", "Km_t"] if with_rates else [])


def _kernel_functions(scheme: GoursatScheme, with_rates: bool, names: tuple[str, str] | None
                      ) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The blocks, triangle and gain Functions (see :func:`build_kernel_functions`).

    The blocks Function returns the rows of each block of :func:`block_layout` as a separate
    output, ordered block by block: CasADi's generated C writes an output as soon as its block
    is done, so every block's rows go from a work vector that stays in cache straight to the
    caller's buffer (a single ``(n, n)`` output is assembled in a work vector of 8 n^2 bytes per
    kernel first and then copied). The triangle Function is a call of it plus that assembly.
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
    out_names = output_names(with_rates)

    _, stacked = _march(scheme, with_rates, data, outputs=True)
    layout = block_layout(scheme)
    blocks = ca.Function(f"{tri_name}_blocks", inputs, [o for blk in stacked for o in blk],
                         in_names, [f"{k}_rows_{a}_{b}" for a, b, _ in layout for k in out_names])
    per_block = blocks.call(inputs)
    nk = len(out_names)
    triangle = ca.Function(tri_name, inputs,
                           [ca.horzcat(*per_block[j::nk]) for j in range(nk)], in_names, out_names)
    last, _ = _march(scheme, with_rates, data, outputs=False)
    gain = ca.Function(gain_name, inputs, [k[::-1] for k in last], in_names,
                       [o + "_1" for o in out_names])
    return blocks, triangle, gain


def build_kernel_functions(scheme: GoursatScheme, with_rates: bool = False,
                           names: tuple[str, str] | None = None) -> tuple[ca.Function, ca.Function]:
    """The scheme as two CasADi Functions.

    Both take ``c1, c2, c3, c4`` (each ``(n,)``, 1/s) and ``r`` (and, with rates, ``c1_t .. c4_t``
    and ``r_t``). The triangle Function returns the stacked rows of each kernel, an ``(n, n)``
    matrix in storage order (column ``i`` is row ``i``, see ``point_update``); the gain Function
    returns only ``K(1, xi_j)``, each ``(n,)``.

    Loop structure: a row is a ``map`` of fused point Functions (:data:`CHUNK` grid points of
    straight-line ``SX``, see :func:`point_update`; a variant with the masks folded in for the
    interior positions, :func:`row_segments`) over the row; rows are calls of a row Function
    inside block Functions (:func:`block_layout`), so the generated C grows with the number of
    rows only through these calls. Every row reads its coefficient windows, its near-diagonal
    data and its masks as slices of a few per-call vectors (:func:`call_data`), which the
    generated C passes as pointers, so a row costs one fused pass over its points plus the
    copies of its outputs. (CasADi's ``fold``/``mapaccum`` would store the whole state history,
    and a row of ``MX`` vector operations makes ~50 passes over memory; both were measured
    slower, see ``benchmarks/RESULTS.md``.)
    """
    _, triangle, gain = _kernel_functions(scheme, with_rates, names)
    return triangle, gain


def _addresses(arrays: list[NDArray[np.float64]]) -> tuple[tuple[int, int], ...]:
    """(address, size) of each array: what a FunctionBuffer binding points at."""
    return tuple((a.__array_interface__["data"][0], a.size) for a in arrays)


@dataclass
class _Buffered:
    """A Function evaluated through its FunctionBuffer on caller-owned numpy arrays.

    Outputs are bound by :meth:`bind` and stay bound: a FunctionBuffer holds raw pointers, so
    a caller that passes buffers at the same addresses again (reused or recycled memory) need
    not bind them again, which at N = 1000 saves 64 ``set_res`` calls (~50 us) per triangle.
    """

    f: ca.Function
    buf: object = field(init=False)
    trigger: object = field(init=False)
    bound: tuple[tuple[int, int], ...] = field(init=False, default=())

    def __post_init__(self) -> None:
        self.buf, self.trigger = self.f.buffer()

    def bind(self, outs: list[NDArray[np.float64]], key: tuple[tuple[int, int], ...] = ()
             ) -> None:
        """Bind ``outs`` (contiguous float64) as the outputs; ``key`` identifies them (see
        :func:`_addresses`), so that a caller can skip binding the same memory again."""
        for i, o in enumerate(outs):
            self.buf.set_res(i, o)
        self.bound = key

    def __call__(self, args: list[NDArray[np.float64]]) -> None:
        """Evaluate on ``args`` into the bound outputs, which must still be alive."""
        for i, a in enumerate(args):
            self.buf.set_arg(i, a)
        self.trigger()
        if self.buf.ret() != 0:
            raise RuntimeError(f"compiled function {self.f.name()} returned {self.buf.ret()}")


class _Lease:
    """Holder of a pooled buffer: numpy arrays made from it keep it alive, and when the last
    one is gone its buffer returns to the pool."""

    __slots__ = ("__array_interface__", "__weakref__")

    def __init__(self, raw: NDArray[np.float64]) -> None:
        self.__array_interface__ = raw.__array_interface__


POOL_MIN_BYTES = 1 << 20
"""Output buffers from this size on come from an :class:`OutputPool` (smaller ones are cheap
to allocate: the C allocator reuses them without new pages)."""


@dataclass
class OutputPool:
    """Flat output buffers (:func:`flat_buffers` layout) recycled once no array refers to them.

    A solve that allocates new output arrays every call pays for new pages (16 MB at N = 1000,
    zeroed by the OS on first touch, ~0.5 ms). Arrays from :meth:`take` look like any other
    array; when the last array that refers to one (the result, a view of it) is gone, its
    memory goes back to the pool and the next :meth:`take` hands it out again, already mapped
    and, if the caller dropped the previous result, still in cache. At most ``keep`` free
    buffers are kept.
    """

    N: int
    keep: int = 4
    _free: list[NDArray[np.float64]] = field(init=False, default_factory=list, repr=False)
    _padded: set[int] = field(init=False, default_factory=set, repr=False)

    def _release(self, raw: NDArray[np.float64]) -> None:
        if len(self._free) < self.keep:
            self._free.append(raw)
        else:
            self._padded.discard(raw.__array_interface__["data"][0])

    def padded(self, arr: NDArray[np.float64]) -> bool:
        """Whether ``arr`` (from :meth:`take`) holds NaN past the end of every row (the
        :func:`flat_buffers` layout): :meth:`mark_padded` was called on its memory by a writer
        that leaves those positions alone afterwards (the C march, the in-place extrapolation).
        Such a buffer need not be padded again: half of the triangle's stores."""
        return arr.__array_interface__["data"][0] in self._padded

    def mark_padded(self, arr: NDArray[np.float64]) -> None:
        """Record that ``arr`` (from :meth:`take`) holds NaN past every row's end."""
        self._padded.add(arr.__array_interface__["data"][0])

    def take(self, count: int) -> list[NDArray[np.float64]]:
        """``count`` buffers of shape ``(N + (N+1)^2,)``, each starting with ``N`` NaN."""
        out = []
        # the most recently freed buffers, in the order they were freed: a result dropped as a
        # whole (Ku, then Km) gives the next solve the same buffers in the same places, so the
        # compiled functions need not bind their outputs again (binding is ~50 calls)
        free = self._free[-count:] if count <= len(self._free) else []
        if free:
            del self._free[-count:]
        for k in range(count):
            if free:
                raw = free[k]
                raw[:self.N] = np.nan
            elif self._free:
                raw = self._free.pop()
                raw[:self.N] = np.nan
            else:
                raw = flat_buffers(self.N, 1)[0]
            lease = _Lease(raw)
            weakref.finalize(lease, self._release, raw)
            out.append(np.asarray(lease))
        return out


_SHARED_POOLS: dict[int, OutputPool] = {}


def shared_pool(N: int) -> OutputPool | None:
    """The output pool of the compiled triangles on grid ``N`` (one per ``N``, shared by the C
    march and the CasADi library, whose writers all keep the NaN padding), or None below
    :data:`POOL_MIN_BYTES` per kernel."""
    if 8 * (N + (N + 1) ** 2) < POOL_MIN_BYTES:
        return None
    pool = _SHARED_POOLS.get(N)
    if pool is None:
        pool = _SHARED_POOLS.setdefault(N, OutputPool(N))
    return pool


@dataclass
class CompiledKernelFunctions:
    """Compiled blocks and gain Functions for one scheme, evaluated without copies: each
    block's rows are written straight into their place in the caller's buffers. Large
    triangles without ``out`` go into arrays from an :class:`OutputPool`."""

    scheme: GoursatScheme
    with_rates: bool
    cache_dir: Path | None = None
    library: object = field(init=False)
    build_seconds: float = field(init=False)
    pool: OutputPool | None = field(init=False, repr=False)
    _blocks: _Buffered = field(init=False, repr=False)
    _gain: _Buffered = field(init=False, repr=False)
    _rows: list[tuple[int, int]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t0 = time.perf_counter()
        blocks, _, gain = _kernel_functions(self.scheme, self.with_rates, None)
        loaded, self.library = compile_functions(
            [blocks, gain], f"hyperno_{'rates' if self.with_rates else 'kernels'}_N{self.scheme.N}",
            cache_dir=self.cache_dir)
        self.build_seconds = time.perf_counter() - t0
        self._blocks = _Buffered(loaded[blocks.name()])
        self._gain = _Buffered(loaded[gain.name()])
        self._rows = [(a, b) for a, b, _ in block_layout(self.scheme)]
        self.pool = shared_pool(self.scheme.N)

    def _args(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None,
              r_t: float) -> list[NDArray[np.float64]]:
        args = [np.ascontiguousarray(ci, dtype=np.float64) for ci in c]
        args.append(np.array([r], dtype=np.float64))
        if self.with_rates:
            if ct is None:
                raise ParameterError("ct = None, but this solver marches the rate system: "
                                     "pass ct and r_t.", name="ct", value=None,
                                     allowed="coefficient rates, shape (4, N+1)")
            args += [np.ascontiguousarray(ci, dtype=np.float64) for ci in ct]
            args.append(np.array([r_t], dtype=np.float64))
        return args

    def triangle(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None = None,
                 r_t: float = 0.0, out: list[NDArray[np.float64]] | None = None
                 ) -> list[NDArray[np.float64]]:
        """Stacked kernel rows, one flat ``(N + n * n,)`` array per kernel (``N`` NaN first; see
        ``triangle_view``), written into ``out`` if given (see :func:`flat_buffers`), else into
        arrays from :attr:`pool` (new arrays below :data:`POOL_MIN_BYTES` per kernel)."""
        N = self.scheme.N
        count = 4 if self.with_rates else 2
        if out is None:
            out = self.pool.take(count) if self.pool is not None else flat_buffers(N, count)
        else:
            check_flat_buffers(out, N, count)
        args = self._args(c, r, ct, r_t)
        key = _addresses(out)
        if key != self._blocks.bound:
            n = self.scheme.n
            self._blocks.bind([o[N + a * n:N + b * n] for a, b in self._rows for o in out], key)
        self._blocks(args)
        if self.pool is not None:
            for o in out:  # the blocks write whole rows, NaN past each row's end included
                self.pool.mark_padded(o)
        return out

    def gain(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None = None,
             r_t: float = 0.0) -> list[NDArray[np.float64]]:
        """``K(1, xi_j)`` for each kernel, each ``(n,)``."""
        n = self.scheme.n
        outs = [np.empty(n) for _ in range(4 if self.with_rates else 2)]
        self._gain.bind(outs)  # two small new arrays: binding is cheaper than comparing
        self._gain(self._args(c, r, ct, r_t))
        return outs
