r"""One storage function for many loops: a common bounded-real LMI (cvxpy, optional extra ``lmi``).

For loops :math:`(A_i, B_i, C_i, D_i)` of the margin (:func:`~hyperno.verify.margin._margin.
loop_matrices`: the same state coordinates :math:`q = (u_1..u_N, m_0..m_{N-1})` on one grid) a
common storage function :math:`V = q^T P q` with

.. math::

    P \succ 0, \qquad \begin{pmatrix} A_i^T P + P A_i & P B_i & C_i^T \\ B_i^T P & -\gamma I &
        D_i^T \\ C_i & D_i & -\gamma I \end{pmatrix} \prec 0 \quad \text{for every } i

makes every loop's transfer :math:`\|h_i\|_\infty < \gamma` *with one* :math:`V`, so the loop
stays stable for any gain error with :math:`\sup_t \|e(t)\| < \delta_{common} = 1/\gamma`
while its parameters switch arbitrarily among the sample points (and, the LMI being affine in
:math:`(A, B, C, D)` for a fixed :math:`P`, among every convex combination of their matrices).

**Solved in the** :math:`\gamma^2` **form.** The Schur complement of the :math:`-\gamma I`
output block, divided by :math:`\gamma`, with :math:`\tilde P = P/\gamma` and
:math:`\nu = 1/\gamma^2`, is

.. math::

    \begin{pmatrix} A_i^T \tilde P + \tilde P A_i + \nu C_i^T C_i & \tilde P B_i + \nu C_i^T D_i
        \\ \cdot & -1 + \nu D_i^T D_i \end{pmatrix} \preceq -\epsilon I,

affine in :math:`(\tilde P, \nu)`, of size :math:`2N + 1` instead of :math:`4N + 3`; maximize
:math:`\nu`. (:math:`P \succ 0` follows from the top-left block and a Hurwitz :math:`A_i`; it is
checked, not imposed.) Measured at N = 20 on one loop: 1.3 s (Clarabel) against 10 s for the
:math:`\gamma`-form.

**Checked in float64, not taken from the solver.** The returned :math:`P = \gamma \tilde P` is
put into the :math:`\gamma`-form LMI above; ``verified`` means its largest eigenvalue over the
loops is below minus a rounding bound and :math:`\lambda_{\min}(P)` above one (the bound:
:math:`m\,u\,(\|M\|_F + 2\||A|^T|P|\|_F + 2\||P||B|\|_F)` with :math:`m` the LMI's size,
:math:`u` the unit round-off).

**Infeasibility, proved by the hull.** Since the LMI is affine in :math:`A` for a fixed
:math:`P`, a common :math:`P` makes every convex combination :math:`A_\alpha = \alpha A_i + (1 -
\alpha) A_j` Hurwitz (its top-left block is a Lyapunov inequality for :math:`A_\alpha`). So one
mixture with an eigenvalue :math:`\lambda`, :math:`\mathrm{Re}\,\lambda > 0`, proves that no
common :math:`P` exists *for any* :math:`\gamma` (the dual certificate is :math:`Z = \mathrm{Re}
(v v^*)` of its eigenvector: :math:`A_\alpha Z + Z A_\alpha^T = 2\,\mathrm{Re}\,\lambda\, Z
\succeq 0`). :func:`hull_obstruction` scans the pairs' mixtures; the eigenvalue counts when
:math:`\mathrm{Re}\,\lambda` exceeds its first-order rounding bound :math:`\kappa\, n\, u\,
\|A_\alpha\|_F` (:math:`\kappa` its condition number). Stable mixtures still bound
:math:`\gamma` from below by their :math:`\|h_\alpha\|_\infty`: ``delta_upper``.

**Stronger: the switched loop itself.** :func:`switching_growth` computes the monodromy
:math:`\Phi = e^{(1-d)T A_j} e^{d T A_i}` of switching periodically between two loops (exact
gains, no gain error). :math:`\rho(\Phi) > 1` is a parameter path inside the set along which
the loop grows: then no storage function of any form certifies arbitrary variation, and no
positive common margin exists (fast switching with duty :math:`\alpha` tends to the mixture
:math:`A_\alpha`, so an unstable mixture is the limit :math:`T \to 0` of this test).
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from hyperno._validation import (
    ParameterError,
    check_choice,
    check_int,
    check_positive,
    require_extra,
)

from ._hinf import hinf_norm
from ._margin import _loop_gains, loop_matrices

logger = logging.getLogger(__name__)

__all__ = ["CommonMargin", "HullObstruction", "Switching", "bounded_real_lmi", "common_margin",
           "hull_obstruction", "loop_set_matrices", "switching_growth"]

Loop = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]

_U = float(np.finfo(float).eps) / 2.0
SOLVERS = ("CLARABEL", "SCS")


@dataclass(frozen=True, kw_only=True)
class HullObstruction:
    r"""The worst mixture :math:`A_\alpha = \alpha A_i + (1 - \alpha) A_j` of two loops found by
    :func:`hull_obstruction`.

    Attributes
    ----------
    pair : (int, int)
        Indices ``(i, j)`` of the two loops.
    alpha : float
        The weight of loop ``i``.
    eigenvalue : complex
        The eigenvalue of :math:`A_\alpha` of largest real part (1/s).
    condition : float
        Its condition number :math:`1/|w^* v|` (unit left/right eigenvectors).
    rounding : float
        First-order bound on its float64 error, :math:`\kappa\, n\, u\, \|A_\alpha\|_F`.
    proves_infeasible : bool
        ``eigenvalue.real > rounding``: no common :math:`P` exists, for any :math:`\gamma`.
    delta_upper : float
        :math:`1/\max \|h_\alpha\|_\infty` over the scanned stable mixtures and the loops
        themselves: every common :math:`P` has :math:`1/\gamma <` this (0 when
        ``proves_infeasible``, NaN when not computed).
    mixtures : int
        Mixtures scanned.
    """

    pair: tuple[int, int]
    alpha: float
    eigenvalue: complex
    condition: float
    rounding: float
    proves_infeasible: bool
    delta_upper: float
    mixtures: int

    def __str__(self) -> str:
        i, j = self.pair
        if self.proves_infeasible:
            return (f"{self.alpha:.3g} A_{i} + {1 - self.alpha:.3g} A_{j} has the eigenvalue "
                    f"{self.eigenvalue.real:+.4g}{self.eigenvalue.imag:+.4g}i (rounding bound "
                    f"{self.rounding:.2g}): no common P, for any gamma (proved, floating point)")
        s = (f"all {self.mixtures} scanned mixtures Hurwitz (largest real part "
             f"{self.eigenvalue.real:.4g} at {self.alpha:.3g} A_{i} + {1 - self.alpha:.3g} A_{j})")
        if math.isfinite(self.delta_upper):
            s += f"; delta_common < {self.delta_upper:.4g} (their H-infinity norms)"
        return s


@dataclass(frozen=True, kw_only=True)
class CommonMargin:
    r"""Result of :func:`common_margin`.

    Attributes
    ----------
    delta_common : float
        :math:`1/\gamma` of the solved LMI; 0 when none was found or it failed its check.
    status : str
        ``"verified"``, ``"infeasible"`` (proved by the hull), ``"unstable switching"`` (a
        periodic switching between two loops grows: no storage function of any form),
        ``"unverified"`` (the solver's
        answer failed the float64 check) or the solver's status / error.
    points : int
        Loops.
    N : int
    max_eig : float
        Largest eigenvalue of the :math:`\gamma`-form LMI over the loops at the returned
        :math:`P` (float64; NaN without a solution).
    min_eig_P : float
        :math:`\lambda_{\min}(P)` (NaN without a solution).
    rounding : float
        The rounding bound the check compares against.
    verified : bool
        ``max_eig < -rounding`` and ``min_eig_P > rounding``: the LMI holds, floating point.
    P : ndarray or None
        The storage matrix, shape (2N, 2N), in the loops' own coordinates (:math:`\gamma`-form).
    hull : HullObstruction or None
        The mixture scan (None when not run).
    seconds : float
        Solver time (wall).
    solver : str
    """

    delta_common: float
    status: str
    points: int
    N: int
    max_eig: float
    min_eig_P: float = float("nan")
    rounding: float = float("nan")
    verified: bool = False
    P: NDArray[np.float64] | None = None
    hull: HullObstruction | None = None
    switching: Switching | None = None
    """The periodic-switching scan (None when not run)."""
    seconds: float = 0.0
    solver: str = "CLARABEL"
    refined: bool = False
    """The answer is the second solve, in the first answer's coordinates."""

    def __str__(self) -> str:
        head = f"CommonMargin(N={self.N}, {self.points} loops): "
        if self.status == "infeasible":
            return head + f"no common storage function: {self.hull}"
        if self.status == "unstable switching":
            return head + (f"no storage function of any form, no common margin: {self.switching}"
                           " (proved, floating point)")
        if not self.verified:
            return head + (f"no verified common storage function (solver {self.solver}: "
                           f"{self.status}, {self.seconds:.3g} s); unsolved, neither "
                           "established nor refuted")
        s = (head + f"delta_common = {self.delta_common:.4g} (P verified in float64: LMI max "
             f"eigenvalue {self.max_eig:.2g} < -{self.rounding:.1g}, lambda_min(P) = "
             f"{self.min_eig_P:.2g}; {self.solver}, {self.seconds:.3g} s); valid for parameters "
             "switching among the sample points and their matrices' convex hull, not between")
        for part in (self.hull, self.switching):
            if part is not None:
                s += f"; {part}"
        return s


@dataclass(frozen=True, kw_only=True)
class Switching:
    r"""The fastest-growing periodic switching found by :func:`switching_growth`: loop ``i`` for
    ``duty * period`` seconds, then loop ``j`` for the rest, repeated, with exact gains and no
    gain error.

    Attributes
    ----------
    pair : (int, int)
    period : float
        Seconds.
    duty : float
    rate : float
        :math:`\ln \rho(\Phi) / T` (1/s) of the monodromy
        :math:`\Phi = e^{(1 - d) T A_j} e^{d T A_i}`: > 0 means the switched loop grows.
    rho : float
        :math:`\rho(\Phi)`.
    rounding : float
        First-order bound on the float64 error of :math:`\rho`: its condition number times
        :math:`(n\,u + 10^{-12})\,\|\Phi\|_F`, where :math:`10^{-12}` is an *assumed* relative
        error of scipy's ``expm`` (its backward error is of order :math:`u`; not a proved
        forward bound; the refutations in the docs have :math:`\rho - 1 \ge 0.28`, far above
        it).
    unstable : bool
        ``rho - 1 > rounding``: this switching signal destabilizes the loop, so no storage
        function of any form (quadratic or not) exists for arbitrary variation among the loops,
        and no positive common margin.
    scanned : int
    """

    pair: tuple[int, int]
    period: float
    duty: float
    rate: float
    rho: float
    rounding: float
    unstable: bool
    scanned: int

    def __str__(self) -> str:
        i, j = self.pair
        word = "UNSTABLE" if self.unstable else "stable"
        return (f"switching loop {i} ({self.duty:.3g} of {self.period:.3g} s) and loop {j}, "
                f"periodically: monodromy spectral radius {self.rho:.6g}, growth rate "
                f"{self.rate:+.4g} 1/s ({word}; {self.scanned} signals scanned)")


def switching_growth(mats: list[Loop], *, periods: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0,
                                                                        1.5, 2.0),
                     duties: tuple[float, ...] = (0.25, 0.5, 0.75)) -> Switching:
    """The largest growth rate of periodic switching between two loops (exact gains), over
    every pair of ``mats`` and the given periods (s) and duty fractions."""
    best: tuple[float, int, int, float, float, NDArray] | None = None
    count = 0
    # (i, j, d) and (j, i, 1 - d) have similar monodromies: pairs once, duties as given
    for i, j in itertools.combinations(range(len(mats)), 2):
        for T in periods:
            for d in duties:
                Phi = sla.expm((1 - d) * T * mats[j][0]) @ sla.expm(d * T * mats[i][0])
                rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
                count += 1
                if best is None or math.log(rho) / T > best[0]:
                    best = (math.log(rho) / T, i, j, float(T), float(d), Phi)
    if best is None:
        raise ParameterError(name="mats", value=len(mats), allowed="at least two loops")
    rate, i, j, T, d, Phi = best
    w, vl, vr = sla.eig(Phi, left=True, right=True)
    k = int(np.argmax(np.abs(w)))
    kappa = 1.0 / max(abs(np.vdot(vl[:, k], vr[:, k])), 1e-300)
    rho = float(abs(w[k]))
    rounding = kappa * (Phi.shape[0] * _U + 1e-12) * float(np.linalg.norm(Phi))
    return Switching(pair=(i, j), period=T, duty=d, rate=rate, rho=rho,
                     rounding=float(rounding), unstable=bool(rho - 1.0 > rounding),
                     scanned=count)


def loop_set_matrices(plants: list, N: int, *, scheme: str = "upwind2") -> list[Loop]:
    """``(A, B, C, D)`` of the exact-gain loop of each plant on ``N`` intervals."""
    out = []
    for pl in plants:
        Ku, Km = _loop_gains(pl, N, None)
        out.append(loop_matrices(pl, Ku.size - 1, scheme, Ku, Km))
    return out


def bounded_real_lmi(P: NDArray, gamma: float, A: NDArray, B: NDArray, C: NDArray, D: NDArray
                     ) -> NDArray[np.float64]:
    r"""The :math:`\gamma`-form bounded-real matrix of the module text, shape (n+1+p, n+1+p)."""
    p, m = C.shape[0], B.shape[1]
    return np.block([[A.T @ P + P @ A, P @ B, C.T], [B.T @ P, -gamma * np.eye(m), D.T],
                     [C, D, -gamma * np.eye(p)]])


def _check(P: NDArray, gamma: float, mats: list[Loop]) -> tuple[float, float, float]:
    """``(max_eig, min_eig_P, rounding)`` of the float64 check."""
    P = 0.5 * (P + P.T)
    worst, bound = -math.inf, 0.0
    for A, B, C, D in mats:
        M = bounded_real_lmi(P, gamma, A, B, C, D)
        M = 0.5 * (M + M.T)
        worst = max(worst, float(np.linalg.eigvalsh(M)[-1]))
        form = 2 * np.linalg.norm(np.abs(A).T @ np.abs(P)) + 2 * np.linalg.norm(
            np.abs(P) @ np.abs(B))
        bound = max(bound, M.shape[0] * _U * (np.linalg.norm(M) + form))
    pmin = float(np.linalg.eigvalsh(P)[0])
    return worst, pmin, max(bound, P.shape[0] * _U * float(np.linalg.norm(P)))


def hull_obstruction(mats: list[Loop], *, alphas: int = 19, hinf: bool = True
                     ) -> HullObstruction:
    r"""Scan the mixtures :math:`\alpha A_i + (1 - \alpha) A_j` of every pair of loops.

    Parameters
    ----------
    mats : list of (A, B, C, D)
        Loops on one grid (:func:`loop_set_matrices`), at least one.
    alphas : int
        Interior weights per pair, :math:`\alpha = k/(alphas + 1)`.
    hinf : bool
        Also bound :math:`\gamma` from below by the stable mixtures' (and the loops')
        H-infinity norms (one Boyd-Balakrishnan run each).

    Returns
    -------
    HullObstruction
    """
    alphas = check_int("alphas", alphas, low=1)
    ws = np.arange(1, alphas + 1) / (alphas + 1)
    best: tuple[float, complex, int, int, float, NDArray] | None = None
    stable: list[tuple[int, int, float]] = []
    for i, j in itertools.combinations(range(len(mats)), 2):
        for a in ws:
            A = a * mats[i][0] + (1 - a) * mats[j][0]
            lam = np.linalg.eigvals(A)
            k = int(np.argmax(lam.real))
            if best is None or lam[k].real > best[0]:
                best = (float(lam[k].real), complex(lam[k]), i, j, float(a), A)
            if lam[k].real < 0:
                stable.append((i, j, float(a)))
    count = len(ws) * len(mats) * (len(mats) - 1) // 2
    gmax = 0.0
    if hinf and (best is None or best[0] < 0):  # only worth it while no obstruction is found
        gmax = max(hinf_norm(*m).gamma for m in mats)
        for i, j, a in stable:
            mix = [a * x + (1 - a) * y for x, y in zip(mats[i], mats[j], strict=True)]
            gmax = max(gmax, hinf_norm(*mix).gamma)
    if best is None:  # one loop: its own spectrum
        A = mats[0][0]
        lam = np.linalg.eigvals(A)
        k = int(np.argmax(lam.real))
        best = (float(lam[k].real), complex(lam[k]), 0, 0, 1.0, A)
    _, lam_k, i, j, a, A = best
    # condition number of that eigenvalue from unit left and right eigenvectors
    w, vl, vr = sla.eig(A, left=True, right=True)
    k = int(np.argmin(np.abs(w - lam_k)))
    kappa = 1.0 / max(abs(np.vdot(vl[:, k], vr[:, k])), 1e-300)
    rounding = kappa * A.shape[0] * _U * float(np.linalg.norm(A))
    proves = lam_k.real > rounding
    return HullObstruction(pair=(i, j), alpha=a, eigenvalue=lam_k, condition=float(kappa),
                           rounding=float(rounding), proves_infeasible=bool(proves),
                           delta_upper=(0.0 if proves else float("nan") if gmax == 0
                                        else 1.0 / gmax),
                           mixtures=count)


def common_margin(plants: list, N: int, *, scheme: str = "upwind2", eps: float = 1e-7,
                  solver: str = "CLARABEL", hull: bool = True, hull_alphas: int = 9,
                  mats: list[Loop] | None = None, refine: bool = True,
                  switching: bool = True) -> CommonMargin:
    r"""The common-storage margin of the exact-gain loops of ``plants`` on ``N`` intervals.

    Parameters
    ----------
    plants : list of Plant2x2
        The sample points (at least one); ignored when ``mats`` is given.
    N : int
        Grid intervals (each loop 2N states).
    scheme : {"upwind2", "upwind1"}
    eps : float
        Strictness of the solved LMI (:math:`\preceq -\epsilon I` in the :math:`\gamma^2` form).
    solver : {"CLARABEL", "SCS"}
    hull : bool
        Scan the pairs' mixtures first (:func:`hull_obstruction`); an unstable one proves the
        LMI infeasible and the SDP is skipped.
    hull_alphas : int
        Weights per pair in that scan.
    mats : list of (A, B, C, D), optional
        The loops' matrices directly (any single-input system with Hurwitz A, same n).
    switching : bool
        When the hull passes, scan periodic switching between pairs (:func:`switching_growth`,
        default periods and duties); a growing one is a refutation and the SDP is skipped.
    refine : bool
        Solve once more in the coordinates
        :math:`z = \tilde P_1^{1/2} q` of that answer (where it is the identity, so ``eps`` is
        relative to it); the larger verified answer is returned.

    Returns
    -------
    CommonMargin
        ``status == "verified"`` with ``delta_common > 0`` only when the returned ``P`` passed
        the float64 check.

    Raises
    ------
    MissingExtraError
        When the SDP is to be solved and cvxpy or the solver is not installed (the extra
        ``lmi``): up front when ``hull`` and ``switching`` are both off, otherwise once the
        scans (which need no cvxpy) have not refuted the set.
    """
    eps = check_positive("eps", eps)
    solver = check_choice("solver", solver, SOLVERS)
    if not (hull or switching):
        _require_lmi(solver)  # the SDP is certain: before any work
    if mats is None:
        if not plants:
            raise ParameterError(name="plants", value=plants, allowed="at least one plant")
        mats = loop_set_matrices(plants, N, scheme=scheme)
    elif not mats:
        raise ParameterError(name="mats", value=mats, allowed="at least one loop")
    points = len(mats)
    obstruction = None
    if hull:
        obstruction = hull_obstruction(mats, alphas=hull_alphas)
        logger.info("hull scan: %s", obstruction)
        if obstruction.proves_infeasible:
            return CommonMargin(delta_common=0.0, status="infeasible", points=points, N=N,
                                max_eig=float("nan"), hull=obstruction, solver=solver)
    sw = switching_growth(mats) if switching and points > 1 else None
    if sw is not None and sw.unstable:
        logger.info("switching scan: %s", sw)
        return CommonMargin(delta_common=0.0, status="unstable switching", points=points, N=N,
                            max_eig=float("nan"), hull=obstruction, switching=sw,
                            solver=solver)
    _require_lmi(solver)  # one line naming the extra, not a ModuleNotFoundError mid-solve
    scale = 1.0  # (outputs divided by the largest loop norm made Clarabel fail at N = 10)
    t0 = time.perf_counter()
    result = _solve(mats, None, scale, eps, solver)
    best = _result(result, mats, points, N, obstruction, solver, time.perf_counter() - t0)
    best = replace(best, switching=sw)
    if refine and result[1] is not None:
        # again in the coordinates in which the first answer is the identity: there eps is
        # relative to it (measured: paper-2x2 at N = 10, 0.93 delta_c first, 1.0000 second)
        w, V = np.linalg.eigh(result[1])
        w = np.maximum(w, 1e-12 * float(np.max(np.abs(w))))
        T = (V / np.sqrt(w), V * np.sqrt(w))
        second = _result(_solve(mats, T, scale, eps, solver), mats, points, N, obstruction,
                         solver, time.perf_counter() - t0, refined=True)
        if second.verified and second.delta_common >= best.delta_common:
            best = replace(second, switching=sw)
    logger.info("%s", best)
    return best


def _require_lmi(solver: str) -> None:
    """cvxpy and ``solver``'s package importable, or :class:`MissingExtraError` (extra lmi)."""
    require_extra("lmi", "cvxpy", solver.lower(), what=f"common_margin (solver {solver})")


def _solve(mats: list[Loop], T: tuple[NDArray, NDArray] | None, scale: float, eps: float,
           solver: str) -> tuple[str, NDArray | None, float]:
    r"""Maximize :math:`\nu` in the :math:`\gamma^2` form, in coordinates :math:`q = T z`
    (``T = (T, T^{-1})``, default identity) with outputs divided by ``scale``; returns
    ``(status, P~ in the loops' coordinates, nu)``."""
    import cvxpy as cp

    n = mats[0][0].shape[0]
    Pz = cp.Variable((n, n), symmetric=True)
    nu = cp.Variable()
    cons = []
    for A, B, C, D in mats:
        if T is not None:
            A, B, C = T[1].T @ A @ T[0], T[1].T @ B, C @ T[0]
        C, D = C / scale, D / scale
        M = cp.bmat([[A.T @ Pz + Pz @ A + nu * (C.T @ C), Pz @ B + nu * (C.T @ D)],
                     [B.T @ Pz + nu * (D.T @ C), -np.eye(B.shape[1]) + nu * (D.T @ D)]])
        cons.append(0.5 * (M + M.T) << -eps * np.eye(n + B.shape[1]))
    prob = cp.Problem(cp.Maximize(nu), cons)
    try:
        prob.solve(solver=solver)
    except cp.error.SolverError as exc:
        return f"solver error: {exc}", None, 0.0
    if (prob.status not in ("optimal", "optimal_inaccurate") or nu.value is None
            or not float(nu.value) > 0):
        return str(prob.status), None, 0.0
    Pt = Pz.value if T is None else T[1] @ Pz.value @ T[1].T
    return str(prob.status), 0.5 * (Pt + Pt.T), float(nu.value) / scale ** 2


def _result(solved: tuple[str, NDArray | None, float], mats: list[Loop], points: int, N: int,
            obstruction: HullObstruction | None, solver: str, seconds: float,
            refined: bool = False) -> CommonMargin:
    status, Pt, nu = solved
    if Pt is None:
        return CommonMargin(delta_common=0.0, status=status, points=points, N=N,
                            max_eig=float("nan"), hull=obstruction, solver=solver,
                            seconds=seconds, refined=refined)
    gamma = 1.0 / math.sqrt(nu)
    P = gamma * Pt
    worst, pmin, rounding = _check(P, gamma, mats)
    ok = worst < -rounding and pmin > rounding
    return CommonMargin(delta_common=1.0 / gamma if ok else 0.0,
                        status="verified" if ok else "unverified", points=points, N=N,
                        max_eig=worst, min_eig_P=pmin, rounding=rounding, verified=bool(ok),
                        P=P, hull=obstruction, seconds=seconds, solver=solver, refined=refined)
