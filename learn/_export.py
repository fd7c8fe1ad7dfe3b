r"""The trained gain network as a CasADi expression graph, for C that needs no torch.

:func:`network_gain_function` rebuilds a ``gain``-preset model's map
:math:`(\hat c_1..\hat c_4, \hat r) \mapsto (\hat K^u(1, \xi_j), \hat K^m(1, \xi_j))` as a CasADi
``MX`` Function with the signature of the exact solver's gain Function (inputs ``c1..c4``, each
``N+1`` samples, and ``r``; outputs ``Ku``, ``Km``, each ``N+1``), so a controller can swap one
for the other. The arithmetic is the model's in float64: the input normalization, the input
projection if the model has one (``input_modes``), the hidden layers and the readout (the
trunk and the target statistics folded in), with the trained float32 weights as constants
(exactly representable in float64).

How the products are written decides the speed of the generated C (``benchmarks/deeponet_c.py``).
CasADi turns ``mtimes`` of a dense matrix into ``casadi_mtimes_dense``, a triple loop whose
inner loop is a strided in-memory reduction that gcc cannot vectorize, and ``SX`` unrolls every
multiply-add into a scalar statement (megabytes of C, minutes of gcc). Here every affine map
:math:`y = A h + b` is written column by column, :math:`y = b + \sum_j A_{:, j} h_j`: each term is
one elementwise vector operation, which CasADi emits as a plain loop over a constant array and
gcc vectorizes. Where a linear map can be kept factored or folded (an input projection into the
first layer, the readout's head into its trunk), the form with fewer multiply-adds is used.
"""

from __future__ import annotations

import copy
import math

import casadi as ca
import numpy as np
import torch
from numpy.typing import NDArray

from hyperno._validation import HypernoError

from ._deeponet import GainDeepONet, KernelOperator

INPUT_NAMES: tuple[str, ...] = ("c1", "c2", "c3", "c4", "r")
OUTPUT_NAMES: tuple[str, ...] = ("Ku", "Km")


class ExportError(HypernoError, ValueError):
    """A model that cannot be written as a CasADi graph (another preset or activation)."""


def _affine(h: ca.MX, A: NDArray[np.float64], b: NDArray[np.float64]) -> ca.MX:
    """``A @ h + b`` as a sum of columns ``A[:, j] * h[j]`` (vectorizable loops in the C)."""
    parts = ca.vertsplit(h)
    acc = ca.MX(ca.DM(b))
    for j, hj in enumerate(parts):
        acc = acc + ca.DM(A[:, j]) * hj
    return acc


def casadi_activation(h: ca.MX, name: str) -> ca.MX:
    """The hidden-layer nonlinearity ``name`` (relu, tanh, silu, gelu) on a CasADi expression,
    as torch computes it."""
    if name == "relu":
        return ca.fmax(h, 0.0)
    if name == "tanh":
        return ca.tanh(h)
    if name == "silu":  # x sigmoid(x), as torch.nn.SiLU
        return h / (1.0 + ca.exp(-h))
    if name == "gelu":  # the exact (erf) GELU, torch.nn.GELU's default
        return 0.5 * h * (1.0 + ca.erf(h / math.sqrt(2.0)))
    raise ExportError(f"activation = {name!r} cannot be exported; allowed: relu, tanh, silu, "
                      "gelu.")


def _f64(t: torch.Tensor) -> NDArray[np.float64]:
    return t.detach().cpu().double().numpy()


def multiply_adds(model: KernelOperator) -> int:
    """Multiply-adds of one evaluation of :func:`network_gain_function` (the chosen forms)."""
    return sum(a.size for a, _ in affine_maps(model)[0])


def affine_maps(model: KernelOperator
                ) -> tuple[list[tuple[NDArray[np.float64], NDArray[np.float64]]], list[bool]]:
    """The model's affine maps in evaluation order, float64, and after which an activation
    follows. The input normalization is not among them (it is applied before)."""
    if not isinstance(model, GainDeepONet):
        preset = getattr(getattr(model, "config", None), "preset", type(model).__name__)
        why = {"paper": "its conv branch on the 2-D grid has no export",
               "scaled": "it calls the exact solver on a coarse grid and normalizes its output, "
                         "which the export does not write"}.get(preset, "it has no export")
        raise ExportError(f"only the gain-only preset 'gain' can be exported to C; this model is "
                          f"{preset!r} ({why}).")
    cfg = model.config
    model = copy.deepcopy(model).double().eval()  # products of weights (the readout) in float64
    lin = [m for m in model.body if isinstance(m, torch.nn.Linear)]
    maps: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    act: list[bool] = []
    W1, b1 = _f64(lin[0].weight), _f64(lin[0].bias)
    if cfg.input_modes is not None:
        P = _f64(model.in_basis) / _f64(model.in_scale)[:, None]  # (k, n_in)
        k, n_in = P.shape
        if n_in * k + k * W1.shape[0] < n_in * W1.shape[0]:  # keep the projection explicit
            maps.append((P, np.zeros(k)))
            act.append(False)
        else:
            W1 = W1 @ P
    maps.append((W1, b1))
    act.append(True)
    for L in lin[1:]:
        maps.append((_f64(L.weight), _f64(L.bias)))
        act.append(True)
    # readout: features f = head(h), (2, p); out_k = f_k @ W[k] + w0[k]
    with torch.no_grad():
        W, w0 = model.readout(gains_only=True)
    W, w0 = _f64(W), _f64(w0)  # (2, p, N+1), (2, N+1)
    A, a = _f64(model.head.weight), _f64(model.head.bias)  # (2p, width), (2p,)
    p, n1 = W.shape[1], W.shape[2]
    width = A.shape[1]
    R = np.zeros((2 * n1, 2 * p))  # block-diagonal trunk: out = R f + w0
    for k in range(2):
        R[k * n1:(k + 1) * n1, k * p:(k + 1) * p] = W[k].T
    r0 = w0.reshape(-1)
    if width * 2 * p + 2 * p * n1 < width * 2 * n1:  # factored: head, then trunk (per kernel)
        maps.append((A, a))
        act.append(False)
        maps.append((R, r0))
        act.append(False)
    else:
        maps.append((R @ A, R @ a + r0))
        act.append(False)
    return maps, act


def network_gain_function(model: KernelOperator, *, name: str = "hyperno_net_gain"
                          ) -> ca.Function:
    """The gain network of ``model`` as a CasADi Function (float64).

    Parameters
    ----------
    model : KernelOperator
        A trained ``gain``-preset model (any activation; with or without ``input_modes``; POD
        or MLP trunk: the trunk is evaluated once on the grid and folded in).
    name : str
        Name of the Function (and of the C function generated from it).

    Returns
    -------
    casadi.Function
        Inputs ``c1, c2, c3, c4`` (each ``(N+1, 1)``, the estimates on the grid
        :math:`x_i = i/N`) and ``r`` (scalar); outputs ``Ku``, ``Km`` (each ``(N+1, 1)``):
        :math:`\\hat K^u(1, \\xi_j)`, :math:`\\hat K^m(1, \\xi_j)`.

    Raises
    ------
    ExportError
        Another preset (the ``paper`` preset's conv branch has no export).
    """
    maps, act = affine_maps(model)
    cfg = model.config
    n1 = cfg.N + 1
    ins = [ca.MX.sym(s, n1) for s in INPUT_NAMES[:4]] + [ca.MX.sym("r")]
    mean = np.concatenate([_f64(model.c_mean).ravel(), _f64(model.r_stats)[:1]])
    std = np.concatenate([_f64(model.c_std).ravel(), _f64(model.r_stats)[1:2]])
    h = (ca.vertcat(*ins) - ca.DM(mean)) / ca.DM(std)
    for (A, b), a in zip(maps, act, strict=True):
        h = _affine(h, A, b)
        if a:
            h = casadi_activation(h, cfg.activation)
    return ca.Function(name, ins, [h[:n1], h[n1:]], list(INPUT_NAMES), list(OUTPUT_NAMES))


def torch_gains64(model: KernelOperator, c: NDArray[np.float64], r: NDArray[np.float64]
                  ) -> NDArray[np.float64]:
    """The model's gains in float64 torch (a float64 copy of the model), shape (B, 2, N+1),
    from ``c`` (B, 4, N+1) and ``r`` (B,): the reference of the C export."""
    m64 = copy.deepcopy(model).double().eval()
    with torch.no_grad():
        g = m64.gains(torch.as_tensor(np.asarray(c), dtype=torch.float64),
                      torch.as_tensor(np.asarray(r), dtype=torch.float64))
    return g.numpy()


_activate = casadi_activation  # the former private names
_affine_maps = affine_maps
