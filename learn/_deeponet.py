r"""DeepONet models of the kernel operator :math:`(\hat c_1..\hat c_4, \hat r) \mapsto K`.

Two presets, one interface. Every model maps physical inputs ``c`` (B, 4, N+1) and ``r`` (B,) to
physical outputs (B, 2, P) (``[:, 0]`` is :math:`K^u`, ``[:, 1]`` is :math:`K^m`) as

.. math::

    \hat K_k(y_q) = \bar K_k(y_q) + s_k(y_q) \Big( \sum_{p} b_{k p}(\hat c, \hat r)\,
    \tau_{k p}(y_q) + \beta_k \Big),

a branch net :math:`b` (``features``) times a trunk :math:`\tau` on the fixed output points
(``readout``), with the normalization statistics :math:`\bar K, s` of the training targets folded
into the readout. Inputs are normalized by their training mean and spread. All statistics are
buffers of the module, so they travel in its ``state_dict`` (and so in every checkpoint).

``paper``
    The seed's network (paper Fig. ``structure``): the branch takes the five-channel 2-D input
    (channel ``k < 4`` at pixel ``(i, j)`` is :math:`\hat c_{k+1}(\xi_j)`, broadcast along ``x``;
    channel 4 is :math:`\hat r`), two conv layers (kernel 5, stride 2, ReLU), fully connected 512
    (ReLU), then **split heads**: one linear 256 head for :math:`K^u` and one for :math:`K^m` (one
    network, not two). The trunk is fully connected on :math:`(x_i, \xi_j)`, widths (256, 128, 256)
    with ReLU (the paper's first trunk width "884" is a typo, ERRATA item 7), shared by the two
    kernels. Outputs are the full triangle, ``P = (N+1)(N+2)/2`` points :math:`j \le i` in row-major
    order; the gains :math:`K(1, \xi)` are its last ``N+1`` points (the last row).

``gain``
    Of our design, using what the paper ignores: the inputs are functions of one variable and the
    control law needs only :math:`K(1, \xi)`. The branch is an MLP on the normalized ``4 (N+1)``
    samples and :math:`\hat r`; the trunk is fixed on the grid :math:`\xi_j`: a POD basis of the
    training gains (``trunk="pod"``, the ``n_basis`` leading right singular vectors of the
    normalized targets, one basis per kernel) or a small MLP on :math:`\xi` (``trunk="mlp"``).
    Outputs are ``P = N+1`` values per kernel. In the loop the readout is one cached matrix, so
    a step is the branch MLP plus a matrix product.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from hyperno._validation import ParameterError, check_choice, check_int

from ._data import MODEL_PRESETS, KernelData

ACTIVATIONS: tuple[str, ...] = ("relu", "tanh", "gelu", "silu")
TRUNKS: tuple[str, ...] = ("pod", "mlp")
PRESETS: tuple[str, ...] = MODEL_PRESETS


class ModelConfigError(ParameterError):
    """A model configuration has a bad value; the message names the field and the allowed range."""


def check_std_floor(value: float) -> None:
    """Raise :class:`ModelConfigError` unless the configs' ``std_floor`` is in ``(0, 1]``."""
    if not (math.isfinite(value) and 0 < value <= 1):
        raise ModelConfigError(name="std_floor", value=value, allowed="in (0, 1]")


@dataclass(frozen=True, kw_only=True)
class GainNetConfig:
    """The ``gain`` preset: MLP branch on the sampled estimates, fixed trunk on the grid."""

    preset: ClassVar[str] = "gain"
    N: int
    """Grid intervals; inputs are ``(4, N+1)`` samples, outputs ``K(1, xi_j)``, ``j = 0..N``."""
    width: int = 128
    """Hidden width of the branch MLP."""
    depth: int = 3
    """Hidden layers of the branch MLP."""
    activation: str = "silu"
    """Nonlinearity of the hidden layers, one of ``ACTIVATIONS``."""
    trunk: str = "pod"
    """``"pod"``: a fixed basis from the training targets; ``"mlp"``: a learned MLP on ``xi``."""
    n_basis: int | None = None
    """Trunk functions per kernel (at most ``N + 1`` for ``"pod"``); default ``min(32, N + 1)``."""
    trunk_width: int = 64
    """Hidden width of the ``"mlp"`` trunk (2 hidden layers)."""
    input_modes: int | None = None
    """If set, the normalized inputs are projected on their leading ``input_modes`` principal
    directions (of the training inputs) and whitened before the MLP; in the loop this folds into
    the first layer, so it costs nothing there."""
    std_floor: float = 0.05
    """Input spreads are floored at this fraction of the channel's RMS spread (and at 1e-3 of the
    channel's RMS value), so that grid points where the training inputs do not vary
    (``c1(1) = 1`` for the paper family) are not divided by a near-zero spread."""

    def __post_init__(self) -> None:
        check_int("N", self.N, low=2, error=ModelConfigError)
        if self.n_basis is None:
            object.__setattr__(self, "n_basis", min(32, self.N + 1))
        check_int("width", self.width, low=1, error=ModelConfigError)
        check_int("depth", self.depth, low=1, error=ModelConfigError)
        check_int("n_basis", self.n_basis, low=1, error=ModelConfigError)
        check_int("trunk_width", self.trunk_width, low=1, error=ModelConfigError)
        if self.input_modes is not None:
            check_int("input_modes", self.input_modes, low=1, error=ModelConfigError)
            if self.input_modes > 4 * (self.N + 1) + 1:
                raise ModelConfigError(f"input_modes = {self.input_modes} is out of range; it "
                                       f"must be <= 4 (N + 1) + 1 = {4 * (self.N + 1) + 1}.")
        check_choice("activation", self.activation, ACTIVATIONS, error=ModelConfigError)
        check_choice("trunk", self.trunk, TRUNKS, error=ModelConfigError)
        if self.trunk == "pod" and self.n_basis > self.N + 1:
            raise ModelConfigError(f"n_basis = {self.n_basis} is out of range for trunk='pod'; it "
                                   f"must be <= N + 1 = {self.N + 1}.")
        check_std_floor(self.std_floor)


@dataclass(frozen=True, kw_only=True)
class PaperNetConfig:
    """The ``paper`` preset: the seed's conv branch on the 2-D grid and trunk on ``(x, xi)``."""

    preset: ClassVar[str] = "paper"
    N: int
    """Grid intervals; outputs are the triangle ``K(x_i, xi_j)``, ``j <= i``."""
    channels: tuple[int, int] = (16, 32)
    """Output channels of the two conv layers (kernel 5, stride 2)."""
    fc: tuple[int, int] = (512, 256)
    """Branch widths: the shared layer and each of the two heads (Ku and Km)."""
    trunk_widths: tuple[int, ...] = (256, 128, 256)
    """Trunk layers on ``(x, xi)``, ReLU; the last is the basis size, equal to ``fc[1]``."""
    std_floor: float = 0.05
    """As in :class:`GainNetConfig`."""

    def __post_init__(self) -> None:
        # two stride-2 kernel-5 convs need N + 1 >= 13
        check_int("N", self.N, low=12, error=ModelConfigError)
        for name in ("channels", "fc", "trunk_widths"):
            v = tuple(getattr(self, name))
            object.__setattr__(self, name, v)
            for i, w in enumerate(v):
                check_int(f"{name}[{i}]", w, low=1, error=ModelConfigError)
        if len(self.channels) != 2 or len(self.fc) != 2 or not self.trunk_widths:
            raise ModelConfigError("channels and fc need 2 values and trunk_widths at least 1; got "
                                   f"{self.channels}, {self.fc}, {self.trunk_widths}.")
        if self.trunk_widths[-1] != self.fc[1]:
            raise ModelConfigError(f"trunk_widths[-1] = {self.trunk_widths[-1]} must equal "
                                   f"fc[1] = {self.fc[1]} (the inner product's length).")
        check_std_floor(self.std_floor)


ModelConfig = GainNetConfig | PaperNetConfig
def config_to_dict(config: ModelConfig) -> dict:
    """A JSON-ready dict of ``config`` with its ``preset``."""
    d = asdict(config)
    d["preset"] = config.preset
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def triangle_index(N: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Row and column indices ``(i, j)``, ``j <= i``, of the triangle in row-major order.

    The last ``N + 1`` entries are the last row ``i = N`` (the gains ``K(1, xi_j)``).
    """
    return np.tril_indices(N + 1)


def kernel_targets(config: ModelConfig, data: KernelData) -> NDArray[np.float64]:
    """Training targets of ``config``'s model from ``data``: shape (n, 2, P)."""
    if data.N != config.N:
        raise ModelConfigError(f"the dataset's grid has N = {data.N}; the model's has "
                               f"N = {config.N}.")
    if config.preset in ("gain", "scaled"):
        return np.stack([data.Ku1, data.Km1], axis=1)
    if data.Ku is None or data.Km is None:
        raise ModelConfigError("the 'paper' preset learns the full triangle, and this dataset "
                               "holds only the gains (Ku, Km are None); use preset 'gain'.")
    i, j = triangle_index(config.N)
    out = np.stack([data.Ku[:, i, j], data.Km[:, i, j]], axis=1)
    if not np.all(np.isfinite(out)):
        raise ModelConfigError("the dataset's full kernels have non-finite values on the "
                               "triangle j <= i.")
    return out


def _floored_std(a: NDArray[np.float64], axis: int, frac: float,
                 abs_frac: float) -> NDArray[np.float64]:
    """Per-point spread of ``a`` over ``axis``, floored at ``frac`` times its RMS over points
    and at ``abs_frac`` times the RMS of the values (so a channel that never varies, whose
    spreads are round-off, is not divided by round-off)."""
    s = a.std(axis=axis)
    rms = float(np.sqrt(np.mean(s**2)))
    scale = float(np.sqrt(np.mean(a**2)))
    floor = max(frac * rms, abs_frac * scale, 1e-12)
    return np.maximum(s, floor)


def fit_deeponet_statistics(config: GainNetConfig | PaperNetConfig, data: KernelData
                            ) -> dict[str, NDArray[np.float64]]:
    """Normalization statistics (and, for ``trunk="pod"``, the basis) of the ``gain`` and
    ``paper`` presets from training data (the registry's
    :func:`~hyperno.learn._presets.fit_statistics` dispatches here).

    Returns
    -------
    dict of ndarray
        ``c_mean, c_std, c_min, c_max`` (4, N+1); ``r_stats`` (4,) = mean, std, min, max;
        ``y_mean, y_std`` (2, P); ``basis`` (2, n_basis, N+1) for the POD trunk.
    """
    if data.N != config.N:
        raise ModelConfigError(f"the dataset's grid has N = {data.N}; the model's has "
                               f"N = {config.N}.")
    c = np.asarray(data.c, dtype=np.float64)
    r = np.asarray(data.r, dtype=np.float64)
    y = kernel_targets(config, data)
    c_std = np.stack([_floored_std(c[:, k], 0, config.std_floor, 1e-3) for k in range(4)])
    r_std = float(r.std()) or 1.0
    y_std = np.stack([_floored_std(y[:, k], 0, 1e-3, 1e-6) for k in range(2)])
    st = {"c_mean": c.mean(axis=0), "c_std": c_std, "c_min": c.min(axis=0),
          "c_max": c.max(axis=0),
          "r_stats": np.array([r.mean(), r_std, r.min(), r.max()]),
          "y_mean": y.mean(axis=0), "y_std": y_std}
    if isinstance(config, GainNetConfig) and config.input_modes is not None:
        z = np.concatenate([((c - st["c_mean"]) / c_std).reshape(len(c), -1),
                            ((r - r.mean()) / r_std)[:, None]], axis=1)
        _, s, vt = np.linalg.svd(z, full_matrices=False)
        k = config.input_modes
        basis = np.zeros((k, z.shape[1]))
        scale = np.ones(k)
        m = min(k, vt.shape[0])
        basis[:m] = vt[:m]
        scale[:m] = np.maximum(s[:m] / np.sqrt(len(z)), 1e-6 * max(s[0], 1e-12))
        st["in_basis"], st["in_scale"] = basis, scale
    if isinstance(config, GainNetConfig) and config.trunk == "pod":
        z = (y - st["y_mean"]) / y_std
        basis = np.zeros((2, config.n_basis, config.N + 1))
        for k in range(2):
            _, _, vt = np.linalg.svd(z[:, k], full_matrices=False)
            p = min(config.n_basis, vt.shape[0])
            basis[k, :p] = vt[:p]
        st["basis"] = basis
    return st


def _activation(name: str) -> nn.Module:
    return {"relu": nn.ReLU, "tanh": nn.Tanh, "gelu": nn.GELU, "silu": nn.SiLU}[name]()


def _mlp(sizes: list[int], activation: str, last_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2 or last_activation:
            layers.append(_activation(activation))
    return nn.Sequential(*layers)


class KernelOperator(nn.Module):
    """Base of the presets: ``forward = features @ readout`` with normalization buffers.

    Subclasses define :meth:`features` (B, 2, F) and :meth:`readout` ``(W, w0)``, shapes
    (2, F, P) and (2, P), so that ``out[b, k] = features[b, k] @ W[k] + w0[k]``.
    """

    config: ModelConfig

    def __init__(self, config: ModelConfig, n_out: int) -> None:
        super().__init__()
        self.config = config
        n1 = config.N + 1
        self.n_out = n_out
        for name, shape in (("c_mean", (4, n1)), ("c_std", (4, n1)), ("c_min", (4, n1)),
                            ("c_max", (4, n1)), ("r_stats", (4,)), ("y_mean", (2, n_out)),
                            ("y_std", (2, n_out))):
            self.register_buffer(name, torch.zeros(shape) if "std" not in name
                                 else torch.ones(shape))
        self.r_stats[1] = 1.0  # an unfitted model normalizes by 1, not 0

    def set_statistics(self, stats: dict[str, NDArray[np.float64]]) -> None:
        """Copy :func:`~hyperno.learn._presets.fit_statistics` output into the buffers (shapes
        must match)."""
        for name, value in stats.items():
            buf = getattr(self, name)
            v = torch.as_tensor(np.asarray(value), dtype=buf.dtype)
            if v.shape != buf.shape:
                raise ModelConfigError(f"statistic {name} has shape {tuple(v.shape)}; the model "
                                       f"expects {tuple(buf.shape)}.")
            buf.copy_(v)

    def statistics(self) -> dict[str, NDArray[np.float64]]:
        """The normalization statistics as float64 arrays."""
        return {n: b.detach().cpu().double().numpy() for n, b in self.named_buffers()}

    def normalize_inputs(self, c: torch.Tensor, r: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        """``((c - mean)/std, (r - mean)/std)``, shapes (B, 4, N+1) and (B,)."""
        return (c - self.c_mean) / self.c_std, (r - self.r_stats[0]) / self.r_stats[1]

    def features(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def readout(self, gains_only: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def forward(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """Kernel values (B, 2, P) from ``c`` (B, 4, N+1) and ``r`` (B,)."""
        W, w0 = self.readout()
        return torch.einsum("bkf,kfp->bkp", self.features(c, r), W) + w0

    def gains(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """Gains ``K(1, xi_j)``, shape (B, 2, N+1)."""
        W, w0 = self.readout(gains_only=True)
        return torch.einsum("bkf,kfp->bkp", self.features(c, r), W) + w0

    def training_errors(self, c: torch.Tensor, r: torch.Tensor, y: torch.Tensor,
                        floor: float) -> torch.Tensor:
        """Per-sample errors the :class:`~hyperno.learn.Trainer` minimizes, (B,): the relative
        L2 error of :func:`relative_l2` (a preset may override it with an equivalent one)."""
        return relative_l2(self(c, r), y, floor)


class GainDeepONet(KernelOperator):
    """The ``gain`` preset (see the module docstring)."""

    def __init__(self, config: GainNetConfig) -> None:
        n1 = config.N + 1
        super().__init__(config, n1)
        p = config.n_basis
        n_in = 4 * n1 + 1
        if config.input_modes is not None:
            self.register_buffer("in_basis", torch.zeros(config.input_modes, n_in))
            self.register_buffer("in_scale", torch.ones(config.input_modes))
            n_in = config.input_modes
        sizes = [n_in] + [config.width] * config.depth
        self.body = _mlp(sizes, config.activation, last_activation=True)
        self.head = nn.Linear(config.width, 2 * p)  # split heads: p for Ku, p for Km
        if config.trunk == "pod":
            self.register_buffer("basis", torch.zeros(2, p, n1))
            self.bias = nn.Parameter(torch.zeros(2, 1))
        else:
            self.trunk = _mlp([1, config.trunk_width, config.trunk_width, 2 * p],
                              config.activation, last_activation=False)
            self.register_buffer("xi", torch.linspace(0.0, 1.0, n1).reshape(n1, 1))
            self.bias = nn.Parameter(torch.zeros(2, 1))

    def features(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        cn, rn = self.normalize_inputs(c, r)
        z = torch.cat([cn.flatten(1), rn.unsqueeze(1)], dim=1)
        if self.config.input_modes is not None:
            z = (z @ self.in_basis.T) / self.in_scale
        return self.head(self.body(z)).reshape(-1, 2, self.config.n_basis)

    def readout(self, gains_only: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        if self.config.trunk == "pod":
            tau = self.basis  # (2, p, N+1)
        else:
            p = self.config.n_basis
            tau = self.trunk(self.xi).T.reshape(2, p, -1)
        return tau * self.y_std.unsqueeze(1), self.y_mean + self.y_std * self.bias


class PaperDeepONet(KernelOperator):
    """The ``paper`` preset (see the module docstring)."""

    def __init__(self, config: PaperNetConfig) -> None:
        n1 = config.N + 1
        super().__init__(config, n1 * (n1 + 1) // 2)
        c1, c2 = config.channels
        self.conv = nn.Sequential(nn.Conv2d(5, c1, 5, stride=2), nn.ReLU(),
                                  nn.Conv2d(c1, c2, 5, stride=2), nn.ReLU(), nn.Flatten())
        side = ((n1 - 5) // 2 + 1 - 5) // 2 + 1
        f0, f1 = config.fc
        self.fc = nn.Sequential(nn.Linear(c2 * side * side, f0), nn.ReLU())
        self.head_u = nn.Linear(f0, f1)
        self.head_m = nn.Linear(f0, f1)
        self.trunk = _mlp([2, *config.trunk_widths], "relu", last_activation=True)
        i, j = triangle_index(config.N)
        pts = np.stack([i / config.N, j / config.N], axis=1)
        self.register_buffer("points", torch.as_tensor(pts, dtype=torch.float32))
        self.bias = nn.Parameter(torch.zeros(2, 1))

    def features(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        cn, rn = self.normalize_inputs(c, r)
        n1 = self.config.N + 1
        img = torch.cat([cn.unsqueeze(2).expand(-1, 4, n1, n1),
                         rn.reshape(-1, 1, 1, 1).expand(-1, 1, n1, n1)], dim=1)
        h = self.fc(self.conv(img))
        return torch.stack([self.head_u(h), self.head_m(h)], dim=1)

    def readout(self, gains_only: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        n1 = self.config.N + 1
        pts = self.points[-n1:] if gains_only else self.points
        tau = self.trunk(pts).T  # (F, P), shared by Ku and Km
        std = self.y_std[:, -n1:] if gains_only else self.y_std
        mean = self.y_mean[:, -n1:] if gains_only else self.y_mean
        return tau.unsqueeze(0) * std.unsqueeze(1), mean + std * self.bias


def relative_l2(pred: torch.Tensor, target: torch.Tensor, floor: float = 1e-12) -> torch.Tensor:
    r"""Per-sample relative error :math:`\|\hat K - K\|_2 / \max(\|K\|_2, f)`, shape (B,).

    The norm is the plain Euclidean norm of the grid values of both kernels together; the floor
    :math:`f` keeps samples with (near-)zero kernels (zero estimates at the start of an adaptive
    run) from dividing by zero.
    """
    num = (pred - target).flatten(1).norm(dim=1)
    return num / target.flatten(1).norm(dim=1).clamp_min(floor)
