r"""A :class:`~hyperno.KernelProvider` backed by a trained kernel operator.

The loop's grid is fixed, so everything after the branch net is precomputed once: the trunk on
the output points :math:`\xi_j` (the last row :math:`x = 1` for the full-kernel ``paper``
preset), the two linear heads and the target statistics fold into one matrix :math:`M` and one
vector :math:`m_0`,

.. math::

    [\hat K^u(1, \xi_j), \hat K^m(1, \xi_j)] = h(\hat c, \hat r)\, M + m_0,

with :math:`h` the last hidden layer of the branch. For the ``gain`` preset one evaluation is
the input normalization, the branch MLP (an input PCA, if the model has one, folds into its
first layer) and one matrix product.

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
import warnings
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


def _scaled_fast_path(model: KernelOperator) -> tuple | None:
    r"""The cached evaluation of a ``scaled`` model without a coarse prior, or None.

    :func:`~hyperno.learn._export.scaled_folded`'s layers (folded in float64) in float32: a
    call is the input normalization, the MLP and one readout of the shape and the log-norm, as
    for the ``gain`` preset. With ``linear_prior`` the first layer has one more input, the
    normalized :math:`q = \log\|x\|^2` (its last column), and the call adds :math:`J x`
    (float64) to the residual.
    """
    if not isinstance(model, ScaledGainNet) or model.prior is not None:
        return None
    f = scaled_folded(model)
    mean = f["mean"].float().numpy().copy()
    std = f["std"].float().numpy().copy()
    linear = None
    if "J" in f:  # the q input is the last column of W1: normalized with q_stats
        qm, qs, qmin = (float(v) for v in f["q_stats"])
        linear = (f["J"].numpy().copy(), qm, qs, qmin)
    act = _ACT_INPLACE[model.config.activation]
    M = f["M"].float().contiguous()
    m0 = f["m0"].float()
    # the hidden layers and the output written into buffers kept with the weights
    layers_out = [(w.T.float().contiguous(), b.float().clone(), torch.empty(1, w.shape[0]))
                  for w, b in f["layers"]]
    return mean, std, layers_out, act, (M, m0, torch.empty(1, M.shape[1])), linear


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
        st = model.statistics()
        rng_c = st["c_max"].max(axis=1) - st["c_min"].min(axis=1)  # (4,)
        self._lo = st["c_min"] - margin * rng_c[:, None]
        self._hi = st["c_max"] + margin * rng_c[:, None]
        r_mean, r_std, r_min, r_max = st["r_stats"]
        self._r_lo = r_min - margin * (r_max - r_min)
        self._r_hi = r_max + margin * (r_max - r_min)
        # one range per input: inside both the widened statistics and the box
        self._lo_in, self._hi_in = self._lo.copy(), self._hi.copy()
        self._r_in = (self._r_lo, self._r_hi)
        if self.box is not None:
            b = self.box[0][:, None]
            self._lo_in, self._hi_in = np.maximum(self._lo, -b), np.minimum(self._hi, b)
            self._r_in = (max(self._r_lo, -self.box[1]), min(self._r_hi, self.box[1]))
        self._spec = None
        self._build(model)
        if backend == "float64":
            self._spec = self._network_spec()
            if self._spec is None:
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
    @torch.no_grad()
    def _build(self, model: KernelOperator) -> None:
        self._n1 = self.N + 1
        self._scaled = _scaled_fast_path(model)
        self._generic = not isinstance(model, GainDeepONet | PaperDeepONet)
        if self._generic:  # no linear readout to cache (the 'scaled' preset): model.gains,
            if self._scaled is not None:  # or, without a coarse prior, the folded layers
                n_x = 4 * self._n1 + 1 + (self._scaled[-1] is not None)
                self._x = np.zeros(n_x, dtype=np.float32)  # (+ q with the linear prior)
                self._xt = torch.from_numpy(self._x).unsqueeze(0)
                _, _, layers, _, (M, m0, _), _ = self._scaled
                self._scaled_np = ([(w.numpy(), b.numpy()) for w, b, _ in layers], M.numpy(),
                                   m0.numpy())
            return
        W, w0 = model.readout(gains_only=True)  # (2, F, N+1), (2, N+1): the cached trunk
        n1 = self.N + 1
        if isinstance(model, GainDeepONet):
            head, p = model.head, model.config.n_basis
        else:
            head, p = None, W.shape[1]
        heads = [model.head_u, model.head_m] if isinstance(model, PaperDeepONet) else None
        blocks, offsets = [], []
        for k in range(2):
            if head is not None:
                A, a = head.weight[k * p:(k + 1) * p], head.bias[k * p:(k + 1) * p]
            else:
                A, a = heads[k].weight, heads[k].bias  # type: ignore[index]
            blocks.append(A.T.double() @ W[k].double())  # (hidden, N+1)
            offsets.append(a.double() @ W[k].double() + w0[k].double())
        M = torch.cat(blocks, dim=1)  # (hidden, 2 (N+1))
        m0 = torch.cat(offsets)
        self._readout = (M.float(), m0.float())
        self._n1 = n1
        if isinstance(model, GainDeepONet):
            layers = [m for m in model.body if isinstance(m, torch.nn.Linear)]
            std = torch.cat([model.c_std.flatten(), model.r_stats[1:2]]).double()
            mean = torch.cat([model.c_mean.flatten(), model.r_stats[0:1]]).double()
            W1, b1 = layers[0].weight.double(), layers[0].bias.double()
            if model.config.input_modes is not None:  # the input PCA folds into layer 1
                W1 = (W1 / model.in_scale.double()) @ model.in_basis.double()
            first = (W1, b1)
            self._act = model.config.activation
            self._readout_np = (M.float().numpy().copy(), m0.float().numpy().copy())
            # torch: normalize in float32 as the trained model does, into the input buffer, then
            # the trained float32 layers (folding 1/std into float32 weights costs digits where
            # std is floored)
            self._mean32 = mean.float().numpy().copy()
            self._std32 = std.float().numpy().copy()
            self._layers = [(first[0].T.float().contiguous(), first[1].float())]
            self._layers += [(L.weight.T.float().contiguous(), L.bias.float())
                             for L in layers[1:]]
            # numpy: the same float32 weights and the same explicit normalization (float64
            # doubles the bytes that stream through the cache per call for no digits the
            # training gave; folding 1/std into float32 weights would lose digits)
            self._layers_np = [(w.numpy().copy(), b.numpy().copy()) for w, b in self._layers]
            self._act_t = {"relu": torch.relu, "tanh": torch.tanh,
                           "silu": torch.nn.functional.silu,
                           "gelu": torch.nn.functional.gelu}[self._act]
            self._x = np.zeros(4 * n1 + 1, dtype=np.float32)
            self._xt = torch.from_numpy(self._x).unsqueeze(0)  # shares memory with _x
            self._x_np = np.zeros(4 * n1 + 1, dtype=np.float32)

    def _branch_torch(self, c: NDArray[np.float64], r: float) -> torch.Tensor:
        if isinstance(self.model, GainDeepONet):
            x = self._x
            x[:-1] = c.ravel()
            x[-1] = r
            np.divide(np.subtract(x, self._mean32, out=x), self._std32, out=x)
            h = self._xt
            act = self._act_t
            for w, b in self._layers:
                h = act(torch.addmm(b, h, w))
            return h
        m = self.model
        ct = torch.as_tensor(c, dtype=torch.float32).unsqueeze(0)
        rt = torch.tensor([r], dtype=torch.float32)
        cn, rn = m.normalize_inputs(ct, rt)
        n1 = self._n1
        img = torch.cat([cn.unsqueeze(2).expand(-1, 4, n1, n1),
                         rn.reshape(-1, 1, 1, 1).expand(-1, 1, n1, n1)], dim=1)
        return m.fc(m.conv(img))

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
        if self._spec is None and isinstance(self.model, GainDeepONet | ScaledGainNet):
            try:
                self._spec = network_spec_of(self.model)
            except ExportError:
                return None
        return self._spec

    @torch.no_grad()
    def _evaluate(self, c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        if self.backend == "float64":
            x = np.concatenate([c.ravel(), [r]])
            return self._spec.evaluate(x)  # type: ignore[union-attr]
        if self.backend == "numpy" and self._scaled is not None:
            return self._evaluate_scaled(c, r)
        if self.backend == "numpy":
            h = self._x_np
            h[:-1] = c.ravel()
            h[-1] = r
            np.divide(np.subtract(h, self._mean32, out=h), self._std32, out=h)
            act = _ACT_NP[self._act]
            for w, b in self._layers_np:
                h = act(h @ w + b)
            M, m0 = self._readout_np
            return (h @ M + m0).astype(np.float64)
        if self._scaled is not None:
            return self._evaluate_scaled(c, r)
        if self._generic:
            ct = torch.as_tensor(c, dtype=torch.float32).unsqueeze(0)
            rt = torch.tensor([r], dtype=torch.float32)
            return self.model.gains(ct, rt)[0].flatten().double().numpy()
        M, m0 = self._readout
        return torch.addmm(m0, self._branch_torch(c, r), M)[0].double().numpy()

    def _evaluate_scaled(self, c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        """The ``scaled`` preset without a prior: normalized inputs, the MLP (growth features
        folded into its first layer), then :math:`e^{\\ell} S / \\|S\\|` with the log-norm
        and the shape both linear in the last hidden layer."""
        mean, std, layers, act, (M, m0, out), linear = self._scaled
        x = self._x
        n = mean.size
        x[:n - 1] = c.ravel()
        x[n - 1] = r
        if linear is not None:  # J x in float64, q = log ||x||^2 (of the float64 inputs)
            J, qm, qs, qmin = linear
            xr = np.append(c.ravel(), r)
            lin = J @ xr
            q = math.log(max(float(xr @ xr), _Q_FLOOR))
            x[n] = (max(q, qmin) - qm) / qs
        xv = x[:n]
        np.divide(np.subtract(xv, mean, out=xv), std, out=xv)
        if self.backend == "numpy":  # the same float32 weights, numpy's matrix-vector products
            act_np = _ACT_NP[self.model.config.activation]
            h_np = x
            for w, b in self._scaled_np[0]:
                h_np = act_np(h_np @ w + b)
            y = h_np @ self._scaled_np[1] + self._scaled_np[2]
        else:
            h = self._xt
            for w, b, buf in layers:
                h = act(torch.addmm(b, h, w, out=buf))
            y = torch.addmm(m0, h, M, out=out)[0].numpy()  # (shape, log-norm), float32
        shape = y[:-1].astype(np.float64)
        scale = math.exp(float(y[-1])) / max(math.sqrt(float(shape @ shape)), 1e-30)
        if linear is None:
            return shape * scale
        return lin + shape * (scale * math.exp(q))

    # -- the KernelProvider protocol ------------------------------------------------------------
    def is_out_of_distribution(self, c: NDArray[np.float64], r: float) -> bool:
        """Whether ``(c, r)`` lies outside the widened training ranges or, if the provider has
        one, outside the ``box`` (see the module doc)."""
        return self._ood_one(np.asarray(c, dtype=np.float64), float(r))

    def _ood_mask(self, c: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.bool_]:
        """The out-of-distribution rule for a batch ``c`` (B, 4, N+1), ``r`` (B,): shape (B,).

        An input is inside when it lies in the widened training range *and* (with ``box``) in
        the box: in the intersection of the two, precomputed."""
        ood = ((c < self._lo_in) | (c > self._hi_in)).any(axis=(1, 2))
        return ood | ~((self._r_in[0] <= r) & (r <= self._r_in[1]))

    def _ood_one(self, c: NDArray[np.float64], r: float) -> bool:
        """:meth:`_ood_mask` of one input ``c`` (4, N+1), ``r`` (the per-call check)."""
        return (not self._r_in[0] <= r <= self._r_in[1]) or bool(
            (c < self._lo_in).any() or (c > self._hi_in).any())

    def _exact(self) -> object:
        if self._fallback is None:
            from hyperno.discretize import ExactKernels, KernelSolver

            self._fallback = ExactKernels(KernelSolver(*self._speeds, self.N))
        return self._fallback

    def gains(self, c: NDArray[np.float64], r: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Ku(1, xi_j), Km(1, xi_j))``, each (N+1,), from ``c`` (4, N+1) and ``r``."""
        c = np.asarray(c, dtype=np.float64)
        if c.shape != (4, self.N + 1):
            raise ParameterError(f"c has shape {c.shape}; the network {self.name} was trained on "
                                 f"a grid of N = {self.N} intervals and takes shape "
                                 f"(4, {self.N + 1}).", name="c", value=c.shape,
                                 allowed=f"shape (4, {self.N + 1})")
        r = float(r)
        if not self.is_out_of_distribution(c, r):
            self.calls += 1
        elif self.on_ood == "fallback":
            self.calls += 1
            self.ood_count += 1
            self.fallback_count += 1
            Ku, Km = self._exact().gains(c, r)  # type: ignore[attr-defined]
            return np.asarray(Ku, dtype=np.float64), np.asarray(Km, dtype=np.float64)
        else:  # count, warn once or raise
            self.record_calls(c[None], np.array([r]), stacklevel=3)
        if self._scaled is not None and self.backend != "float64":
            out = self._evaluate_scaled(c, r)  # no autograd state: no grad-mode switch needed
        else:
            out = self._evaluate(c, r)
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
