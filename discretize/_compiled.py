"""The kernel scheme as CasADi Functions (row steps called in blocks) and their compiled
evaluation through the FunctionBuffer interface (no copies of inputs or outputs)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import compile_functions

from ._goursat import (
    CASADI_OPS,
    GoursatScheme,
    check_flat_buffers,
    flat_buffers,
    initial_state,
    row_inputs,
    row_step,
)

COEFF_NAMES = ("c1", "c2", "c3", "c4")
RATE_NAMES = ("c1_t", "c2_t", "c3_t", "c4_t")


def function_names(scheme: GoursatScheme, with_rates: bool) -> tuple[str, str]:
    """Names of the triangle and the gain Functions for a scheme."""
    tag = "rates" if with_rates else "kernels"
    return f"hyperno_{tag}", f"hyperno_{tag}_gain"


def row_blocks(n: int, max_blocks: int = 16, min_block: int = 16) -> list[tuple[int, int]]:
    """Split rows ``0 .. n-1`` into at most ``max_blocks`` consecutive blocks ``(a, b)``."""
    size = max(min_block, -(-n // max_blocks))
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def _step_function(scheme: GoursatScheme, with_rates: bool, length: int,
                   outputs: bool) -> ca.Function:
    """One row step on state vectors of ``length`` entries, as an MX Function."""
    n_state = len(scheme.state_names(with_rates))
    S = ca.MX.sym("S", n_state * length)
    u = ca.MX.sym("u", len(scheme.row_input_names(with_rates)))
    state = ca.vertsplit(S, [j * length for j in range(n_state + 1)])
    new_state, outs = row_step(CASADI_OPS, scheme, state, ca.vertsplit(u), with_rates, length)
    res = [ca.vertcat(*new_state)] + (list(outs) if outputs else [])
    return ca.Function(f"row_step_{'out_' if outputs else ''}L{length}", [S, u], res)


def _grow_state(S: ca.MX, scheme: GoursatScheme, with_rates: bool, old: int, new: int) -> ca.MX:
    """Pad every state vector from ``old`` to ``new`` entries (zeros; NaN for the pad marker)."""
    names = scheme.state_names(with_rates)
    parts = ca.vertsplit(S, [j * old for j in range(len(names) + 1)])
    fill = {name: (np.nan if name == "P" else 0.0) for name in names}
    return ca.vertcat(*[ca.vertcat(p, ca.DM(np.full(new - old, fill[name])))
                        for name, p in zip(names, parts, strict=False)])


def _march(scheme: GoursatScheme, with_rates: bool, U: ca.MX,
           outputs: bool) -> tuple[ca.MX, list[ca.MX]]:
    """March all rows of the scheme over the per-row inputs ``U`` (one column per row).

    Rows are grouped in blocks (:func:`row_blocks`); block ``(a, b)`` marches state vectors of
    length ``b`` only, since rows ``i < b`` touch positions ``k <= i`` (this halves the work of
    the padded triangle). Each block is a Function calling its row step ``b - a`` times, and the
    top level calls the blocks, so the generated C grows with the number of rows only through
    these calls. (Calling the row steps from the top level saved one copy of the outputs, about
    1 ms at N = 1000, but took the compile from 10 s to 15 s.)
    """
    x = ca.DM(np.concatenate([v[:0] for v in initial_state(scheme, with_rates)]))
    length = 0
    ys: list[list[ca.MX]] = []
    for a, b in row_blocks(scheme.n):
        x = _grow_state(x, scheme, with_rates, length, b)
        length = b
        step = _step_function(scheme, with_rates, b, outputs)
        xb = ca.MX.sym("x", step.sparsity_in(0))
        Ub = ca.MX.sym("U", step.size1_in(1), b - a)
        xi, yb = xb, []
        for i in range(b - a):
            res = step.call([xi, Ub[:, i]])
            xi, yb = res[0], yb + [res[1:]]
        stacked = [ca.horzcat(*[y[j] for y in yb]) for j in range(step.n_out() - 1)]
        block = ca.Function(f"rows_{a}_{b}", [xb, Ub], [xi, *stacked])
        res = block.call([x, U[:, a:b]])
        x, ys = res[0], ys + [res[1:]]
    n_y = len(ys[0]) if ys else 0
    return x, [ca.horzcat(*[y[j] for y in ys]) for j in range(n_y)]


def build_kernel_functions(scheme: GoursatScheme, with_rates: bool = False,
                           names: tuple[str, str] | None = None) -> tuple[ca.Function, ca.Function]:
    """The scheme as two CasADi Functions.

    Both take ``c1, c2, c3, c4`` (each ``(n,)``, 1/s) and ``r`` (and, with rates, ``c1_t .. c4_t``
    and ``r_t``). The triangle Function returns the stacked rows of each kernel, an ``(n, n)``
    matrix in storage order (see ``row_step``); the gain Function returns only
    ``K(1, xi_j)``, each ``(n,)``.

    A row step is a Function of ``MX`` vector operations (each a loop in the generated C) and the
    rows are calls of it (see :func:`_march`). CasADi's own ``fold`` is not used: in CasADi 3.8
    it is a ``mapaccum`` that keeps the whole history of the state, ``8 (N+1)^2`` numbers here,
    which made the N = 1000 solve 3x slower and its construction take 30 s.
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
    U = ca.horzcat(*row_inputs(CASADI_OPS, scheme, tuple(c), r,
                               tuple(ct) if ct else None, r_t)).T
    out_names = ["Ku", "Km"] + (["Ku_t", "Km_t"] if with_rates else [])

    _, stacked = _march(scheme, with_rates, U, outputs=True)
    triangle = ca.Function(tri_name, inputs, stacked, in_names, out_names)

    S_end, _ = _march(scheme, with_rates, U, outputs=False)
    kernels_end = [S_end[j * n:(j + 1) * n][::-1] for j in ([0, 1, 8, 9] if with_rates else [0, 1])]
    gain = ca.Function(gain_name, inputs, kernels_end, in_names, [o + "_1" for o in out_names])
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
