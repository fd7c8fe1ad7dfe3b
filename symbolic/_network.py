r"""A multilayer perceptron as a CasADi expression, shared by the C export of the gain network
(:mod:`hyperno.learn._export`) and the compiled closed loop (:mod:`hyperno.discretize.compiled`).

An :class:`MLPSpec` is the network in plain numpy (float64): the input normalization
:math:`(x - \text{mean}) / \text{std}`, then affine maps :math:`y = A h + b`, each followed by
the activation or not. It carries no torch, so ``discretize/`` can build the network into its
generated step from a provider that offers one (``provider.gain_network()``), without
importing ``learn``.

How the products are written decides the speed of the generated C. CasADi turns ``mtimes`` of a
dense matrix into a generic sparse product (a strided reduction that gcc does not vectorize), and
``SX`` unrolls every multiply-add into a scalar statement (megabytes of C). With the weights as
constants every affine map is written column by column, :math:`y = b + \sum_j A_{:, j} h_j`: each
term is one elementwise vector operation, which CasADi emits as a plain loop over a constant
array and gcc vectorizes. With the weights as an input (``weights="input"``, one library for
every network of the same shape) the columns are slices of that input.

A :class:`ScaledMLPSpec` is the ``scaled`` preset without a coarse prior (its gains the
exponential of a predicted log-norm times a normalized predicted shape, plus, with the linear
prior, :math:`J x`): an :class:`MLPSpec` and a few elementwise operations (``log``, ``exp``,
``sqrt``, ``fmax``), written by :func:`scaled_expression` into the same Function signature.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_choice

ACTIVATIONS: tuple[str, ...] = ("relu", "tanh", "silu", "gelu")
WEIGHTS: tuple[str, ...] = ("constant", "input")


@dataclass(frozen=True, eq=False)
class MLPSpec:
    """A feed-forward network in float64 numpy.

    Parameters
    ----------
    mean, std : ndarray, shape (n_in,)
        Input normalization ``(x - mean) / std``.
    maps : tuple of (ndarray (n_out_k, n_in_k), ndarray (n_out_k,))
        The affine maps ``h <- A h + b`` in evaluation order.
    act : tuple of bool
        Whether the activation follows each map.
    activation : {"relu", "tanh", "silu", "gelu"}
    """

    mean: NDArray[np.float64]
    std: NDArray[np.float64]
    maps: tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...]
    act: tuple[bool, ...]
    activation: str

    def __post_init__(self) -> None:
        check_choice("activation", self.activation, ACTIVATIONS)
        n = self.mean.shape[0]
        if self.std.shape != (n,) or len(self.maps) != len(self.act) or not self.maps:
            raise ParameterError("mean and std must have one shape (n_in,) and maps and act one "
                                 f"length >= 1; got {self.mean.shape}, {self.std.shape}, "
                                 f"{len(self.maps)}, {len(self.act)}.", name="maps",
                                 value=len(self.maps), allowed="len(act) maps, >= 1")
        for A, b in self.maps:
            if A.ndim != 2 or A.shape[1] != n or b.shape != (A.shape[0],):
                raise ParameterError(f"map of shape {A.shape} (bias {b.shape}) does not take "
                                     f"{n} inputs.", name="maps", value=A.shape,
                                     allowed=f"(m, {n}) with bias (m,)")
            n = A.shape[0]

    @property
    def n_in(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_out(self) -> int:
        return int(self.maps[-1][0].shape[0])

    @property
    def n_weights(self) -> int:
        """Length of :meth:`weight_vector`."""
        return sum(A.size + b.size for A, b in self.maps) + 2 * self.n_in

    def weight_vector(self) -> NDArray[np.float64]:
        """``mean, 1/std`` and each map's ``A`` (column-major) and ``b``, flat: the ``W``
        input of :func:`mlp_expression` with ``weights="input"``."""
        parts = [self.mean, 1.0 / self.std]
        for A, b in self.maps:
            parts += [A.ravel(order="F"), b]
        return np.concatenate(parts)

    def shape_key(self) -> tuple:
        """What a library with the weights as an input depends on."""
        return (self.n_in, tuple(A.shape for A, _ in self.maps), self.act, self.activation)

    def key(self) -> str:
        """SHA-256 (hex) of the architecture and every weight."""
        return _spec_key(self)

    def evaluate(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The network on ``x`` (n_in,) or (B, n_in), in float64 numpy: the reference of the
        generated C."""
        h = (np.asarray(x, dtype=np.float64) - self.mean) / self.std
        for (A, b), a in zip(self.maps, self.act, strict=True):
            h = h @ A.T + b
            if a:
                h = _activate_np(h, self.activation)
        return h


def _spec_key(spec: MLPSpec | ScaledMLPSpec) -> str:
    """SHA-256 (hex) of ``spec.shape_key()`` and ``spec.weight_vector()``."""
    h = hashlib.sha256(repr(spec.shape_key()).encode())
    h.update(np.ascontiguousarray(spec.weight_vector()).tobytes())
    return h.hexdigest()


def _activate_np(h: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    if name == "relu":
        return np.maximum(h, 0.0)
    if name == "tanh":
        return np.tanh(h)
    if name == "silu":
        with np.errstate(over="ignore"):  # exp(-h) = inf for h << 0: h / inf = -0, the limit
            return h / (1.0 + np.exp(-h))
    erf = np.vectorize(math.erf, otypes=[float])
    return 0.5 * h * (1.0 + erf(h / math.sqrt(2.0)))


def activate(h: ca.MX, name: str) -> ca.MX:
    """The activation ``name`` on a CasADi expression (as torch's, GELU the exact erf form)."""
    check_choice("activation", name, ACTIVATIONS)
    if name == "relu":
        return ca.fmax(h, 0.0)
    if name == "tanh":
        return ca.tanh(h)
    if name == "silu":  # x sigmoid(x), as torch.nn.SiLU
        return h / (1.0 + ca.exp(-h))
    return 0.5 * h * (1.0 + ca.erf(h / math.sqrt(2.0)))


def affine(h: ca.MX, A: NDArray[np.float64] | list[ca.MX], b: NDArray[np.float64] | ca.MX
           ) -> ca.MX:
    """``A @ h + b`` as a sum of columns ``A[:, j] * h[j]`` (vectorizable loops in the C);
    ``A`` a constant matrix or a list of its columns as expressions."""
    parts = ca.vertsplit(h)
    acc = ca.MX(ca.DM(b)) if isinstance(b, np.ndarray) else b
    for j, hj in enumerate(parts):
        col = ca.DM(A[:, j]) if isinstance(A, np.ndarray) else A[j]
        acc = acc + col * hj
    return acc


def mlp_expression(x: ca.MX, spec: MLPSpec, W: ca.MX | None = None) -> ca.MX:
    """The network on the expression ``x`` (n_in,): weights as constants, or, given ``W``
    (:attr:`MLPSpec.n_weights`,), read from it (:meth:`MLPSpec.weight_vector`'s layout)."""
    if W is None:
        h = (x - ca.DM(spec.mean)) / ca.DM(spec.std)
        for (A, b), a in zip(spec.maps, spec.act, strict=True):
            h = affine(h, A, b)
            if a:
                h = activate(h, spec.activation)
        return h
    n = spec.n_in
    h = (x - W[:n]) * W[n:2 * n]
    o = 2 * n
    for (A, _), a in zip(spec.maps, spec.act, strict=True):
        rows, cols = A.shape
        columns = [W[o + j * rows:o + (j + 1) * rows] for j in range(cols)]
        o += A.size
        h = affine(h, columns, W[o:o + rows])
        o += rows
        if a:
            h = activate(h, spec.activation)
    return h


@dataclass(frozen=True, eq=False)
class ScaledMLPSpec:
    r"""The ``scaled`` preset without a coarse prior in float64 numpy: an :class:`MLPSpec` whose
    outputs are a shape and a log-norm, and, optionally, the linear prior.

    With ``x = (c_1..c_4, r)`` the gain input vector (``n_in`` entries) the gains are

    .. math::

        K = J x + e^{y_\ell + q}\, rac{y_S}{\max(\|y_S\|_2, 10^{-30})}, \qquad
        q = \log\max(x \cdot x, q_	ext{floor}),

    with ``(y_S, y_l) = mlp(x, max(q, q_min))`` (its last input the clipped ``q``, normalized
    by the MLP's own ``mean``/``std``); without ``J`` (no linear prior) the MLP takes ``x``
    alone and ``q`` is 0: :math:`K = e^{y_\ell} y_S / \max(\|y_S\|, 10^{-30})`.

    Parameters
    ----------
    mlp : MLPSpec
        The network: ``n_in (+1)`` inputs, ``2 (N+1) + 1`` outputs (the shape of ``Ku, Km``,
        then the log-norm).
    J : ndarray, shape (n_out, n_in), optional
        The linear prior (gains per unit input, the Jacobian at zero estimates).
    q_min : float
        Lower clip of the ``q`` input feature (with ``J``).
    q_floor : float
        Floor of ``x . x`` under the log (zero estimates).
    """

    mlp: MLPSpec
    J: NDArray[np.float64] | None = None
    q_min: float = -math.inf
    q_floor: float = 1e-30

    def __post_init__(self) -> None:
        n_x = self.mlp.n_in - (self.J is not None)
        if self.mlp.n_out < 2 or (self.mlp.n_out - 1) % 2:
            raise ParameterError(name="mlp", value=self.mlp.n_out,
                                 allowed="2 (N+1) + 1 outputs (the shape, then the log-norm)")
        if self.J is not None and self.J.shape != (self.mlp.n_out - 1, n_x):
            raise ParameterError(f"J has shape {self.J.shape}; the network takes {n_x} gain "
                                 f"inputs (and q) to {self.mlp.n_out - 1} gains.", name="J",
                                 value=self.J.shape, allowed=(self.mlp.n_out - 1, n_x))
        if not self.q_floor > 0:
            raise ParameterError(name="q_floor", value=self.q_floor, allowed="> 0")

    @property
    def n_in(self) -> int:
        """Gain inputs ``(c_1..c_4, r)`` (without the ``q`` feature)."""
        return self.mlp.n_in - (self.J is not None)

    @property
    def n_out(self) -> int:
        return self.mlp.n_out - 1

    @property
    def n_weights(self) -> int:
        """Length of :meth:`weight_vector`."""
        return self.mlp.n_weights + (0 if self.J is None else self.J.size + 1)

    def weight_vector(self) -> NDArray[np.float64]:
        """The MLP's :meth:`MLPSpec.weight_vector`, then (with ``J``) ``J`` column-major and
        ``q_min``."""
        if self.J is None:
            return self.mlp.weight_vector()
        return np.concatenate([self.mlp.weight_vector(), self.J.ravel(order="F"),
                               [self.q_min]])

    def shape_key(self) -> tuple:
        """What a library with the weights as an input depends on."""
        return ("scaled", self.mlp.shape_key(), self.J is not None, self.q_floor)

    def key(self) -> str:
        """SHA-256 (hex) of the architecture and every weight."""
        return _spec_key(self)

    def evaluate(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The gains on ``x`` (n_in,) or (B, n_in), in float64 numpy: the reference of the
        generated C."""
        x = np.asarray(x, dtype=np.float64)
        xb = np.atleast_2d(x)
        q = np.zeros(len(xb))
        z = xb
        if self.J is not None:
            q = np.log(np.maximum(np.einsum("bi,bi->b", xb, xb), self.q_floor))
            z = np.concatenate([xb, np.maximum(q, self.q_min)[:, None]], axis=1)
        y = self.mlp.evaluate(z)
        shape = y[:, :-1]
        norm = np.maximum(np.sqrt(np.einsum("bi,bi->b", shape, shape)), 1e-30)
        out = shape * (np.exp(y[:, -1] + q) / norm)[:, None]
        if self.J is not None:
            out = out + xb @ self.J.T
        return out[0] if x.ndim == 1 else out


def scaled_expression(x: ca.MX, spec: ScaledMLPSpec, W: ca.MX | None = None) -> ca.MX:
    """The gains of :class:`ScaledMLPSpec` on the expression ``x`` (n_in,): weights as
    constants, or read from ``W`` (:meth:`ScaledMLPSpec.weight_vector`'s layout)."""
    m = spec.mlp
    W_mlp = None if W is None else W[:m.n_weights]
    if spec.J is None:
        y = mlp_expression(x, m, W_mlp)
        q = 0.0
    else:
        q = ca.log(ca.fmax(ca.dot(x, x), spec.q_floor))
        q_min = spec.q_min if W is None else W[spec.n_weights - 1]
        y = mlp_expression(ca.vertcat(x, ca.fmax(q, q_min)), m, W_mlp)
    n_out = spec.n_out
    shape = y[:n_out]
    scale = ca.exp(y[n_out] + q) / ca.fmax(ca.sqrt(ca.dot(shape, shape)), 1e-30)
    out = shape * scale
    if spec.J is not None:
        if W is None:
            lin = affine(x, spec.J, np.zeros(n_out))
        else:
            o = m.n_weights
            cols = [W[o + j * n_out:o + (j + 1) * n_out] for j in range(spec.n_in)]
            lin = affine(x, cols, ca.MX.zeros(n_out))
        out = out + lin
    return out


def mlp_gain_function(spec: MLPSpec | ScaledMLPSpec, n1: int, *,
                      name: str = "hyperno_net_gain", weights: str = "constant"
                      ) -> ca.Function:
    """The gain network ``(c1..c4, r[, W]) -> (Ku, Km)`` (each ``c`` and gain ``n1`` samples),
    the signature of the exact solver's gain Function (plus ``W`` for ``weights="input"``);
    ``spec`` a plain :class:`MLPSpec` or the ``scaled`` preset's :class:`ScaledMLPSpec`."""
    check_choice("weights", weights, WEIGHTS)
    if spec.n_in != 4 * n1 + 1 or spec.n_out != 2 * n1:
        raise ParameterError(f"the network maps {spec.n_in} inputs to {spec.n_out}; gains on "
                             f"{n1} nodes need {4 * n1 + 1} -> {2 * n1}.", name="spec",
                             value=(spec.n_in, spec.n_out), allowed=(4 * n1 + 1, 2 * n1))
    ins = [ca.MX.sym(s, n1) for s in ("c1", "c2", "c3", "c4")] + [ca.MX.sym("r")]
    names = ["c1", "c2", "c3", "c4", "r"]
    W = None
    if weights == "input":
        W = ca.MX.sym("W", spec.n_weights)
        ins.append(W)
        names.append("W")
    expr = scaled_expression if isinstance(spec, ScaledMLPSpec) else mlp_expression
    h = expr(ca.vertcat(*ins[:5]), spec, W)  # type: ignore[arg-type]
    return ca.Function(name, ins, [h[:n1], h[n1:]], names, ["Ku", "Km"])
