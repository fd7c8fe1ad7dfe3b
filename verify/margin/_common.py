r"""One storage function for many loops: a common bounded-real LMI (cvxpy, optional extra).

For loops :math:`(A_i, B_i, C_i, D_i)` of the margin (:func:`~hyperno.verify.margin._margin.
loop_matrices`, the same state coordinates on one grid) find one :math:`P \succ 0` and the
smallest :math:`\gamma` with

.. math::

    \begin{pmatrix} A_i^T P + P A_i & P B_i & C_i^T \\ B_i^T P & -\gamma I & D_i^T \\
        C_i & D_i & -\gamma I \end{pmatrix} \preceq -\epsilon I \quad \text{for every } i.

Then :math:`V = q^T P q` is a storage function of every loop at once, so the loop stays stable
for any gain error with :math:`\sup_t \|e(t)\| < \delta_{common} = 1/\gamma` *while its
parameters move arbitrarily among the sample points*. Between the samples nothing is claimed
(the variation margin of the issue is not computed), and the solver's answer is checked a
posteriori only through its own residuals: a numerical result, not a proof.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._margin import _loop_gains, loop_matrices


@dataclass(frozen=True, kw_only=True)
class CommonMargin:
    """Result of :func:`common_margin`."""

    delta_common: float
    """1/gamma of the common LMI (0 if infeasible)."""
    status: str
    points: int
    N: int
    max_eig: float
    """Largest eigenvalue of the LMI blocks at the solution (should be <= -eps)."""

    def __str__(self) -> str:
        return (f"CommonMargin(N={self.N}, {self.points} loops): delta_common = "
                f"{self.delta_common:.4g} (solver status {self.status}; LMI max eigenvalue "
                f"{self.max_eig:.2g}; valid for parameters moving among the sample points only, "
                "a numerical result)")


def common_margin(plants: list, N: int, *, scheme: str = "upwind2", eps: float = 1e-6,
                  solver: str = "CLARABEL") -> CommonMargin:
    """The common-storage margin of the exact-gain loops of ``plants`` on ``N`` intervals."""
    import cvxpy as cp

    mats = []
    for pl in plants:
        Ku, Km = _loop_gains(pl, N, None)
        mats.append(loop_matrices(pl, N, scheme, Ku, Km))
    n = mats[0][0].shape[0]
    p = mats[0][2].shape[0]
    P = cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    cons = [P >> eps * np.eye(n)]
    blocks = []
    for A, B, C, D in mats:
        M = cp.bmat([[A.T @ P + P @ A, P @ B, C.T],
                     [B.T @ P, -g * np.eye(1), D.T],
                     [C, D, -g * np.eye(p)]])
        blocks.append(M)
        cons.append((M + M.T) / 2 << -eps * np.eye(n + 1 + p))
    prob = cp.Problem(cp.Minimize(g), cons)
    try:
        prob.solve(solver=solver)
    except cp.error.SolverError as exc:
        return CommonMargin(delta_common=0.0, status=f"solver error: {exc}", points=len(plants),
                            N=N, max_eig=float("nan"))
    if prob.status not in ("optimal", "optimal_inaccurate") or g.value is None:
        return CommonMargin(delta_common=0.0, status=prob.status, points=len(plants), N=N,
                            max_eig=float("nan"))
    worst = max(float(np.max(np.linalg.eigvalsh(0.5 * (b.value + b.value.T)))) for b in blocks)
    return CommonMargin(delta_common=1.0 / float(g.value), status=prob.status,
                        points=len(plants), N=N, max_eig=worst)
