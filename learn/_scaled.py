r"""The ``scaled`` preset: a gain operator that copes with gains spanning orders of magnitude.

On the set of the theorem (set (b): smooth :math:`|c_i| \le 3`, :math:`|r| \le 5`) the gain
norm :math:`\|K(1, \cdot)\|` spans eight orders of magnitude (1e-4 to 3e4 on 2,000 draws at
``N = 20``). A model that normalizes its targets by their spread over the training set (the
``gain`` preset) fits the largest gains and leaves the others at relative errors near 1: the
per-point statistics and the POD basis are those of a handful of huge samples. This preset
factors each sample's gains into a magnitude and a shape and learns both on a scale where the
samples are comparable:

.. math::

    \hat K(1, \xi_j) = e^{\hat\ell(\hat c, \hat r)}\,
    \frac{\hat S(\hat c, \hat r)_j}{\|\hat S(\hat c, \hat r)\|_2}, \qquad
    \hat\ell \approx \ell = \log \|K(1, \cdot)\|_2, \quad
    \hat S \approx K(1, \cdot) / \|K(1, \cdot)\|_2,

with the norm over both kernels and all grid points together (the norm of the relative
:math:`L^2` error).

**The prior** (``coarse_N``, default 10): the exact compiled gains :math:`K_0` on a coarse grid
of ``coarse_N`` intervals (inputs interpolated linearly onto it, gains interpolated back), with
:math:`\ell_0 = \log\|K_0\|` and :math:`u_0 = K_0/\|K_0\|`. The network predicts corrections,
:math:`\hat\ell = \ell_0 + \bar d + s_d\, h_\ell` and
:math:`\hat S = u_0 + \bar z + s_z \odot (\sum_p a_p \phi_p + \beta)`, with the statistics
:math:`\bar d, s_d` of :math:`\ell - \ell_0` and :math:`\bar z, s_z` (per point) of
:math:`K/\|K\| - u_0` over the training set, and :math:`\phi_p` a POD basis of the normalized
shape corrections (one per kernel). Both heads start at zero, so an untrained model is the prior
plus the mean corrections. ``coarse_N=None`` drops the prior (:math:`\ell_0 = 0`,
:math:`u_0 = 0`). On set (b) at ``N = 20`` (``benchmarks/RESULTS.md``, "set (b)") the prior alone
has a median relative error of 6.9e-2, the network on top of it 9.7e-3, the factorization without
it 8.8e-2, the ``gain`` preset 0.13.

**The linear prior** (``linear_prior=True``, with ``coarse_N=None``): :math:`J x`, with
:math:`J` the exact Jacobian of the gains at zero estimates (:func:`linear_prior_matrix`) and
:math:`x = (\hat c, \hat r)` the input vector; the network predicts the residual
:math:`K - J x` in the same log-norm/shape form, its log-norm relative to
:math:`\log\|x\|^2`, so small estimates are exact to first order and zero estimates exact.

**The branch**: one MLP on the normalized inputs (as in the ``gain`` preset: per-point mean and
floored spread of :math:`\hat c_k(x_i)`, and :math:`\hat r`), the normalized prior features
:math:`(u_0, \ell_0)` and, with ``growth_features=True``, the trapezoidal integrals of each
coefficient over :math:`[0, 1]` and :math:`[0, 1/2]` (the log-norm depends mostly on integrated
coefficients); two linear heads give :math:`h_\ell` and the POD coefficients :math:`a_p`.

**The loss** is :meth:`ScaledGainNet.training_errors`, a log-relative error, which the
:class:`~hyperno.learn.Trainer` asks the model for: the plain relative error stalls (see there).

In the loop (:class:`~hyperno.learn.NetworkKernels`) every call with a coarse prior runs the
coarse compiled solve and the torch forward; at ``N = 20`` that is slower than the exact gains
themselves. Without a coarse prior (with or without the linear prior) the model is fixed layers
(:func:`hyperno.learn._export.scaled_folded`): exportable to C and built into the compiled
adaptive step (:class:`~hyperno.symbolic.ScaledMLPSpec`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from hyperno._validation import check_choice, check_int, check_positive

from ._data import KernelData
from ._deeponet import (
    ACTIVATIONS,
    KernelOperator,
    ModelConfigError,
    _floored_std,
    _mlp,
    check_std_floor,
)


@dataclass(frozen=True, kw_only=True)
class ScaledNetConfig:
    """The ``scaled`` preset: per-sample log-norm and normalized shape of the gains."""

    preset: ClassVar[str] = "scaled"
    N: int
    """Grid intervals; inputs are ``(4, N+1)`` samples, outputs ``K(1, xi_j)``, ``j = 0..N``."""
    width: int = 256
    """Hidden width of the branch MLP."""
    depth: int = 4
    """Hidden layers of the branch MLP."""
    activation: str = "silu"
    """Nonlinearity of the hidden layers, one of ``ACTIVATIONS``."""
    n_basis: int | None = None
    """POD functions per kernel for the shape (at most ``N + 1``); default ``N + 1``."""
    growth_features: bool = True
    """Also feed the branch the integrals of each coefficient over ``[0, 1]`` and ``[0, 1/2]``
    (normalized by their training statistics)."""
    std_floor: float = 0.05
    """Input spreads are floored at this fraction of the channel's RMS spread, as in
    :class:`~hyperno.learn.GainNetConfig`."""
    coarse_N: int | None = 10
    """If set, the *prior*: the exact compiled gains on a coarse grid of ``coarse_N`` intervals
    (inputs interpolated linearly onto it, gains back), whose log-norm and shape the network
    corrects; ``None``: no prior, the network predicts log-norm and shape alone."""
    lam: float = 1.0
    """Transport speed of the prior's kernel solver (the dataset's; checked when fitting)."""
    mu: float = 1.0
    """Transport speed of the prior's kernel solver (the dataset's; checked when fitting)."""
    linear_prior: bool = False
    r"""If True, the *linear prior*: the exact Jacobian :math:`J` of the gains with respect to
    the input vector :math:`x = (\hat c_1, .., \hat c_4, \hat r)` at zero estimates
    (:func:`linear_prior_matrix`, a buffer of the model); the model is :math:`J x + \hat R(x)`
    with the network predicting the residual in log-norm/shape form, its log-norm relative to
    :math:`\log\|x\|^2` (the residual is :math:`O(\|x\|^2)`), so small estimates are
    exact to first order and zero estimates exact. Needs ``coarse_N=None``."""
    residual_weight: bool = True
    r"""With ``linear_prior``: weight each sample's log-relative residual error by
    :math:`\|R\| / \max(\|K\|, f)` (so the loss is the relative error of the gains to
    first order); False: the plain log-relative error of the residual."""

    def __post_init__(self) -> None:
        check_int("N", self.N, low=2, error=ModelConfigError)
        for name in ("linear_prior", "residual_weight"):
            if not isinstance(getattr(self, name), bool):
                raise ModelConfigError(name=name, value=getattr(self, name),
                                       allowed="True or False")
        if self.linear_prior and self.coarse_N is not None:
            raise ModelConfigError("linear_prior = True replaces the coarse prior; pass "
                                   "coarse_N=None with it.", name="coarse_N", value=self.coarse_N,
                                   allowed="None when linear_prior is True")
        if self.coarse_N is not None:
            check_int("coarse_N", self.coarse_N, low=2, high=self.N, error=ModelConfigError)
        for name in ("lam", "mu"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name),
                                                          error=ModelConfigError))
        if self.n_basis is None:
            object.__setattr__(self, "n_basis", self.N + 1)
        check_int("width", self.width, low=1, error=ModelConfigError)
        check_int("depth", self.depth, low=1, error=ModelConfigError)
        check_int("n_basis", self.n_basis, low=1, high=self.N + 1, error=ModelConfigError)
        check_choice("activation", self.activation, ACTIVATIONS, error=ModelConfigError)
        if not isinstance(self.growth_features, bool):
            raise ModelConfigError(name="growth_features", value=self.growth_features,
                                   allowed="True or False")
        check_std_floor(self.std_floor)


def _growth_matrix(N: int) -> NDArray[np.float64]:
    """Trapezoidal weights (N+1, 2): columns integrate over ``[0, 1]`` and ``[0, 1/2]``."""
    x = np.arange(N + 1) / N
    w = np.full(N + 1, 1.0 / N)
    w[[0, -1]] = 0.5 / N
    half = np.minimum(x, 0.5)  # the grid cut at 1/2
    wh = np.zeros(N + 1)
    for i in range(N):  # trapezoid of [x_i, x_{i+1}] clipped to [0, 1/2]
        a, b = half[i], half[i + 1]
        if b > a:
            t0, t1 = (a - x[i]) * N, (b - x[i]) * N
            wh[i] += (b - a) * (1 - 0.5 * (t0 + t1))
            wh[i + 1] += (b - a) * 0.5 * (t0 + t1)
    return np.stack([w, wh], axis=1)


def _interpolation(x_from: NDArray[np.float64], x_to: NDArray[np.float64]
                   ) -> NDArray[np.float64]:
    """Matrix (len(x_to), len(x_from)) of piecewise-linear interpolation between grids."""
    eye = np.eye(x_from.size)
    return np.stack([np.interp(x_to, x_from, eye[k]) for k in range(x_from.size)], axis=1)


class CoarsePrior:
    """The exact compiled gains on a coarse grid, as log-norm and unit shape on the fine grid.

    ``__call__(c, r)`` with ``c`` (B, 4, N+1), ``r`` (B,) returns ``ell0`` (B,), the log of the
    joint norm of the coarse gains interpolated to the fine grid, and ``u0`` (B, 2, N+1), those
    gains divided by their norm. The solver is built (and compiled, or loaded from the cache)
    on first use.

    Each coarse solve is the hand-written C march of the kernel scheme
    (:func:`hyperno.discretize.kernels._march.march_c`, the numpy scheme bit for bit; about
    8 us at ``coarse_N = 10`` against 27 us for the CasADi gains and 880 us for the numpy
    march), after the solver's own input checks; where it is not available, or its gains are
    not finite, the call goes through :meth:`~hyperno.discretize.KernelSolver.gain` (which
    raises on overflow).
    """

    def __init__(self, *, N: int, coarse_N: int, lam: float, mu: float) -> None:
        x, xc = np.arange(N + 1) / N, np.arange(coarse_N + 1) / coarse_N
        self.to_coarse = _interpolation(x, xc)  # (Nc+1, N+1)
        self.to_fine = _interpolation(xc, x)  # (N+1, Nc+1)
        self.coarse_N, self.lam, self.mu = coarse_N, lam, mu
        self._solver: object | None = None

    def __call__(self, c: NDArray[np.float64], r: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if self._solver is None:
            from hyperno.discretize import KernelSolver

            self._solver = KernelSolver(self.lam, self.mu, self.coarse_N)
        cc = np.ascontiguousarray(c @ self.to_coarse.T)
        g = np.stack([self._gain(cc[b], float(r[b])) for b in range(len(r))])
        y0 = g @ self.to_fine.T
        n0 = np.maximum(_joint_norm(y0), 1e-300)
        return np.log(n0), y0 / n0[:, None, None]

    def _gain(self, c: NDArray[np.float64], r: float) -> NDArray[np.float64]:
        """The coarse gains ``[Ku(1, .), Km(1, .)]``, (2, coarse_N+1), of ``c`` (4, coarse_N+1)."""
        from hyperno.discretize.kernels._march import march_c

        solver = self._solver
        c, _ = solver._check_inputs(c, r, None, 0.0)  # type: ignore[attr-defined]
        last = march_c(solver.scheme, c, r, None)  # type: ignore[attr-defined]
        if last is not None:
            g = np.stack(last)[:, ::-1]  # storage order: position k is xi_{N-k}
            if np.isfinite(g).all():
                return g
        return np.stack(solver.gain(c, r))  # type: ignore[attr-defined]


def linear_prior_matrix(N: int, *, lam: float = 1.0, mu: float = 1.0,
                        kernel_form: str = "corrected", h: float = 1e-4
                        ) -> NDArray[np.float64]:
    r"""The Jacobian of the exact gains at zero estimates, shape (2 (N+1), 4 (N+1) + 1).

    Row ``k (N+1) + j`` is :math:`\partial K^{u|m}(1, \xi_j)`, column ``i (N+1) + p`` the
    derivative with respect to :math:`\hat c_{i+1}(x_p)` and the last column that with respect
    to :math:`\hat r` (1/s per 1/s: dimensionless), so that the gains of estimates ``(c, r)``
    are :math:`J x + O(\|x\|^2)` with ``x = concatenate([c.ravel(), [r]])``. Central
    differences of the compiled :class:`~hyperno.discretize.KernelSolver` (step ``h``; error
    :math:`O(h^2)`, equal to CasADi's automatic derivative of the same compiled function to
    round-off, tested); the kernels vanish at zero estimates, so :math:`K(0) = 0`.
    """
    from hyperno.discretize import KernelSolver

    check_int("N", N, low=2, error=ModelConfigError)
    check_positive("h", h, error=ModelConfigError)
    solver = KernelSolver(lam, mu, N, kernel_form)  # type: ignore[arg-type]
    n1 = N + 1
    J = np.empty((2 * n1, 4 * n1 + 1))
    for i in range(4 * n1 + 1):
        e = np.zeros(4 * n1 + 1)
        e[i] = h
        plus = np.concatenate(solver.gain(e[:-1].reshape(4, n1), e[-1]))
        minus = np.concatenate(solver.gain(-e[:-1].reshape(4, n1), -e[-1]))
        J[:, i] = (plus - minus) / (2 * h)
    return J


Q_FLOOR = 1e-30
r"""Floor of :math:`\|x\|^2` in the linear prior's log-norm baseline (zero estimates)."""


def _input_vector(c: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x = (c flattened, r)``, (B, 4 (N+1) + 1), for ``c`` (B, 4, N+1), ``r`` (B,)."""
    return np.concatenate([c.reshape(len(c), -1), np.asarray(r).reshape(-1, 1)], axis=1)


def _joint_norm(y: NDArray[np.float64]) -> NDArray[np.float64]:
    """``||y[s]||_2`` over kernels and grid points, (n,), for ``y`` of shape (n, 2, P)."""
    return np.sqrt(np.einsum("skp,skp->s", y, y))


def make_prior(config: ScaledNetConfig) -> CoarsePrior | None:
    """The coarse-grid prior of ``config`` (None if ``coarse_N`` is None)."""
    if config.coarse_N is None:
        return None
    return CoarsePrior(N=config.N, coarse_N=config.coarse_N, lam=config.lam, mu=config.mu)


def _prior_or_zero(prior: CoarsePrior | None, c: NDArray[np.float64], r: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if prior is None:
        return np.zeros(len(r)), np.zeros((len(r), 2, c.shape[-1]))
    return prior(c, r)


def fit_scaled_statistics(config: ScaledNetConfig, data: KernelData
                          ) -> dict[str, NDArray[np.float64]]:
    """Normalization statistics and the shape basis of the ``scaled`` preset from training data.

    Runs the coarse prior (if any) on every training sample.

    Returns
    -------
    dict of ndarray
        ``c_mean, c_std, c_min, c_max`` (4, N+1) and ``r_stats`` (4,) as for the other presets;
        ``y_mean, y_std`` (2, N+1): mean and floored spread of the shape corrections
        :math:`K / \\|K\\| - u_0`; ``ell_stats`` (2,): mean and spread of the log-norm
        correction :math:`\\log\\|K\\| - \\ell_0`; ``g_mean, g_std`` (8,): of the growth
        features; ``p_mean, p_std`` (2 (N+1) + 1,): of the prior's features
        :math:`(u_0, \\ell_0)`; ``basis`` (2, n_basis, N+1), the POD basis of the normalized
        shape corrections. Without a prior, :math:`u_0 = 0` and :math:`\\ell_0 = 0`. With
        ``linear_prior``: ``J`` (2 (N+1), 4 (N+1) + 1) (:func:`linear_prior_matrix`), the
        statistics are those of the residual :math:`R = K - J x` (:math:`u_0 = 0`,
        :math:`\\ell_0 = q = \\log\\|x\\|^2`), and ``q_stats`` (3,): mean, spread and minimum of
        :math:`q` over the samples with a nonzero residual.
    """
    if data.N != config.N:
        raise ModelConfigError(f"the dataset's grid has N = {data.N}; the model's has "
                               f"N = {config.N}.")
    for name in ("lam", "mu"):
        if config.coarse_N is not None and not np.isclose(getattr(data, name),
                                                          getattr(config, name), rtol=1e-12):
            raise ModelConfigError(f"the dataset has {name} = {getattr(data, name)}; the model's "
                                   f"coarse prior has {name} = {getattr(config, name)}. Pass "
                                   f"{name}={getattr(data, name)} to ScaledNetConfig ('hyperno "
                                   "train --preset scaled' takes the dataset's speeds).")
    c = np.asarray(data.c, dtype=np.float64)
    r = np.asarray(data.r, dtype=np.float64)
    y = np.stack([data.Ku1, data.Km1], axis=1)
    extra: dict[str, NDArray[np.float64]] = {}
    if config.linear_prior:  # the target is the residual y - J x, its log-norm relative to q
        J = linear_prior_matrix(config.N, lam=data.lam, mu=data.mu,
                                kernel_form=str(data.meta.get("kernel_form", "corrected")))
        xv = _input_vector(c, r)
        y = y - (xv @ J.T).reshape(y.shape)
        q = np.log(np.maximum(np.einsum("bi,bi->b", xv, xv), Q_FLOOR))
        extra["J"] = J
    norm = _joint_norm(y)
    # zero gains (zero estimates at the start of an adaptive run) have no shape and no log
    keep = norm > 1e-12 * max(float(np.median(norm)), 1e-300)
    if not np.any(keep):
        raise ModelConfigError("all training samples have zero gains; the 'scaled' preset "
                               "learns log ||K(1, .)|| and the shape K / ||K||.")
    if config.linear_prior:
        ell0, u0 = q, np.zeros_like(y)
        qk = q[keep]
        extra["q_stats"] = np.array([qk.mean(), qk.std() or 1.0, qk.min()])
    else:
        ell0, u0 = _prior_or_zero(make_prior(config), c, r)
    dz = y[keep] / norm[keep, None, None] - u0[keep]
    dell = np.log(norm[keep]) - ell0[keep]
    c_std = np.stack([_floored_std(c[:, k], 0, config.std_floor, 1e-3) for k in range(4)])
    r_std = float(r.std()) or 1.0
    z_std = np.stack([_floored_std(dz[:, k], 0, 1e-3, 1e-6) for k in range(2)])
    g = (c @ _growth_matrix(config.N)).reshape(len(c), 8)
    pf = np.concatenate([u0.reshape(len(c), -1), ell0[:, None]], axis=1)
    st = {"c_mean": c.mean(axis=0), "c_std": c_std, "c_min": c.min(axis=0),
          "c_max": c.max(axis=0), "r_stats": np.array([r.mean(), r_std, r.min(), r.max()]),
          "y_mean": dz.mean(axis=0), "y_std": z_std,
          "ell_stats": np.array([dell.mean(), dell.std() or 1.0]),
          "g_mean": g.mean(axis=0), "g_std": np.maximum(g.std(axis=0), 1e-6),
          "p_mean": pf.mean(axis=0), "p_std": np.maximum(pf.std(axis=0), 1e-6)}
    zn = (dz - st["y_mean"]) / z_std
    basis = np.zeros((2, config.n_basis, config.N + 1))
    for k in range(2):
        _, _, vt = np.linalg.svd(zn[:, k], full_matrices=False)
        p = min(config.n_basis, vt.shape[0])
        basis[k, :p] = vt[:p]
    st["basis"] = basis
    st.update(extra)
    return st


class ScaledGainNet(KernelOperator):
    """The ``scaled`` preset (see the module docstring).

    ``y_mean``, ``y_std`` are the statistics of the *shape corrections*, not of the gains;
    :meth:`log_norm` is the predicted :math:`\\log\\|K(1, \\cdot)\\|_2`.
    """

    def __init__(self, config: ScaledNetConfig) -> None:
        n1 = config.N + 1
        super().__init__(config, n1)
        p = config.n_basis
        self.prior = make_prior(config)
        self._cache: dict[bytes, tuple[float, NDArray[np.float64]]] = {}
        self.register_buffer("ell_stats", torch.tensor([0.0, 1.0]))
        self.register_buffer("basis", torch.zeros(2, p, n1))
        self.register_buffer("growth", torch.as_tensor(_growth_matrix(config.N),
                                                       dtype=torch.float32))
        self.register_buffer("g_mean", torch.zeros(8))
        self.register_buffer("g_std", torch.ones(8))
        self.register_buffer("p_mean", torch.zeros(2 * n1 + 1))
        self.register_buffer("p_std", torch.ones(2 * n1 + 1))
        n_in = 4 * n1 + 1 + (8 if config.growth_features else 0)
        n_in += 0 if self.prior is None else 2 * n1 + 1
        if config.linear_prior:  # J x, and q = log ||x||^2 as one more input
            self.register_buffer("J", torch.zeros(2 * n1, 4 * n1 + 1))
            self.register_buffer("q_stats", torch.tensor([0.0, 1.0, -1.0]))
            n_in += 1
        self.body = _mlp([n_in] + [config.width] * config.depth, config.activation,
                         last_activation=True)
        self.head = nn.Linear(config.width, 2 * p)
        self.head_ell = nn.Linear(config.width, 1)
        # start at the prior plus the mean corrections of the training set
        for layer in (self.head, self.head_ell):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)
        self.bias = nn.Parameter(torch.zeros(2, 1))

    def _prior(self, c: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(ell0, u0)`` of the coarse prior as tensors like ``c`` (zeros without a prior).

        In training mode the prior of each sample is computed once and kept (keyed by the
        sample's bytes): the training set is fixed and a coarse solve costs more than a step's
        share of the network; in eval mode (the loop) nothing is kept.
        """
        cn, rn = c.detach().cpu().double().numpy(), r.detach().cpu().double().numpy()
        if self.prior is not None and self.training:
            keys = [cn[b].tobytes() + rn[b].tobytes() for b in range(len(rn))]
            new = [b for b, k in enumerate(keys) if k not in self._cache]
            if new:
                e, u = self.prior(cn[new], rn[new])
                for i, b in enumerate(new):
                    self._cache[keys[b]] = (e[i], u[i])
            ell0 = np.array([self._cache[k][0] for k in keys])
            u0 = np.stack([self._cache[k][1] for k in keys])
        else:
            ell0, u0 = _prior_or_zero(self.prior, cn, rn)
        return (torch.as_tensor(ell0, dtype=c.dtype, device=c.device),
                torch.as_tensor(u0, dtype=c.dtype, device=c.device))

    def linear_part(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """The linear prior :math:`J x`, (B, 2, N+1) (zeros without ``linear_prior``)."""
        if not self.config.linear_prior:
            return torch.zeros(len(r), 2, self.config.N + 1, dtype=c.dtype, device=c.device)
        x = torch.cat([c.flatten(1), r.unsqueeze(1)], dim=1)
        return (x @ self.J.T).reshape(len(r), 2, -1)

    def _split(self, c: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(ell, shape)``: the predicted log-norm (B,) and un-normalized shape (B, 2, N+1)
        (of the residual ``K - J x`` with ``linear_prior``)."""
        cn, rn = self.normalize_inputs(c, r)
        parts = [cn.flatten(1), rn.unsqueeze(1)]
        if self.config.growth_features:
            g = (c @ self.growth).flatten(1)  # (B, 8)
            parts.append((g - self.g_mean) / self.g_std)
        if self.config.linear_prior:
            sq = c.flatten(1).square().sum(1) + r.square()
            ell0 = torch.log(sq.clamp_min(Q_FLOOR))
            u0 = torch.zeros_like(c[:, :2])
            qs = self.q_stats
            parts.append(((torch.maximum(ell0, qs[2]) - qs[0]) / qs[1]).unsqueeze(1))
        else:
            ell0, u0 = self._prior(c, r)
        if self.prior is not None:
            pf = torch.cat([u0.flatten(1), ell0.unsqueeze(1)], dim=1)
            parts.append((pf - self.p_mean) / self.p_std)
        h = self.body(torch.cat(parts, dim=1))
        coef = self.head(h).reshape(-1, 2, self.config.n_basis)
        shape = u0 + self.y_mean + self.y_std * (
            torch.einsum("bkf,kfp->bkp", coef, self.basis) + self.bias)
        ell = ell0 + self.ell_stats[0] + self.ell_stats[1] * self.head_ell(h)[:, 0]
        return ell, shape

    def log_norm(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        r"""Predicted :math:`\log\|K(1, \cdot)\|_2`, shape (B,), from ``c`` (B, 4, N+1), ``r``
        (B,)."""
        return self._split(c, r)[0]

    def forward(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """Gains (B, 2, N+1) from ``c`` (B, 4, N+1) and ``r`` (B,) (physical units, 1/s)."""
        ell, shape = self._split(c, r)
        unit = shape / shape.flatten(1).norm(dim=1).clamp_min(1e-30)[:, None, None]
        out = torch.exp(ell)[:, None, None] * unit
        return out + self.linear_part(c, r) if self.config.linear_prior else out

    def gains(self, c: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """Gains ``K(1, xi_j)``, shape (B, 2, N+1) (the model's whole output)."""
        return self.forward(c, r)

    def training_errors(self, c: torch.Tensor, r: torch.Tensor, y: torch.Tensor,
                        floor: float) -> torch.Tensor:
        r"""Per-sample *log-relative* L2 error, (B,), the loss of this preset:

        .. math::

            e = \sqrt{(\hat\ell - \log\|K\|)^2 + \|\hat S/\|\hat S\| - K/\|K\|\|^2},

        equal to the relative L2 error :math:`\|\hat K - K\| / \|K\|` to first order in the
        errors, but symmetric in the log-magnitude: the relative error of an under-predicted
        norm saturates at 1 and its gradient with respect to :math:`\hat\ell` vanishes, so a
        relative-L2 loss drives the predicted norms of gains spanning orders of magnitude to
        zero and stalls there (measured on set (b): stuck at 0.998 from the second epoch).
        Samples with :math:`\|K\| <` ``floor`` (zero gains) keep the plain relative error
        divided by ``floor``.

        With ``linear_prior`` the same error of the residual :math:`R = K - Jx` (whose log-norm
        and shape the network predicts), times :math:`\|R\| / \max(\|K\|, f)` if
        ``residual_weight`` (the relative error of the gains to first order, without the
        saturation); samples whose residual vanishes (zero estimates) keep the plain relative
        error of the gains divided by :math:`\max(\|K\|, f)`.
        """
        ell, shape = self._split(c, r)
        unit = shape / shape.flatten(1).norm(dim=1).clamp_min(1e-30)[:, None, None]
        if self.config.linear_prior:
            return self._residual_errors(c, r, y, floor, ell, unit)
        norm = y.flatten(1).norm(dim=1)
        small = norm < floor
        safe = torch.where(small, torch.ones_like(norm), norm)
        e_shape = (unit - y / safe[:, None, None]).flatten(1).norm(dim=1)
        e_log = (ell - torch.log(safe)).square().add(e_shape.square()).sqrt()
        e_plain = (torch.exp(ell)[:, None, None] * unit - y).flatten(1).norm(dim=1) / floor
        return torch.where(small, e_plain, e_log)

    def _residual_errors(self, c: torch.Tensor, r: torch.Tensor, y: torch.Tensor, floor: float,
                         ell: torch.Tensor, unit: torch.Tensor) -> torch.Tensor:
        lin = self.linear_part(c, r)
        res = y - lin
        n_res = res.flatten(1).norm(dim=1)
        den = y.flatten(1).norm(dim=1).clamp_min(max(floor, 1e-30))
        zero = n_res <= 1e-30
        safe = torch.where(zero, torch.ones_like(n_res), n_res)
        e_shape = (unit - res / safe[:, None, None]).flatten(1).norm(dim=1)
        e_log = (ell - torch.log(safe)).square().add(e_shape.square()).sqrt()
        if self.config.residual_weight:
            e_log = e_log * (n_res / den)
        e_plain = (torch.exp(ell)[:, None, None] * unit + lin - y).flatten(1).norm(dim=1) / den
        return torch.where(zero, e_plain, e_log)

    def readout(self, gains_only: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError("the 'scaled' preset has no linear readout: its output is "
                                  "exp(log-norm) times a normalized shape.")


def sample_theorem_set(n: int, N: int, *, rng: np.random.Generator,
                       c_bounds: tuple[float, float, float, float] = (3.0, 3.0, 3.0, 3.0),
                       r_bound: float = 5.0, lam: float = 1.0, mu: float = 1.0) -> KernelData:
    """``n`` independent draws of set (b) with their exact gains (a test and benchmark helper).

    Draws with :class:`~hyperno.learn.TheoremSet` (Chebyshev series of degree 12, default
    bounds :math:`|c_i| \\le 3`, :math:`|r| \\le 5`), solves with one compiled
    :class:`~hyperno.KernelSolver` of ``(lam, mu, N)``; each draw is its own group. The
    on-disk, resumable form of the same set is ``hyperno dataset --set theorem``.
    """
    from hyperno.discretize import KernelSolver

    from ._sampling import TheoremSet

    check_int("n", n, low=1)
    gen = TheoremSet(c_bounds=c_bounds, r_bound=r_bound)
    solver = KernelSolver(lam, mu, N)
    x = solver.x
    c = np.empty((n, 4, N + 1))
    r = np.empty(n)
    Ku1 = np.empty((n, N + 1))
    Km1 = np.empty((n, N + 1))
    for k in range(n):
        c[k], r[k] = gen.sample(rng, x)
        Ku1[k], Km1[k] = solver.gain(c[k], r[k])
    return KernelData(x=x, lam=lam, mu=mu, c=c, r=r, Ku1=Ku1, Km1=Km1, group=np.arange(n),
                      meta={"generator": "theorem-set draws", "params": gen.params()})
