r"""Projected gradient ascent of the network's error-to-margin ratio over the paper's box.

:math:`f(p) = \|\hat k(p) - k(p)\| / \delta_c(p)` on the box, in the unit-cube coordinates
:math:`z = (p - lo) / (hi - lo)`. Its gradient

.. math::

    \nabla f = \frac{e^T W (\nabla \hat k - \nabla k)}{\|e\|\, \delta_c}
        - \frac{\|e\|\, \nabla \delta_c}{\delta_c^2}, \qquad
    e^T W e = \|e\|^2 = \Delta x \sum_j e_j^2,

takes :math:`\nabla \hat k` from torch autograd through the network and the paper family's
coefficient functions (for a ``gain``-preset network; any other provider by central
differences), :math:`\nabla k` from **central differences** of the compiled kernel solver, and
:math:`\nabla \delta_c` from central differences of the certified margin. Each step moves along
the gradient (box-projected), with the step halved until :math:`f` rises. The largest :math:`f`
found is attained, so it is a **lower bound** on :math:`\sup_{box} f`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

__all__ = ["gradient_ascent", "network_jacobian"]


def network_jacobian(net: Any, p: NDArray, x: NDArray) -> NDArray[np.float64] | None:
    r""":math:`\partial \hat k / \partial p` (shape (2(N+1), 5)) of a ``gain``-preset
    :class:`~hyperno.learn.NetworkKernels` at the paper-family point ``p`` by torch autograd
    (float64 through its float32 weights, the coefficient functions in torch); None for a
    provider without the MLP layers."""
    if not hasattr(net, "_layers_np"):
        return None
    import torch

    xs = torch.as_tensor(np.asarray(x, float))
    th = torch.arccos(torch.clamp(xs, -1.0, 1.0))
    mean = torch.as_tensor(net._mean32.astype(float))
    std = torch.as_tensor(net._std32.astype(float))
    layers = [(torch.as_tensor(w.astype(float)), torch.as_tensor(b.astype(float)))
              for w, b in net._layers_np]
    M, m0 = (torch.as_tensor(a.astype(float)) for a in net._readout_np)
    act = {"relu": torch.relu, "tanh": torch.tanh,
           "silu": torch.nn.functional.silu}[net._act]

    def g(pt: torch.Tensor) -> torch.Tensor:
        c = torch.stack([torch.cos(pt[0] * th), torch.cos(pt[1] * th),
                         torch.sin(1.0 - pt[2] * xs) + 1.0, torch.cos(pt[3] * xs)])
        h = (torch.cat([c.reshape(-1), pt[4:5]]) - mean) / std
        for w, b in layers:
            h = act(h @ w + b)
        return h @ M + m0

    J = torch.autograd.functional.jacobian(g, torch.as_tensor(np.asarray(p, float)))
    return J.detach().numpy()


def gradient_ascent(ratio: Callable[[NDArray], tuple[float, NDArray, float]],
                    grad_parts: Callable[[NDArray, float], tuple[NDArray, NDArray, NDArray]],
                    lo: NDArray, hi: NDArray, starts: list[NDArray], *, steps: int = 8,
                    step0: float = 0.1) -> tuple[float, NDArray, list[float]]:
    r"""Maximize :math:`f = \|e\| / \delta_c` from each start (points of the box).

    Parameters
    ----------
    ratio : callable
        ``ratio(p) -> (f, e, delta_c)`` with ``e`` the gain error (shape (2(N+1),)).
    grad_parts : callable
        ``grad_parts(p, h) -> (dk_hat, dk, ddelta)``: the Jacobians of the network's and the
        exact gains, shapes (2(N+1), 5), and the margin's gradient (5,), in ``p``.
    lo, hi : ndarray, shape (5,)
    starts : list of ndarray
    steps : int
        Gradient steps per start.
    step0 : float
        First step length in unit-cube coordinates.

    Returns
    -------
    (best ratio, its point, the best ratio of each start)
    """
    span = np.where(hi > lo, hi - lo, 1.0)
    best, best_p, per_start = -np.inf, np.asarray(starts[0], float), []
    for p0 in starts:
        p = np.clip(np.asarray(p0, float), lo, hi)
        f, e, d = ratio(p)
        t = step0
        for _ in range(steps):
            if not (np.isfinite(f) and d > 0):
                break
            dkh, dk, dd = grad_parts(p, 1e-4)
            n_e = float(np.sqrt(np.sum(e ** 2) / (e.size // 2 - 1)))
            if n_e == 0:
                break
            gp = (e @ (dkh - dk)) / (e.size // 2 - 1) / (n_e * d) - n_e * dd / d ** 2
            gz = gp * span
            gz = np.where(((p <= lo) & (gz < 0)) | ((p >= hi) & (gz > 0)), 0.0, gz)
            nz = float(np.linalg.norm(gz))
            if nz == 0:
                break
            for _ in range(5):
                q = np.clip(p + t * span * gz / nz, lo, hi)
                fq, eq, dq = ratio(q)
                if fq > f:
                    p, f, e, d = q, fq, eq, dq
                    t *= 1.5
                    break
                t *= 0.5
            else:
                break
        per_start.append(float(f))
        if f > best:
            best, best_p = float(f), p.copy()
    logger.debug("gradient ascent: best ratio %.4g at %s", best, best_p)
    return best, best_p, per_start
