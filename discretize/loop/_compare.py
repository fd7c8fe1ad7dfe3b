r"""Comparisons of two closed loops: the gain error of a network along its run, and the paper's
Table 2 "MSE %" between two ARZ loops (used by ``hyperno simulate --controller adaptive-no``,
``hyperno reproduce`` and ``benchmarks/table2.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

NORM_FLOOR = 1e-2
"""The relative gain error divides by ``max(||K||, NORM_FLOOR * median ||K||)`` (median over
the run), as the training loss does: the zero estimates at t = 0 have zero exact gains."""


def gain_errors_along(loop: Any, net: Any, exact: Any) -> dict[str, NDArray[np.float64]]:
    """Relative and absolute gain errors of the network at each recorded time of its loop,
    and which recorded estimates are out of distribution.

    Parameters
    ----------
    loop : SimulationResult
        The network's run (``c_hat`` (n_t, 4, N+1), ``r_hat``, and the gains used ``Ku1``,
        ``Km1``).
    net : NetworkKernels
    exact : ExactKernels

    Returns
    -------
    dict
        ``t``; ``rel`` and ``abs`` (n_t,): relative (Euclidean over both kernels, the norm floored
        at :data:`NORM_FLOOR` times its median over the run) and sup errors;
        ``ood`` (n_t,) bool.
    """
    num, den, ab, ood = [], [], [], []
    for c, r, ku, km in zip(loop.c_hat, loop.r_hat, loop.Ku1, loop.Km1, strict=True):
        eu, em = exact.gains(c, float(r))
        ref = np.concatenate([eu, em])
        d = np.concatenate([ku, km]) - ref
        num.append(np.linalg.norm(d))
        den.append(np.linalg.norm(ref))
        ab.append(np.abs(d).max())
        ood.append(net.is_out_of_distribution(c, float(r)))
    den_a = np.array(den)
    floor = max(NORM_FLOOR * float(np.median(den_a)), 1e-300)
    return {"t": loop.t, "rel": np.array(num) / np.maximum(den_a, floor), "abs": np.array(ab),
            "ood": np.array(ood)}


def loop_mse_percent(run: Any, ref: Any, arz: Any) -> dict[str, float]:
    r"""The paper's Table 2 "MSE %" of density and speed between two ARZ closed loops.

    With :math:`q` one of :math:`\rho, v` on the cells :math:`x_k` and the recorded times
    :math:`t_n` of both runs (which must share them),

    .. math::

        \mathrm{MSE}\%(q) = 100\, \frac{\sum_{n,k} (q_{NO}(x_k, t_n) - q(x_k, t_n))^2}
                                     {\sum_{n,k} q(x_k, t_n)^2},

    the mean square difference relative to the mean square of the reference loop ``ref`` (the
    square of the relative :math:`L^2` error of the paper's ARZ state figure, in percent); the
    reference loop against itself is 0 by definition. Because :math:`\rho, v` stay near
    :math:`\rho^*, v^*`, this is small even for a controller that does nothing, so the stricter
    ``*_dev`` variants divide instead by the reference loop's squared deviation from
    equilibrium, :math:`\sum_{n,k} (q - q^*)^2`.

    Parameters
    ----------
    run, ref : ARZResult
        The compared loop (the network's) and the reference (the exact-kernel loop), with equal
        ``t`` (n_t,) and ``rho``, ``v`` (n_t, M) in veh/m and m/s.
    arz : ARZ
        The model (its equilibrium ``rho_star``, ``v_star``).

    Returns
    -------
    dict
        ``rho``, ``v`` (percent, as in the paper's table) and ``rho_dev``, ``v_dev`` (percent of
        the reference loop's deviation from equilibrium).
    """
    from hyperno._validation import ParameterError

    if run.rho.shape != ref.rho.shape or not np.array_equal(run.t, ref.t):
        raise ParameterError(f"the two ARZ runs must share their recorded times and cells; got "
                             f"rho of shapes {run.rho.shape} and {ref.rho.shape}, t ending at "
                             f"{run.t[-1]:g} s and {ref.t[-1]:g} s (run both with the same T, dt, "
                             "N and record_every).", name="run", value=run.rho.shape,
                             allowed=f"shape {ref.rho.shape}, the same times")
    out = {}
    for name, star in (("rho", arz.rho_star), ("v", arz.v_star)):
        a, b = getattr(run, name), getattr(ref, name)
        err = float(np.sum((a - b) ** 2))
        out[name] = 100.0 * err / float(np.sum(b ** 2))
        out[f"{name}_dev"] = 100.0 * err / max(float(np.sum((b - star) ** 2)), 1e-300)
    return out
