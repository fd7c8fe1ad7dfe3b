r"""The trained gain network as a CasADi expression graph, for C that needs no torch.

:func:`network_gain_function` rebuilds a ``gain``-preset model's map
:math:`(\hat c_1..\hat c_4, \hat r) \mapsto (\hat K^u(1, \xi_j), \hat K^m(1, \xi_j))` as a CasADi
``MX`` Function with the signature of the exact solver's gain Function (inputs ``c1..c4``, each
``N+1`` samples, and ``r``; outputs ``Ku``, ``Km``, each ``N+1``), so a controller can swap one
for the other. The arithmetic is the model's in float64: the input normalization, the input
projection if the model has one (``input_modes``), the hidden layers and the readout (the
trunk and the target statistics folded in), with the trained float32 weights as constants
(exactly representable in float64). A ``scaled`` model without a coarse prior (the shipped
``paper-2x2-loop``) is written the same way (:func:`scaled_spec`): its folded MLP, then the
exponential of the log-norm times the normalized shape, plus the linear prior :math:`J x`.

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

import casadi as ca
import numpy as np
import torch
from numpy.typing import NDArray

from hyperno._validation import HypernoError
from hyperno.symbolic import MLPSpec, ScaledMLPSpec, mlp_gain_function
from hyperno.symbolic._network import ACTIVATIONS, activate

from ._deeponet import GainDeepONet, KernelOperator
from ._scaled import Q_FLOOR, ScaledGainNet

INPUT_NAMES: tuple[str, ...] = ("c1", "c2", "c3", "c4", "r")
OUTPUT_NAMES: tuple[str, ...] = ("Ku", "Km")


class ExportError(HypernoError, ValueError):
    """A model that cannot be written as a CasADi graph (another preset or activation)."""


def casadi_activation(h: ca.MX, name: str) -> ca.MX:
    """The hidden-layer nonlinearity ``name`` (relu, tanh, silu, gelu) on a CasADi expression,
    as torch computes it (:func:`hyperno.symbolic._network.activate`)."""
    if name not in ACTIVATIONS:
        raise ExportError(f"activation = {name!r} cannot be exported; allowed: "
                          f"{', '.join(ACTIVATIONS)}.")
    return activate(h, name)


def _f64(t: torch.Tensor) -> NDArray[np.float64]:
    return t.detach().cpu().double().numpy()


def multiply_adds(model: KernelOperator) -> int:
    """Multiply-adds of one evaluation of :func:`network_gain_function` (the chosen forms; for
    a ``scaled`` model its folded MLP and the linear prior :math:`J x`)."""
    if isinstance(model, ScaledGainNet):
        spec = scaled_spec(model)
        return sum(a.size for a, _ in spec.mlp.maps) + (0 if spec.J is None else spec.J.size)
    return sum(a.size for a, _ in affine_maps(model)[0])


def affine_maps(model: KernelOperator
                ) -> tuple[list[tuple[NDArray[np.float64], NDArray[np.float64]]], list[bool]]:
    """The model's affine maps in evaluation order, float64, and after which an activation
    follows. The input normalization is not among them (it is applied before)."""
    if not isinstance(model, GainDeepONet):
        preset = getattr(getattr(model, "config", None), "preset", type(model).__name__)
        why = {"paper": "its conv branch on the 2-D grid has no export",
               "scaled": "its output is a normalized shape times an exponential; "
                         "scaled_spec writes it"}.get(preset, "it has no export")
        raise ExportError(f"only the gain-only preset 'gain' (and 'scaled' without a coarse "
                          f"prior, scaled_spec) can be exported to C; this model is {preset!r} "
                          f"({why}).")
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


@torch.no_grad()
def scaled_folded(model: ScaledGainNet) -> dict:
    r"""The layers of a ``scaled`` model without a coarse prior with its fixed linear parts
    folded in, float64 tensors: the evaluation that :class:`~hyperno.learn.NetworkKernels`
    caches and :func:`scaled_spec` writes.

    The branch input is the normalized samples and ``r``, the normalized growth features
    (``growth_features``: linear in the normalized samples, so they fold into the first layer)
    and (``linear_prior``) the normalized :math:`q`, the first layer's last column. The shape
    head (POD coefficients times the basis, the shape statistics) and the log-norm head (its
    statistics) fold into one readout.

    Returns
    -------
    dict
        ``mean, std`` (4 (N+1) + 1,): the input normalization of ``(c, r)``; ``layers``: the
        hidden layers as ``(W (out, in), b)``, the first one on the normalized inputs (and the
        normalized ``q``); ``M`` (width, 2 (N+1) + 1), ``m0`` (2 (N+1) + 1,): the readout
        ``h @ M + m0`` of the shape (``Ku``, ``Km``) and the log-norm; with ``linear_prior``
        ``J`` (2 (N+1), 4 (N+1) + 1) and ``q_stats`` (mean, spread, minimum of :math:`q`).
    """
    if not isinstance(model, ScaledGainNet) or model.prior is not None:
        raise ExportError("only a 'scaled' model without a coarse prior (coarse_N = None) "
                          "folds into fixed layers: the coarse prior is a kernel solve per call.")
    cfg = model.config
    n1 = cfg.N + 1
    lin = [m for m in model.body if isinstance(m, torch.nn.Linear)]
    W1, b1 = lin[0].weight.double(), lin[0].bias.double()
    n_in = 4 * n1 + 1
    if cfg.growth_features:
        # g = c @ growth per channel: (B, 4, 2); c = cn * c_std + c_mean
        G = model.growth.double()  # (N+1, 2)
        c_std, c_mean = model.c_std.double(), model.c_mean.double()  # (4, N+1)
        L = torch.zeros(8, n_in, dtype=torch.float64)  # d g_flat / d cn_flat
        for k in range(4):
            for q in range(2):
                L[2 * k + q, k * n1:(k + 1) * n1] = c_std[k] * G[:, q]
        g0 = torch.einsum("kp,pq->kq", c_mean, G).flatten()
        gs, gm = model.g_std.double(), model.g_mean.double()
        Wg = W1[:, n_in:n_in + 8] / gs  # acts on (g - g_mean) / g_std
        W1 = torch.cat([W1[:, :n_in] + Wg @ L, W1[:, n_in + 8:]], dim=1)
        b1 = b1 + Wg @ (g0 - gm)
    p = cfg.n_basis
    A, a = model.head.weight.double(), model.head.bias.double()  # (2p, width), (2p,)
    basis = model.basis.double()  # (2, p, N+1)
    ys, ym = model.y_std.double(), model.y_mean.double()  # (2, N+1)
    bias = model.bias.double()  # (2, 1)
    blocks, offs = [], []
    for k in range(2):
        Bk = basis[k] * ys[k]  # (p, N+1)
        blocks.append(A[k * p:(k + 1) * p].T @ Bk)
        offs.append(a[k * p:(k + 1) * p] @ Bk + ym[k] + ys[k] * bias[k])
    e_mean, e_std = model.ell_stats.double()
    blocks.append(model.head_ell.weight.double().T * e_std)  # the log-norm: one more column
    offs.append(model.head_ell.bias.double() * e_std + e_mean)
    out = {"mean": torch.cat([model.c_mean.flatten(), model.r_stats[0:1]]).double(),
           "std": torch.cat([model.c_std.flatten(), model.r_stats[1:2]]).double(),
           "layers": [(W1, b1)] + [(m.weight.double(), m.bias.double()) for m in lin[1:]],
           "M": torch.cat(blocks, dim=1), "m0": torch.cat(offs)}
    if cfg.linear_prior:
        out["J"] = model.J.double()
        out["q_stats"] = model.q_stats.double()
    return out


def scaled_spec(model: ScaledGainNet) -> ScaledMLPSpec:
    """A ``scaled`` model without a coarse prior as a :class:`~hyperno.symbolic.ScaledMLPSpec`
    (float64, :func:`scaled_folded`'s layers): what :func:`network_gain_function` writes as C
    and the compiled loop builds into its step.

    Raises
    ------
    ExportError
        A coarse prior (a kernel solve per call), or an activation the export does not write.
    """
    f = scaled_folded(model)
    name = model.config.activation
    if name not in ACTIVATIONS:
        raise ExportError(f"activation = {name!r} cannot be exported; allowed: "
                          f"{', '.join(ACTIVATIONS)}.")
    mean, std = _f64(f["mean"]), _f64(f["std"])
    maps = [(_f64(W), _f64(b)) for W, b in f["layers"]] + [(_f64(f["M"]).T.copy(), _f64(f["m0"]))]
    act = [True] * len(f["layers"]) + [False]
    if "J" not in f:
        return ScaledMLPSpec(mlp=MLPSpec(mean=mean, std=std, maps=tuple(maps), act=tuple(act),
                                         activation=name))
    qm, qs, qmin = (float(v) for v in f["q_stats"])
    mlp = MLPSpec(mean=np.append(mean, qm), std=np.append(std, qs), maps=tuple(maps),
                  act=tuple(act), activation=name)
    return ScaledMLPSpec(mlp=mlp, J=_f64(f["J"]), q_min=qmin, q_floor=Q_FLOOR)


def network_spec_of(model: KernelOperator) -> MLPSpec | ScaledMLPSpec:
    """The spec of a model that has one: :func:`gain_spec` for the ``gain`` preset,
    :func:`scaled_spec` for the ``scaled`` preset without a coarse prior.

    Raises
    ------
    ExportError
        Any other model (the ``paper`` preset, a coarse prior).
    """
    if isinstance(model, ScaledGainNet):
        return scaled_spec(model)
    return gain_spec(model)


def network_gain_function(model: KernelOperator, *, name: str = "hyperno_net_gain"
                          ) -> ca.Function:
    """The gain network of ``model`` as a CasADi Function (float64).

    Parameters
    ----------
    model : KernelOperator
        A trained ``gain``-preset model (any activation; with or without ``input_modes``; POD
        or MLP trunk: the trunk is evaluated once on the grid and folded in), or a ``scaled``
        model without a coarse prior (:func:`scaled_spec`; with or without the linear prior).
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
        Another model (the ``paper`` preset's conv branch, the ``scaled`` preset's coarse
        prior: a kernel solve per call, have no export).
    """
    return mlp_gain_function(network_spec_of(model), model.config.N + 1, name=name)


def gain_spec(model: KernelOperator) -> MLPSpec:
    """The gain network of a ``gain``-preset ``model`` as an :class:`~hyperno.symbolic.MLPSpec`
    (float64: the input normalization, the chosen affine forms, the activation), what
    :func:`network_gain_function` writes as C.

    Raises
    ------
    ExportError
        Another preset, or an activation the export does not write.
    """
    maps, act = affine_maps(model)
    name = model.config.activation
    if name not in ACTIVATIONS:
        raise ExportError(f"activation = {name!r} cannot be exported; allowed: "
                          f"{', '.join(ACTIVATIONS)}.")
    mean = np.concatenate([_f64(model.c_mean).ravel(), _f64(model.r_stats)[:1]])
    std = np.concatenate([_f64(model.c_std).ravel(), _f64(model.r_stats)[1:2]])
    return MLPSpec(mean=mean, std=std, maps=tuple(maps), act=tuple(act), activation=name)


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
