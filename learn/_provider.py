r"""A :class:`~hyperno.KernelProvider` backed by a trained kernel operator.

The loop's grid is fixed, so everything after the branch net is precomputed once: the trunk on
the output points :math:`\xi_j` (the last row :math:`x = 1` for the full-kernel ``paper``
preset), the two linear heads and the target statistics fold into one matrix :math:`M` and one
vector :math:`m_0`,

.. math::

    [\hat K^u(1, \xi_j), \hat K^m(1, \xi_j)] = h(\hat c, \hat r)\, M + m_0,

with :math:`h` the last hidden layer of the branch. For the ``gain`` preset one evaluation is
the input normalization, the branch MLP (an input PCA, if the model has one, folds into its
first layer) and one matrix product; for the ``scaled`` preset without a coarse prior the same,
then the log-norm/shape recombination (and :math:`J x` in float64 with the linear prior).

At batch 1 a call costs mostly per-operation overhead, so the cached path creates no tensor per
call: float32 copies of the folded weights, preallocated input, hidden and output vectors (the
input a numpy array shared with its tensor, the output read through a numpy view), one
``addmv`` and one in-place activation per layer. The cache is rebuilt when it no longer matches
the model (its training flag, or the version counter of one of its parameters or buffers;
:meth:`NetworkKernels.refresh` for changes those do not see).

Inputs outside the training statistics are not silently accepted: a call is *out of
distribution* when some :math:`\hat c_k(x_i)` leaves
:math:`[\min_k(x_i) - \delta R_k, \max_k(x_i) + \delta R_k]` (the training minimum and maximum at
that grid point, widened by ``margin`` :math:`\delta` times the channel's whole training range
:math:`R_k`), or :math:`\hat r` leaves its widened training range. Such calls are counted
(``ood_count``); by default a warning is issued once, or, with ``on_ood="raise"``, an
:class:`OutOfDistributionError` stops the run, or, with ``on_ood="fallback"``, that call returns
the exact gains instead (counted in ``fallback_count``). A model is for one projection box (the
training set's): with ``box`` given, an input outside the box (some :math:`|\hat c_k(x_i)|`
above its bound, or :math:`|\hat r|` above its bound) is out of distribution too, whatever the
statistics' margin.
"""

from __future__ import annotations

import logging
import math
import operator
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from hyperno._validation import HypernoError, ParameterError, check_choice, check_positive
from hyperno.symbolic import MLPSpec, ScaledMLPSpec

from ._deeponet import GainDeepONet, KernelOperator, PaperDeepONet
from ._export import ExportError, network_spec_of, scaled_folded
from ._scaled import Q_FLOOR as _Q_FLOOR
from ._scaled import ScaledGainNet

log = logging.getLogger(__name__)

ON_OOD: tuple[str, ...] = ("count", "warn", "raise", "fallback")
BACKENDS: tuple[str, ...] = ("torch", "numpy", "float64")


class OutOfDistributionError(HypernoError, ValueError):
    """An input left the training statistics of the network (``on_ood="raise"``)."""


class OutOfDistributionWarning(UserWarning):
    """An input left the training statistics of the network (issued once per provider)."""


_ACT_INPLACE = {  # in place on a buffer (gelu has no in-place form: written back)
    "relu": torch.relu_, "tanh": torch.tanh_,
    "silu": lambda a: torch.nn.functional.silu(a, inplace=True),
    "gelu": lambda a: a.copy_(torch.nn.functional.gelu(a)),
}

_ACT_NP = {
    "relu": lambda a: np.maximum(a, 0.0, out=a),
    "tanh": lambda a: np.tanh(a, out=a),
    "silu": lambda a: a * (0.5 + 0.5 * np.tanh(0.5 * a)),  # a sigmoid(a), no overflow
    "gelu": None,  # erf is not in numpy; the numpy backend refuses GELU models
}


_VERSION = operator.attrgetter("_version")


def _version_sum(tensors: tuple[torch.Tensor, ...]) -> int:
    """The sum of the tensors' version counters: every in-place change of one of them (an
    optimizer step, ``load_state_dict``, ``copy_``) raises it (the counters only grow)."""
    return sum(map(_VERSION, tensors))


@dataclass(slots=True, kw_only=True)
class _InferenceState:
    """What :class:`NetworkKernels` caches for one version of its model's tensors.

    ``lo, hi`` (4, N+1) and ``r_lo, r_hi``: the widened training ranges; ``lo_in, hi_in``,
    ``r_in``: those intersected with the box (the ranges of the per-call check); ``mask``
    (4, N+1): the check's scratch; ``run(c, r)``: the evaluation of the backend, the gains
    (2 (N+1),) float64, a new array per call; ``kind``: ``"gain"``, ``"scaled"`` (no coarse
    prior), ``"paper"``, ``"module"`` (the module's own ``gains``: a coarse prior, or a model
    in training mode) or ``"spec"`` (``backend="float64"``); ``parts``: the folded float32
    arrays of ``gain``/``scaled``; ``spec``: the float64 network, built on first use.
    """

    version: int
    training: bool
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    r_lo: float
    r_hi: float
    lo_in: NDArray[np.float64]
    hi_in: NDArray[np.float64]
    r_in: tuple[float, float]
    mask: NDArray[np.bool_]
    kind: str = "module"
    run: Callable[[NDArray[np.float64], float], NDArray[np.float64]] | None = None
    parts: dict | None = None
    spec: MLPSpec | ScaledMLPSpec | None = None


def _ood_ranges(model: KernelOperator, margin: float,
                box: tuple[NDArray[np.float64], float] | None) -> dict:
    """The out-of-distribution ranges of ``model`` (see the module doc), float64: the widened
    statistics ``lo, hi`` (4, N+1), ``r_lo, r_hi``, and their intersections with the box
    ``lo_in, hi_in``, ``r_in`` (the statistics' ranges where there is no box)."""
    st = model.statistics()
    rng_c = st["c_max"].max(axis=1) - st["c_min"].min(axis=1)  # (4,)
    lo = st["c_min"] - margin * rng_c[:, None]
    hi = st["c_max"] + margin * rng_c[:, None]
    _, _, r_min, r_max = st["r_stats"]
    r_lo = float(r_min - margin * (r_max - r_min))
    r_hi = float(r_max + margin * (r_max - r_min))
    lo_in, hi_in, r_in = lo.copy(), hi.copy(), (r_lo, r_hi)
    if box is not None:
        b = box[0][:, None]
        lo_in, hi_in = np.maximum(lo, -b), np.minimum(hi, b)
        r_in = (max(r_lo, -box[1]), min(r_hi, box[1]))
    return {"lo": lo, "hi": hi, "r_lo": r_lo, "r_hi": r_hi, "lo_in": lo_in, "hi_in": hi_in,
            "r_in": r_in, "mask": np.empty(lo.shape, dtype=bool)}


def _mlp_torch(layers: list[tuple[torch.Tensor, torch.Tensor]], act: str,
               readout: tuple[torch.Tensor, torch.Tensor], n_in: int
               ) -> tuple[NDArray[np.float32], Callable[[], NDArray[np.float32]]]:
    """The batch-1 torch evaluation of an MLP with a linear readout, on fixed buffers.

    ``layers`` are ``(W (out, in), b)`` and ``readout`` ``(M (width, n_out), m0)`` in float32
    (copied here, detached). Returns the input buffer ``x`` (n_in,) float32 and ``run()``,
    which evaluates ``act(... act(W1 x + b1) ...) M + m0`` from what ``x`` holds and returns
    its output buffer (n_out,) float32 (overwritten by the next call; a numpy view of the torch
    output, no copy). One ``addmv`` per layer into a preallocated vector, the activation in
    place: 2 torch operations per layer, no tensor created per call.
    """
    x = np.zeros(n_in, dtype=np.float32)
    xt = torch.from_numpy(x)  # shares memory with x
    f_act = _ACT_INPLACE[act]
    mats = [(W.detach().float().contiguous().clone(), b.detach().float().clone(),
             torch.empty(W.shape[0])) for W, b in layers]
    M, m0 = readout
    MT = M.detach().float().T.contiguous().clone()
    m0 = m0.detach().float().clone()
    y = torch.empty(MT.shape[0])
    y_np = y.numpy()

    def run() -> NDArray[np.float32]:
        h = xt
        for W, b, buf in mats:
            h = f_act(torch.addmv(b, W, h, out=buf))
        torch.addmv(m0, MT, h, out=y)
        return y_np

    return x, run


def _mlp_numpy(layers: list[tuple[torch.Tensor, torch.Tensor]], act: str,
               readout: tuple[torch.Tensor, torch.Tensor], n_in: int
               ) -> tuple[NDArray[np.float32], Callable[[], NDArray[np.float32]]]:
    """:func:`_mlp_torch` with numpy's matrix-vector products on the same float32 weights
    (copied here): the input buffer ``x`` (n_in,) float32 and ``run()``, which returns a new
    output array (n_out,) float32."""
    x = np.zeros(n_in, dtype=np.float32)
    act_np = _ACT_NP[act]
    w_np = [(W.detach().T.numpy().copy(), b.detach().numpy().copy()) for W, b in layers]
    M, m0 = readout
    M_np, m0_np = M.detach().numpy().copy(), m0.detach().numpy().copy()

    def run() -> NDArray[np.float32]:
        h = x
        for w, b in w_np:
            h = act_np(h @ w + b)
        return h @ M_np + m0_np

    return x, run


def _scaled_parts(model: ScaledGainNet) -> dict:
    r"""The cached evaluation of a ``scaled`` model without a coarse prior, float32 arrays.

    :func:`~hyperno.learn._export.scaled_folded`'s layers (folded in float64) in float32: a
    call is the input normalization, the MLP and one readout of the shape and the log-norm, as
    for the ``gain`` preset. With ``linear_prior`` the first layer has one more input, the
    normalized :math:`q = \log\|x\|^2` (its last column), and the call adds :math:`J x`
    (float64) to the residual.
    """
    f = scaled_folded(model)
    linear = None
    if "J" in f:  # the q input is the last column of W1: normalized with q_stats
        qm, qs, qmin = (float(v) for v in f["q_stats"])
        linear = (f["J"].numpy().copy(), qm, qs, qmin)
    return {"mean": f["mean"].float().numpy().copy(), "std": f["std"].float().numpy().copy(),
            "layers": [(W.float(), b.float()) for W, b in f["layers"]],
            "M": f["M"].float().contiguous(), "m0": f["m0"].float(), "linear": linear,
            "act": model.config.activation}


def _scaled_recombine(y: NDArray[np.float32], lin: NDArray[np.float64] | None, q: float
                      ) -> NDArray[np.float64]:
    r""":math:`e^{\ell} S / \|S\|` from the readout ``y`` = (shape (2 (N+1),), log-norm), in
    float64; with the linear prior (``lin`` = :math:`J x`, a new array, returned) times
    :math:`e^q` and added to ``lin``."""
    shape = y[:-1].astype(np.float64)
    scale = math.exp(y[-1]) / max(math.sqrt(np.dot(shape, shape)), 1e-30)
    if lin is None:
        shape *= scale
        return shape
    lin += shape * (scale * math.exp(q))
    return lin


def _scaled_runner(parts: dict, backend: str) -> Callable[[NDArray[np.float64], float],
                                                          NDArray[np.float64]]:
    """``run(c, r)``: the gains (2 (N+1),) float64 of a ``scaled`` model without a coarse prior
    (:func:`_scaled_parts`), in float32 with torch (``backend="torch"``) or numpy, the linear
    prior :math:`J x` and :math:`q` in float64. Fixed buffers, a new output array per call."""
    mean, std, linear = parts["mean"], parts["std"], parts["linear"]
    n = mean.size
    n_in = n + (linear is not None)
    mlp_of = _mlp_torch if backend == "torch" else _mlp_numpy  # the same float32 weights
    x, mlp = mlp_of(parts["layers"], parts["act"], (parts["M"], parts["m0"]), n_in)
    xv = x[:n]
    xr = np.zeros(n)  # (c, r) in float64, for J x and q
    J, qm, qs, qmin = linear if linear is not None else (None, 0.0, 1.0, 0.0)
    dot = np.dot

    def run(c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        lin, q = None, 0.0
        if J is not None:  # J x in float64, q = log ||x||^2 (of the float64 inputs)
            xr[:-1] = c.ravel()
            xr[-1] = r
            lin = dot(J, xr)
            q = math.log(max(dot(xr, xr), _Q_FLOOR))
            x[n] = (max(q, qmin) - qm) / qs
            xv[:] = xr  # float32, as the trained model rounds its inputs
        else:
            xv[:-1] = c.ravel()
            xv[-1] = r
        np.divide(np.subtract(xv, mean, out=xv), std, out=xv)
        return _scaled_recombine(mlp(), lin, q)

    return run


def _folded_readout(model: GainDeepONet | PaperDeepONet,
                    heads: list[tuple[torch.Tensor, torch.Tensor]]
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """The model's cached trunk on the last row (``readout(gains_only=True)``: (2, F, N+1),
    (2, N+1)) folded with the two linear heads ``(A (F, hidden), a (F,))`` into one readout
    ``M`` (hidden, 2 (N+1)) and ``m0`` (2 (N+1),), in float64 then float32."""
    W, w0 = model.readout(gains_only=True)
    blocks = [A.T.double() @ W[k].double() for k, (A, _) in enumerate(heads)]
    offsets = [a.double() @ W[k].double() + w0[k].double() for k, (_, a) in enumerate(heads)]
    return torch.cat(blocks, dim=1).float(), torch.cat(offsets).float()


def _gain_parts(model: GainDeepONet) -> dict:
    """The cached evaluation of a ``gain`` model: the float32 input statistics, the branch
    layers ``(W (out, in), b)`` (an input PCA folded into the first, in float64 then float32)
    and the readout ``M`` (width, 2 (N+1)), ``m0``: the POD trunk, the heads and the target
    statistics folded into one matrix."""
    head, p = model.head, model.config.n_basis
    M, m0 = _folded_readout(model, [(head.weight[k * p:(k + 1) * p], head.bias[k * p:(k + 1) * p])
                                    for k in range(2)])
    layers = [m for m in model.body if isinstance(m, torch.nn.Linear)]
    std = torch.cat([model.c_std.flatten(), model.r_stats[1:2]]).double()
    mean = torch.cat([model.c_mean.flatten(), model.r_stats[0:1]]).double()
    W1, b1 = layers[0].weight.double(), layers[0].bias.double()
    if model.config.input_modes is not None:  # the input PCA folds into layer 1
        W1 = (W1 / model.in_scale.double()) @ model.in_basis.double()
    # normalize in float32 as the trained model does, then the trained float32 layers (folding
    # 1/std into float32 weights costs digits where std is floored)
    out = [(W1.float(), b1.float())] + [(L.weight.float(), L.bias.float()) for L in layers[1:]]
    return {"mean": mean.float().numpy().copy(), "std": std.float().numpy().copy(),
            "layers": [(W.detach(), b.detach()) for W, b in out], "M": M.detach(),
            "m0": m0.detach(), "act": model.config.activation}


def _gain_runner(parts: dict, backend: str) -> Callable[[NDArray[np.float64], float],
                                                        NDArray[np.float64]]:
    """``run(c, r)``: the gains (2 (N+1),) float64 of a ``gain`` model (:func:`_gain_parts`), in
    float32 with torch or numpy (the same weights and the same explicit normalization)."""
    mean, std = parts["mean"], parts["std"]
    mlp_of = _mlp_torch if backend == "torch" else _mlp_numpy  # the same float32 weights
    x, mlp = mlp_of(parts["layers"], parts["act"], (parts["M"], parts["m0"]), mean.size)

    def run(c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        x[:-1] = c.ravel()
        x[-1] = r
        np.divide(np.subtract(x, mean, out=x), std, out=x)
        return mlp().astype(np.float64)

    return run


def _paper_runner(model: PaperDeepONet) -> Callable[[NDArray[np.float64], float],
                                                   NDArray[np.float64]]:
    """``run(c, r)`` of a ``paper`` model: the conv branch in torch, then the cached readout
    (the trunk on the last row, the two heads and the target statistics in one matrix)."""
    M, m0 = (t.detach() for t in _folded_readout(
        model, [(h.weight, h.bias) for h in (model.head_u, model.head_m)]))
    n1 = model.config.N + 1

    @torch.no_grad()
    def run(c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        ct = torch.as_tensor(c, dtype=torch.float32).unsqueeze(0)
        rt = torch.tensor([r], dtype=torch.float32)
        cn, rn = model.normalize_inputs(ct, rt)
        img = torch.cat([cn.unsqueeze(2).expand(-1, 4, n1, n1),
                         rn.reshape(-1, 1, 1, 1).expand(-1, 1, n1, n1)], dim=1)
        return torch.addmm(m0, model.fc(model.conv(img)), M)[0].double().numpy()

    return run


def _module_runner(model: KernelOperator) -> Callable[[NDArray[np.float64], float],
                                                     NDArray[np.float64]]:
    """``run(c, r)`` through the module's own ``gains`` (a ``scaled`` model with a coarse prior,
    or any model in training mode): nothing cached."""

    @torch.no_grad()
    def run(c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        ct = torch.as_tensor(c, dtype=torch.float32).unsqueeze(0)
        rt = torch.tensor([r], dtype=torch.float32)
        return model.gains(ct, rt)[0].flatten().double().numpy()

    return run


def _freeze(model: KernelOperator, backend: str, margin: float,
            box: tuple[NDArray[np.float64], float] | None, version: int) -> _InferenceState:
    """The provider's inference state for the model's tensors as they are now (``version``, their
    :func:`_version_sum`): the out-of-distribution ranges and the evaluation of the backend
    (in training mode the module's own ``gains``, nothing cached)."""
    state = _InferenceState(version=version, training=model.training,
                            **_ood_ranges(model, margin, box))
    if backend == "float64":
        state.kind = "spec"
    elif model.training:
        state.kind = "module"
    elif isinstance(model, GainDeepONet):
        state.kind = "gain"
    elif isinstance(model, ScaledGainNet) and model.prior is None:
        state.kind = "scaled"
    elif isinstance(model, PaperDeepONet):
        state.kind = "paper"
    with torch.no_grad():
        if state.kind == "gain":
            state.parts = _gain_parts(model)  # type: ignore[arg-type]
            state.run = _gain_runner(state.parts, backend)
        elif state.kind == "scaled":
            state.parts = _scaled_parts(model)  # type: ignore[arg-type]
            state.run = _scaled_runner(state.parts, backend)
        elif state.kind == "paper":
            state.run = _paper_runner(model)  # type: ignore[arg-type]
        elif state.kind == "module":
            state.run = _module_runner(model)
    return state


class NetworkKernels:
    """Gains :math:`K(1, \\xi_j)` from a trained network, for :func:`hyperno.simulate`.

    Parameters
    ----------
    model : KernelOperator
        A trained ``gain`` or ``paper`` model (see :func:`from_checkpoint` for a file).
    margin : float
        Widening of the training ranges, as a fraction of each channel's range, before an input
        counts as out of distribution.
    on_ood : {"warn", "count", "raise", "fallback"}
        Count and warn once (default), only count, raise :class:`OutOfDistributionError`, or
        return the exact gains for that call (``fallback``, counted in ``fallback_count``).
    box : (c_bounds, r_bound), optional
        The projection box of the training set (``c_bounds`` four bounds on
        :math:`|\\hat c_k|`, ``r_bound`` on :math:`|\\hat r|`): inputs outside it are out of
        distribution (a relative tolerance of 1e-9 allows for round-off on the bound).
    fallback : KernelProvider, optional
        The exact gains of ``on_ood="fallback"`` (anything with ``gains(c, r)``); default the
        compiled :class:`~hyperno.discretize.KernelSolver` of ``lam, mu`` on the model's grid,
        built on first use.
    lam, mu : float
        Transport speeds of the default fallback solver (the training set's; 1 by default,
        :meth:`from_checkpoint` takes the checkpoint's).
    backend : {"torch", "numpy", "float64"}
        Evaluate with torch, or with numpy on the same float32 weights (``gain`` preset, and
        ``scaled`` without a coarse prior; fewer per-call overheads at batch 1): both compute
        in float32, the trained arithmetic.
        ``"float64"`` (``gain`` preset, and ``scaled`` without a coarse prior): numpy in
        float64 on the same weights (:meth:`gain_network`), the arithmetic of the C export and
        of the compiled closed loop.
    name : str
        Label (for example the checkpoint path).

    Attributes
    ----------
    calls, ood_count, fallback_count : int
        Evaluations so far, how many of them had an out-of-distribution input, and how many of
        those returned the exact gains (``on_ood="fallback"``).

    Notes
    -----
    The evaluation is cached: the model's fixed linear parts folded into its layers, float32
    copies of the weights and preallocated buffers (at batch 1 a call costs mostly per-operation
    overhead). The cache is built on first use and rebuilt when it no longer matches the model:
    every call compares the model's training flag and the version counters of its parameters and
    buffers (raised by every in-place change: an optimizer step, ``load_state_dict``,
    ``set_statistics``) with the cache's. A model in training mode is evaluated through its own
    ``gains``, uncached. Changes that bypass the version counters (writes through ``.data``, a
    parameter replaced by a new tensor) need :meth:`refresh`.
    """

    def __init__(self, model: KernelOperator, *, margin: float = 0.1, on_ood: str = "warn",
                 backend: str = "torch", name: str = "network",
                 box: tuple[tuple[float, float, float, float], float] | None = None,
                 fallback: object | None = None, lam: float = 1.0, mu: float = 1.0) -> None:
        if not isinstance(model, KernelOperator):
            raise TypeError(f"model must be a KernelOperator; got {type(model).__name__}.")
        check_positive("margin", margin, allow_zero=True)
        check_choice("on_ood", on_ood, ON_OOD)
        check_choice("backend", backend, BACKENDS)
        cfg = model.config
        numpy_ok = (isinstance(model, GainDeepONet) or (
            isinstance(model, ScaledGainNet) and model.prior is None))
        if backend == "numpy" and not (numpy_ok and _ACT_NP[cfg.activation] is not None):
            act = getattr(cfg, "activation", "relu")
            raise ParameterError("backend = 'numpy' supports the 'gain' preset and the 'scaled' "
                                 "preset without a coarse prior, with relu, tanh or silu; this "
                                 f"model is {cfg.preset!r} ({act}).",
                                 name="backend", value=backend,
                                 allowed="'torch' for this model")
        self.model = model.cpu().eval()
        self.N = cfg.N
        self.name = name
        self.margin = float(margin)
        self.on_ood = on_ood
        self.backend = backend
        self.calls = 0
        self.ood_count = 0
        self.fallback_count = 0
        self._warned = False
        self.box = None
        if box is not None:
            from hyperno._validation import check_sequence

            try:
                c_b, r_b = box
            except (TypeError, ValueError):
                raise ParameterError(name="box", value=box,
                                     allowed="a pair (c_bounds (4 values), r_bound)") from None
            c_b = np.array(check_sequence("box c_bounds", c_b, 4, check_positive))
            self.box = (c_b * (1 + 1e-9), check_positive("box r_bound", r_b) * (1 + 1e-9))
        if fallback is not None and not callable(getattr(fallback, "gains", None)):
            raise TypeError(f"fallback must have a gains(c, r) method; got "
                            f"{type(fallback).__name__}.")
        self._fallback = fallback
        self._speeds = (check_positive("lam", lam), check_positive("mu", mu))
        self._n1 = self.N + 1
        self._shape = (4, self._n1)
        # the tensors whose in-place changes invalidate the cache
        self._tensors = tuple(self.model.parameters()) + tuple(self.model.buffers())
        self._state: _InferenceState | None = None
        self._live()  # built now: a model the backend cannot take fails here
        if backend == "float64" and self._network_spec() is None:
            raise ParameterError("backend = 'float64' supports the 'gain' preset and the "
                                 "'scaled' preset without a coarse prior; this model is "
                                 f"{cfg.preset!r}.", name="backend", value=backend,
                                 allowed="'torch' for this model")

    @classmethod
    def from_checkpoint(cls, path: str | Path, *, N: int | None = None, **kwargs: object
                        ) -> NetworkKernels:
        """The provider of checkpoint ``path`` (its grid must have ``N`` intervals if given)."""
        from ._train import load_checkpoint

        ck = load_checkpoint(path, N=N)
        kwargs.setdefault("lam", float(ck.grid["lam"]))
        kwargs.setdefault("mu", float(ck.grid["mu"]))
        return cls(ck.model, name=str(path), **kwargs)  # type: ignore[arg-type]

    # -- the cached evaluation ------------------------------------------------------------------
    def _live(self) -> _InferenceState:
        """The cached inference state, rebuilt first if the model changed since it was built
        (its training flag, or the version counter of one of its parameters or buffers)."""
        st = self._state
        if (st is None or self.model.training is not st.training
                or _version_sum(self._tensors) != st.version):
            st = self._rebuild()
        return st

    def refresh(self) -> None:
        """Rebuild the cached evaluation and the out-of-distribution ranges from the model as
        it is now. Calls do this by themselves after in-place changes of the model's tensors
        and after a mode switch (see the class notes); call it after changes the version
        counters do not see (writes through ``.data``, a parameter replaced)."""
        self._rebuild()

    def _rebuild(self) -> _InferenceState:
        self._tensors = tuple(self.model.parameters()) + tuple(self.model.buffers())
        st = _freeze(self.model, self.backend, self.margin, self.box,
                     _version_sum(self._tensors))
        if st.kind == "spec":
            st.run = self._spec_run
        self._state = st
        return st

    def _spec_run(self, c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        spec = self._network_spec()
        return spec.evaluate(np.concatenate([c.ravel(), [r]]))  # type: ignore[union-attr]

    # the cached parts under the names other modules read (the interval bounds of
    # verify.margin and the training-range check of `hyperno certify` read the gain preset's
    # float32 layers and the ranges)
    @property
    def _lo(self) -> NDArray[np.float64]:
        return self._live().lo

    @property
    def _hi(self) -> NDArray[np.float64]:
        return self._live().hi

    @property
    def _r_lo(self) -> float:
        return self._live().r_lo

    @property
    def _r_hi(self) -> float:
        return self._live().r_hi

    @property
    def _lo_in(self) -> NDArray[np.float64]:
        return self._live().lo_in

    @property
    def _hi_in(self) -> NDArray[np.float64]:
        return self._live().hi_in

    @property
    def _r_in(self) -> tuple[float, float]:
        return self._live().r_in

    def _gain_part(self, key: str) -> object:
        st = self._live()
        if st.kind != "gain" or st.parts is None:
            raise AttributeError(f"{self.name} is not a 'gain'-preset model: no {key}")
        return st.parts[key]

    @property
    def _act(self) -> str:
        """The hidden layers' activation of a ``gain`` model (AttributeError otherwise)."""
        return self._gain_part("act")  # type: ignore[return-value]

    @property
    def _mean32(self) -> NDArray[np.float32]:
        return self._gain_part("mean")  # type: ignore[return-value]

    @property
    def _std32(self) -> NDArray[np.float32]:
        return self._gain_part("std")  # type: ignore[return-value]

    @property
    def _layers_np(self) -> list[tuple[NDArray[np.float32], NDArray[np.float32]]]:
        """The float32 branch layers of a ``gain`` model as ``(W (in, out), b)`` arrays."""
        layers = self._gain_part("layers")
        return [(W.T.numpy().copy(), b.numpy().copy()) for W, b in layers]  # type: ignore

    @property
    def _readout_np(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        return (self._gain_part("M").numpy().copy(),  # type: ignore[attr-defined]
                self._gain_part("m0").numpy().copy())  # type: ignore[attr-defined]

    @property
    def _scaled(self) -> dict | None:
        """The folded float32 parts of a ``scaled`` model without a coarse prior (keys
        ``mean, std, layers, M, m0, linear, act``), else None."""
        st = self._live()
        return st.parts if st.kind == "scaled" else None

    def gain_network(self) -> MLPSpec | ScaledMLPSpec | None:
        """The network in float64 numpy, for the ``gain`` preset an
        :class:`~hyperno.symbolic.MLPSpec` (normalization, affine maps, activation), for the
        ``scaled`` preset without a coarse prior a :class:`~hyperno.symbolic.ScaledMLPSpec`
        (that MLP, the log-norm and shape, the linear prior); else None.

        ``simulate(..., backend="compiled")`` builds it into the generated adaptive step (the
        arithmetic of ``hyperno codegen --model``), reporting each evaluation there back through
        :meth:`record_calls`. None with ``on_ood="fallback"`` too (the loop then calls
        :meth:`gains` from Python), and for a ``scaled`` model with a coarse prior, which needs
        a kernel solve per call (logged at INFO)."""
        if self.on_ood == "fallback":  # exact gains for some inputs: not the network alone
            return None
        spec = self._network_spec()
        if spec is None and isinstance(self.model, ScaledGainNet):
            log.info("%s: a 'scaled' model with a coarse prior (coarse_N = %s) needs a kernel "
                     "solve per call and has no C form; the compiled loop calls it from Python.",
                     self.name, self.model.config.coarse_N)
        return spec

    def _network_spec(self) -> MLPSpec | ScaledMLPSpec | None:
        st = self._live()
        if st.spec is None and isinstance(self.model, GainDeepONet | ScaledGainNet):
            try:
                st.spec = network_spec_of(self.model)
            except ExportError:
                return None
        return st.spec

    def _evaluate(self, c: NDArray[np.float64], r: float,
                  state: _InferenceState | None = None) -> NDArray[np.float64]:
        """The gains (2 (N+1),) of ``c`` (4, N+1) float64 and ``r``, on the cached path of the
        backend (``state``: the live state, if the caller has it)."""
        return (state or self._live()).run(c, r)  # type: ignore[misc]

    def _evaluate_scaled(self, c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        """The ``scaled`` preset without a coarse prior: normalized inputs, the MLP (growth
        features folded into its first layer), then :math:`e^{\\ell} S / \\|S\\|` with the
        log-norm and the shape both linear in the last hidden layer (:func:`_scaled_runner`)."""
        st = self._live()
        if st.kind != "scaled":
            raise TypeError(f"{self.name} is not a 'scaled' model without a coarse prior.")
        return st.run(c, r)  # type: ignore[misc]

    # -- the KernelProvider protocol ------------------------------------------------------------
    def is_out_of_distribution(self, c: NDArray[np.float64], r: float) -> bool:
        """Whether ``(c, r)`` lies outside the widened training ranges or, if the provider has
        one, outside the ``box`` (see the module doc)."""
        return self._ood_one(np.asarray(c, dtype=np.float64), float(r))

    def _ood_mask(self, c: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.bool_]:
        """The out-of-distribution rule for a batch ``c`` (B, 4, N+1), ``r`` (B,): shape (B,).

        An input is inside when it lies in the widened training range *and* (with ``box``) in
        the box: in the intersection of the two, precomputed."""
        st = self._live()
        ood = ((c < st.lo_in) | (c > st.hi_in)).any(axis=(1, 2))
        return ood | ~((st.r_in[0] <= r) & (r <= st.r_in[1]))

    def _ood_one(self, c: NDArray[np.float64], r: float) -> bool:
        """:meth:`_ood_mask` of one input ``c`` (4, N+1), ``r`` (the per-call check)."""
        return self._ood_in(self._live(), c, r)

    @staticmethod
    def _ood_in(st: _InferenceState, c: NDArray[np.float64], r: float) -> bool:
        """The per-call check on the ranges of ``st``: two comparisons into a kept mask,
        counted (no temporary arrays)."""
        if not st.r_in[0] <= r <= st.r_in[1]:
            return True
        m = st.mask
        return bool(np.count_nonzero(np.less(c, st.lo_in, out=m))
                    or np.count_nonzero(np.greater(c, st.hi_in, out=m)))

    def _exact(self) -> object:
        if self._fallback is None:
            from hyperno.discretize import ExactKernels, KernelSolver

            self._fallback = ExactKernels(KernelSolver(*self._speeds, self.N))
        return self._fallback

    def gains(self, c: NDArray[np.float64], r: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Ku(1, xi_j), Km(1, xi_j))``, each (N+1,), from ``c`` (4, N+1) and ``r``."""
        c = np.asarray(c, dtype=np.float64)
        if c.shape != self._shape:
            raise ParameterError(f"c has shape {c.shape}; the network {self.name} was trained on "
                                 f"a grid of N = {self.N} intervals and takes shape "
                                 f"(4, {self.N + 1}).", name="c", value=c.shape,
                                 allowed=f"shape (4, {self.N + 1})")
        r = float(r)
        state = self._live()
        # the rule of is_out_of_distribution (called through it where a subclass or a test
        # replaced it; else on the state just checked)
        if type(self).is_out_of_distribution is _IS_OOD:
            ood = self._ood_in(state, c, r)
        else:
            ood = self.is_out_of_distribution(c, r)
        if not ood:
            self.calls += 1
        elif self.on_ood == "fallback":
            self.calls += 1
            self.ood_count += 1
            self.fallback_count += 1
            Ku, Km = self._exact().gains(c, r)  # type: ignore[attr-defined]
            return np.asarray(Ku, dtype=np.float64), np.asarray(Km, dtype=np.float64)
        else:  # count, warn once or raise
            self.record_calls(c[None], np.array([r]), stacklevel=3)
        out = self._evaluate(c, r, state)
        n1 = self._n1
        return out[:n1], out[n1:]

    def record_calls(self, c: NDArray[np.float64], r: NDArray[np.float64], *,
                     stacklevel: int = 2) -> None:
        """Count evaluations at inputs ``c`` (B, 4, N+1), ``r`` (B,) made elsewhere (the
        compiled loop), with the out-of-distribution rule of :meth:`gains`: count, warn once,
        or raise :class:`OutOfDistributionError` at the first such input (``"fallback"``
        counts only: those evaluations are made already)."""
        c = np.asarray(c, dtype=np.float64).reshape(-1, 4, self.N + 1)
        r = np.asarray(r, dtype=np.float64).reshape(-1)
        bad = np.flatnonzero(self._ood_mask(c, r))
        if not bad.size:
            self.calls += r.size
            return
        first = self.calls + int(bad[0]) + 1  # the call number of the first one
        if self.on_ood == "raise":  # the calls up to it
            self.calls, self.ood_count = first, self.ood_count + 1
        else:
            self.calls += r.size
            self.ood_count += bad.size
        msg = (f"input outside the training statistics of {self.name} (call {first}, "
               f"{self.ood_count} so far; margin {self.margin}): its gains are extrapolated.")
        if self.on_ood == "raise":
            raise OutOfDistributionError(msg)
        if self.on_ood == "warn" and not self._warned:
            self._warned = True
            warnings.warn(msg, OutOfDistributionWarning, stacklevel=stacklevel)

    def gains_batch(self, c: NDArray[np.float64], r: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Gains for a batch, ``c`` (B, 4, N+1), ``r`` (B,): two (B, N+1) arrays (no OOD count)."""
        with torch.no_grad():
            g = self.model.gains(torch.as_tensor(np.asarray(c), dtype=torch.float32),
                                 torch.as_tensor(np.asarray(r), dtype=torch.float32))
        g = g.double().numpy()
        return g[:, 0], g[:, 1]

    def __repr__(self) -> str:
        return (f"NetworkKernels({self.name!r}, N={self.N}, preset={self.model.config.preset!r}, "
                f"calls={self.calls}, ood_count={self.ood_count}, "
                f"fallback_count={self.fallback_count})")


_IS_OOD = NetworkKernels.is_out_of_distribution
