"""The kernel scheme as CasADi Functions (a ``fold`` over rows) and their compiled evaluation."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno.symbolic import compile_functions

from ._goursat import CASADI_OPS, GoursatScheme, initial_state, row_inputs, row_step

COEFF_NAMES = ("c1", "c2", "c3", "c4")
RATE_NAMES = ("c1_t", "c2_t", "c3_t", "c4_t")


def function_names(scheme: GoursatScheme, with_rates: bool) -> tuple[str, str]:
    """Names of the triangle and the gain Functions for a scheme."""
    tag = "rates" if with_rates else "kernels"
    return f"hyperno_{tag}", f"hyperno_{tag}_gain"


def build_kernel_functions(scheme: GoursatScheme, with_rates: bool = False,
                           names: tuple[str, str] | None = None) -> tuple[ca.Function, ca.Function]:
    """The scheme as two CasADi Functions with loop structure.

    Both take ``c1, c2, c3, c4`` (each ``(n,)``, 1/s) and ``r`` (and, with rates, ``c1_t .. c4_t``
    and ``r_t``). The triangle Function returns the stacked rows of each kernel, an ``(n, n)``
    matrix in storage order (see ``row_step``); the gain Function returns only
    ``K(1, xi_j)``, each ``(n,)``. The rows are a ``fold`` of one row step written with ``MX``
    vector operations, so the generated C is a loop whose size does not grow with the grid.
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
    n_state = len(scheme.state_names(with_rates))
    S = ca.MX.sym("S", n_state * n)
    u = ca.MX.sym("u", U.shape[0])
    state = ca.vertsplit(S, [j * n for j in range(n_state + 1)])
    new_state, outs = row_step(CASADI_OPS, scheme, state, ca.vertsplit(u), with_rates)
    S_new = ca.vertcat(*new_state)
    S0 = ca.DM(np.concatenate(initial_state(scheme, with_rates)))

    step = ca.Function("row_step", [S, u], [S_new, *outs])
    res = step.fold(n)(S0, U)
    out_names = ["Ku", "Km"] + (["Ku_t", "Km_t"] if with_rates else [])
    triangle = ca.Function(tri_name, inputs, list(res[1:]), in_names, out_names)

    step_gain = ca.Function("row_step_gain", [S, u], [S_new])
    S_end = step_gain.fold(n)(S0, U)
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
                 r_t: float = 0.0) -> list[NDArray[np.float64]]:
        """Stacked kernel rows in storage order, one flat ``(n * n,)`` array per kernel."""
        n = self.scheme.n
        outs = [np.empty(n * n) for _ in range(4 if self.with_rates else 2)]
        return self._tri(self._args(c, r, ct, r_t), outs)

    def gain(self, c: NDArray[np.float64], r: float, ct: NDArray[np.float64] | None = None,
             r_t: float = 0.0) -> list[NDArray[np.float64]]:
        """``K(1, xi_j)`` for each kernel, each ``(n,)``."""
        n = self.scheme.n
        outs = [np.empty(n) for _ in range(4 if self.with_rates else 2)]
        return self._gain(self._args(c, r, ct, r_t), outs)
