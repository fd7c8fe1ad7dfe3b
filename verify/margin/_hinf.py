r"""The H-infinity norm of a state-space system by the Boyd-Balakrishnan iteration.

python-control's ``linfnorm`` needs slycot (SLICOT's ``ab13dd``), which is not a dependency of
hyperno; its slycot-free ``norm(sys, inf)`` is a plain bisection with a fixed ``np.isclose``
test for imaginary eigenvalues. So the iteration is written here with numpy/scipy: the
Hamiltonian

.. math::

    H(\gamma) = \begin{pmatrix} A + B R^{-1} D^T C & B R^{-1} B^T \\
        -C^T (I + D R^{-1} D^T) C & -(A + B R^{-1} D^T C)^T \end{pmatrix}, \qquad
    R = \gamma^2 I - D^T D,

has an eigenvalue :math:`i\omega` exactly when :math:`\gamma` is a singular value of
:math:`G(i\omega) = C (i\omega I - A)^{-1} B + D` (for :math:`\gamma > \sigma_{\max}(D)`, A
without imaginary-axis eigenvalues). The iteration raises a lower bound (a value of
:math:`\sigma_{\max}(G(i\omega))` actually attained) to the midpoints of the frequency intervals
where :math:`\sigma_{\max} > \gamma`; it converges quadratically to the global peak. The
*certificate* is the same test at :math:`\gamma (1 + \mathrm{tol})`: no eigenvalue on the
imaginary axis there means :math:`\|G\|_\infty < \gamma (1 + \mathrm{tol})`, up to the floating
point of one eigenvalue computation (the threshold for "on the axis" is stated below).
Discrete-time systems go through the bilinear map :math:`z = (1 + s)/(1 - s)`, which keeps the
norm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

#: An eigenvalue ``l`` of the Hamiltonian counts as on the imaginary axis when
#: ``|Re l| <= AXIS_TOL * (1 + |l|)``.
AXIS_TOL = 1e-7


@dataclass(frozen=True, kw_only=True)
class HinfResult:
    """The peak of :math:`\\sigma_{\\max}(G(i\\omega))` and its certificate."""

    gamma: float
    """Attained lower bound: :math:`\\sigma_{\\max}(G(i\\omega_{peak}))`."""
    omega_peak: float
    """Frequency of the best lower bound (rad/s; :math:`\\infty` when it is
    :math:`\\sigma_{\\max}(D)`)."""
    gamma_upper: float
    """:math:`\\gamma (1 + tol)`, the value the Hamiltonian test was run at."""
    certified: bool
    """``True``: :math:`H(\\gamma_{upper})` has no imaginary-axis eigenvalue, so
    :math:`\\|G\\|_\\infty < \\gamma_{upper}`."""
    iterations: int


def sigma_max(A: NDArray, B: NDArray, C: NDArray, D: NDArray, omega: float) -> float:
    """:math:`\\sigma_{\\max}(C (i\\omega I - A)^{-1} B + D)` by one dense solve."""
    n = A.shape[0]
    G = C @ np.linalg.solve(1j * omega * np.eye(n) - A, B.astype(complex)) + D
    return float(np.linalg.norm(G, 2))


def _hamiltonian(A: NDArray, B: NDArray, CtC: NDArray, DtC: NDArray, DtD: NDArray,
                 gamma: float) -> NDArray:
    m = B.shape[1]
    Rinv = np.linalg.inv(gamma ** 2 * np.eye(m) - DtD)
    Ah = A + B @ Rinv @ DtC
    lower = -(CtC + DtC.T @ Rinv @ DtC)
    return np.block([[Ah, B @ Rinv @ B.T], [lower, -Ah.T]])


def _axis_frequencies(H: NDArray) -> NDArray[np.float64]:
    ev = sla.eigvals(H, overwrite_a=True, check_finite=False)
    on = np.abs(ev.real) <= AXIS_TOL * (1.0 + np.abs(ev))
    return np.unique(np.round(np.abs(ev[on].imag), 12))


def _modal_sigmas(A: NDArray, B: NDArray, C: NDArray, D: NDArray, omegas: NDArray,
                  modal: tuple[NDArray, NDArray] | None = None) -> NDArray[np.float64]:
    r""":math:`\sigma_{\max}(G(i\omega))` at many frequencies through the eigenvectors of A
    (cheap; its rounding grows with their condition number, so only for choosing seeds)."""
    lam, V = np.linalg.eig(A) if modal is None else modal
    # an ill-conditioned eigenbasis (transport with small gains is nearly defective) overflows
    # here: such values only lose their place as seeds (set to 0), they certify nothing
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        CV = C @ V
        VB = np.linalg.solve(V, B.astype(complex))
        R = VB[None, :, :] / (1j * omegas[:, None, None] - lam[None, :, None])  # (K, n, m)
        G = CV @ R + D                                                          # (K, p, m)
        if not np.all(np.isfinite(G)):
            G = np.where(np.isfinite(G), G, 0.0)
        if G.shape[2] == 1:
            out = np.sqrt(np.sum(np.abs(G[:, :, 0]) ** 2, axis=1))
        else:
            out = np.linalg.svd(G, compute_uv=False)[:, 0]
    return np.where(np.isfinite(out), out, 0.0)


def seed_grid(lam: NDArray) -> NDArray[np.float64]:
    """The seed sweep's frequencies (rad/s) for a system with eigenvalues ``lam``: 0, their
    imaginary parts and a log grid."""
    wmax = max(10.0, 2.0 * float(np.max(np.abs(lam.imag))))
    return np.unique(np.concatenate([[0.0], np.abs(lam.imag), np.geomspace(1e-3, wmax, 200)]))


def hinf_norm(A: NDArray, B: NDArray, C: NDArray, D: NDArray, *, tol: float = 1e-3,
              max_iter: int = 50, seeds: int = 4,
              modal: tuple[NDArray, NDArray] | None = None,
              seed_omegas: NDArray | None = None) -> HinfResult:
    r""":math:`\|G\|_\infty` of a continuous-time system with Hurwitz ``A``, to a relative
    ``tol``, certified.

    The lower bound starts from the largest of :math:`\sigma_{\max}(D)` and dense evaluations
    at the ``seeds`` best frequencies of a modal sweep (0, the eigenvalues' imaginary parts and a
    log grid); each iteration runs the Hamiltonian test at :math:`\gamma (1 + tol)`: no
    imaginary-axis eigenvalue ends it (certified), else :math:`\gamma` rises to the largest
    dense evaluation at the midpoints of the crossing frequencies.

    Parameters
    ----------
    A, B, C, D : ndarrays, shapes (n, n), (n, m), (p, n), (p, m)
    tol : float
        Relative slack: the result satisfies
        :math:`\gamma \le \|G\|_\infty < \gamma (1 + tol)` when ``certified``.
    max_iter : int
    seeds : int
    modal : (eigenvalues, eigenvectors) of A, optional
        Reused if given (for the seeds only).
    seed_omegas : ndarray, optional
        Frequencies (rad/s) to start from instead of the modal sweep's best (a caller that
        sweeps many channels of one system at once chooses them); only the lower bound's start
        depends on them, not the certificate.

    Returns
    -------
    HinfResult
    """
    A, B, C, D = (np.asarray(z, dtype=float) for z in (A, B, C, D))
    CtC, DtC, DtD = C.T @ C, D.T @ C, D.T @ D
    if seed_omegas is None:
        modal = np.linalg.eig(A) if modal is None else modal
        grid = seed_grid(modal[0])
        sig = _modal_sigmas(A, B, C, D, grid, modal)
        seed_omegas = grid[np.argsort(-sig)[:seeds]]
    best_g, best_w = float(np.linalg.norm(D, 2)), np.inf
    for w in seed_omegas:
        g = sigma_max(A, B, C, D, float(w))
        if g > best_g:
            best_g, best_w = g, float(w)
    it, certified = 0, False
    while it < max_iter:
        it += 1
        ws = _axis_frequencies(_hamiltonian(A, B, CtC, DtC, DtD, best_g * (1 + tol)))
        if ws.size == 0:
            certified = True
            break
        pts = np.concatenate([ws, 0.5 * (ws[1:] + ws[:-1])])
        g_new = [sigma_max(A, B, C, D, float(w)) for w in pts]
        k = int(np.argmax(g_new))
        if g_new[k] <= best_g:  # crossings the evaluations do not confirm: stop, uncertified
            break
        best_g, best_w = g_new[k], float(pts[k])
    return HinfResult(gamma=best_g, omega_peak=best_w, gamma_upper=best_g * (1 + tol),
                      certified=certified, iterations=it)


def bilinear_to_continuous(Ad: NDArray, Bd: NDArray, Cd: NDArray, Dd: NDArray
                           ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    r"""The continuous system :math:`G_c(s) = G_d((1 + s)/(1 - s))` (same norm; :math:`A_d`
    Schur-stable iff :math:`A_c` Hurwitz; :math:`e^{i\theta} \leftrightarrow s = i\tan(\theta/2)`).
    """
    n = Ad.shape[0]
    P = np.linalg.inv(np.eye(n) + Ad)
    s2 = np.sqrt(2.0)
    return P @ (Ad - np.eye(n)), s2 * P @ Bd, s2 * Cd @ P, Dd - Cd @ P @ Bd
