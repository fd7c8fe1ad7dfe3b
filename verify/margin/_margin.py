r"""The backstepping loop's stability margin against an error in its gains.

A kernel provider (exact solver or trained network) enters the loop only through the boundary
value :math:`U = \mathrm{trapz}(K^u(1, \cdot) u + K^m(1, \cdot) m)`. A gain error
:math:`e = (e_u, e_m)` on the nodes adds

.. math::

    v = \mathrm{trapz}(e_u u + e_m m) = \sum_j \frac{w_j}{\sqrt{\Delta x}}\,
        \big(e'_{u,j} u_j + e'_{m,j} m_j\big) = e'^T y, \qquad e' = \sqrt{\Delta x}\, e,

an additive input at :math:`m(1)` fed back through the *weighted node values*
:math:`y = (w_j u_j, w_j m_j)/\sqrt{\Delta x}` (trapezoid weights :math:`w_j`). With the norm
:math:`\|e\|^2 = \Delta x \sum_j (e_{u,j}^2 + e_{m,j}^2) = |e'|^2` (so :math:`\|e\| / \|k\|`
is the relative L2 error training reports), the perturbed loop is the nominal loop closed by the
rank-one feedback :math:`v = e'^T y`. Let :math:`h(s)` be the transfer from :math:`v` to
:math:`y` of the nominal loop (:func:`hyperno.discretize.linear_loop`).

* :math:`\delta_c = 1/\|h\|_\infty` is the complex stability radius, and by the small-gain
  theorem every gain error with :math:`\sup_t \|e(t)\| < \delta_c` — constant, time-varying,
  even state-dependent — leaves the loop stable.
* :math:`\delta_r = \min_\omega \min\{\|e\| : e \text{ real}, e'^T h(i\omega) = 1\}` is the real
  stability radius for constant errors: for a single-input loop the inner minimum is
  :math:`\sqrt{e_1^T (M^T M)^{-1} e_1}` with :math:`M = (\mathrm{Re}\,h, \mathrm{Im}\,h)`, at
  :math:`e' = M (M^T M)^{-1} e_1` (and :math:`1/|h(0)|` at :math:`\omega = 0`). Its minimizer
  ``worst`` puts an eigenvalue of the loop on the imaginary axis: it is a destabilizing error,
  so :math:`\delta_r` is attained, and :math:`\delta_c \le \delta_r`.

The simulated loop (``simulate``: RK4 or Euler on the node arrays, the trapezoid read at every
stage) is a discrete map in which the error acts once per stage: the same construction with a
block :math:`I_S \otimes e'^T` (:math:`S` = 4 stages for RK4, 1 for Euler), whose norm is
:math:`\|e\|`, gives a small-gain radius that is sound (the repeated structure makes it a lower
bound on the true one), and the exact scaling of ``worst`` at which the simulated map's spectral
radius reaches 1 (bisection on the exact one-step Jacobian with gains :math:`k + s\,e`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.optimize as so
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_positive
from hyperno.symbolic import Plant2x2

from ._hinf import bilinear_to_continuous, hinf_norm

logger = logging.getLogger(__name__)

__all__ = ["DiscreteMargin", "StabilityMargin", "UnstableLoopError", "stability_margin"]


class UnstableLoopError(ParameterError):
    """The nominal loop is not stable, so it has no stability margin."""


@dataclass(frozen=True)
class FixedGains:
    """A :class:`~hyperno.discretize.KernelProvider` that returns the same gains always."""

    Ku: NDArray[np.float64]
    Km: NDArray[np.float64]

    def gains(self, c: NDArray[np.float64], r: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.Ku, self.Km


def gain_norm(Ku: NDArray[np.float64], Km: NDArray[np.float64]) -> float:
    r""":math:`\|k\| = \sqrt{\Delta x \sum_j (K^u_j{}^2 + K^m_j{}^2)}` on ``N + 1`` nodes."""
    Ku, Km = np.asarray(Ku, float), np.asarray(Km, float)
    return float(math.sqrt((np.sum(Ku ** 2) + np.sum(Km ** 2)) / (Ku.size - 1)))


def _weights(N: int) -> NDArray[np.float64]:
    w = np.full(N + 1, 1.0 / N)
    w[[0, -1]] *= 0.5
    return w


def _node_map(plant: Plant2x2, N: int, Ku: NDArray, Km: NDArray
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(P, p)``: the node values ``(u_0..u_N, m_0..m_N) = P q + p v`` of the state
    :math:`q = (u_1..u_N, m_0..m_{N-1})` and the input :math:`v`, with :math:`u_0 = r m_0` and
    :math:`m_N = U + v`, :math:`U` solved from the trapezoidal law."""
    n = N + 1
    w = _weights(N)
    P = np.zeros((2 * n, 2 * N))
    p = np.zeros(2 * n)
    P[1:n, :N] = np.eye(N)                   # u_1..u_N
    P[n:n + N, N:] = np.eye(N)               # m_0..m_{N-1}
    P[0, N] = plant.r                        # u_0 = r m_0
    den = 1.0 - w[N] * Km[N]
    law = np.concatenate([w * Ku, w[:N] * Km[:N], [0.0]])  # trapz(K . nodes) without m_N
    P[2 * n - 1] = (law @ P) / den           # m_N = (rest + v) / (1 - w_N Km_N)
    p[2 * n - 1] = 1.0 / den
    return P, p


def loop_matrices(plant: Plant2x2, N: int, scheme: str, Ku: NDArray, Km: NDArray
                  ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    r"""``(A, B, C, D)`` of the semi-discrete loop with gains ``(Ku, Km)``: :math:`\dot q = A q
    + B v` as :func:`~hyperno.discretize.linear_loop` (assembled from the scheme's difference
    matrices, ``tests/test_margin.py`` checks it equals that Jacobian to 1e-12), and the
    weighted node values :math:`y = C q + D v`, :math:`y = (w_j u_j, w_j m_j)_{j=0..N} /
    \sqrt{\Delta x}`; shapes (2N, 2N), (2N, 1), (2N+2, 2N), (2N+2, 1)."""
    Rs = state_rows(plant, N, scheme)
    P, p = _node_map(plant, N, Ku, Km)
    scale = output_scale(N)
    return Rs @ P, (Rs @ p)[:, None], scale[:, None] * P, (scale * p)[:, None]


def output_scale(N: int) -> NDArray[np.float64]:
    r"""The weights of the gain-error channel's output :math:`y = (w_j u_j, w_j m_j) /
    \sqrt{\Delta x}` on the node values, shape (2N+2,)."""
    return np.concatenate([_weights(N), _weights(N)]) * math.sqrt(N)


def state_rows(plant: Plant2x2, N: int, scheme: str) -> NDArray[np.float64]:
    r"""The semi-discrete plant as :math:`\dot q = R_s z`: the rows of the state
    :math:`q = (u_1..u_N, m_0..m_{N-1})` of the method-of-lines operator acting on all node
    values :math:`z = (u_0..u_N, m_0..m_N)` (transport differences plus the reaction
    coefficients on the diagonal blocks), shape (2N, 2N+2)."""
    from hyperno.discretize.plants._transport import _matrix, get_scheme

    sch = get_scheme(scheme)
    n = N + 1
    dx = 1.0 / N
    c = plant.sample(np.arange(n) / N)
    R = np.block([[-plant.lam * _matrix(sch, True, n, dx) + np.diag(c[0]), np.diag(c[1])],
                  [np.diag(c[2]), plant.mu * _matrix(sch, False, n, dx) + np.diag(c[3])]])
    return R[state_indices(N)]


def state_indices(N: int) -> NDArray[np.int64]:
    """Indices of the state's nodes in the node vector: u_1..u_N, m_0..m_{N-1}."""
    n = N + 1
    return np.concatenate([np.arange(1, n), n + np.arange(N)])


def _split(e_scaled: NDArray, N: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    e = np.asarray(e_scaled, float) * math.sqrt(N)  # e = e' / sqrt(dx)
    return e[:N + 1].copy(), e[N + 1:].copy()


def _real_radii(H: NDArray[np.complex128]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Least :math:`|e'|` of a real :math:`e'` with :math:`e'^T h = 1`, for each column ``h``
    of ``H`` (shape (p, K)) at a frequency > 0, and those :math:`e'` (p, K): with
    :math:`M = (\mathrm{Re}\,h, \mathrm{Im}\,h)`, :math:`e' = M (M^T M)^{-1} e_1`.
    Infinite where :math:`\mathrm{Im}\,h` is (numerically) parallel to :math:`\mathrm{Re}\,h`."""
    hr, hi = H.real, H.imag
    g00 = np.sum(hr * hr, axis=0)
    g11 = np.sum(hi * hi, axis=0)
    g01 = np.sum(hr * hi, axis=0)
    det = g00 * g11 - g01 ** 2
    ok = det > 1e-14 * g00 * g11
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(ok, g11 / det, np.inf)
        b = np.where(ok, -g01 / det, 0.0)
    E = np.where(ok, hr * a + hi * b, 0.0)
    return np.sqrt(a), E


def _radius_at(tf: _Transfer, omega: float) -> tuple[float, NDArray[np.float64]]:
    """The real radius at one frequency (dense solve; :math:`1/|h(0)|` at 0, :math:`1/|D|` at
    infinity) and its :math:`e'`."""
    if omega == 0.0 or math.isinf(omega):
        h = tf.exact(0.0).real if omega == 0.0 else tf.D[:, 0]
        nr = float(h @ h)
        return (1.0 / math.sqrt(nr), h / nr) if nr > 0 else (math.inf, np.zeros_like(h))
    d, E = _real_radii(tf.exact(omega)[:, None])
    return float(d[0]), E[:, 0]


class _Transfer:
    """:math:`h(i\\omega)` of (A, B, C, D), by a modal sweep (cheap) or a dense solve (exact)."""

    def __init__(self, A: NDArray, B: NDArray, C: NDArray, D: NDArray,
                 modal: tuple[NDArray, NDArray] | None = None) -> None:
        self.A, self.B, self.C, self.D = A, B, C, D
        lam, V = np.linalg.eig(A) if modal is None else modal
        self.lam = lam
        self.CV = C @ V
        self.VinvB = np.linalg.solve(V, B.astype(complex))[:, 0]

    def sweep(self, omegas: NDArray) -> NDArray[np.complex128]:
        """``h`` at many frequencies, shape (p, len(omegas)) (modal form: a seed only)."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            R = self.VinvB[:, None] / (1j * omegas[None, :] - self.lam[:, None])
            H = self.CV @ R + self.D
        return np.where(np.isfinite(H), H, np.nan)

    def exact(self, omega: float) -> NDArray[np.complex128]:
        n = self.A.shape[0]
        x = np.linalg.solve(1j * omega * np.eye(n) - self.A, self.B[:, 0].astype(complex))
        return self.C @ x + self.D[:, 0]


def _real_radius(tf: _Transfer) -> tuple[float, float, NDArray[np.float64]]:
    r""":math:`(\delta_r, \omega, e')`: a sweep of the real radius over frequency (modal form),
    its smallest minima refined by dense solves; 0 and infinity included."""
    wmax = max(10.0, 2.0 * float(np.max(np.abs(tf.lam.imag))))
    grid = np.unique(np.concatenate([np.geomspace(1e-3, wmax, 600), np.abs(tf.lam.imag)]))
    grid = grid[grid > 0]
    vals, _ = _real_radii(tf.sweep(grid))
    cands = [(_radius_at(tf, 0.0)[0], 0.0)]
    if np.linalg.norm(tf.D) > 0:
        cands.append((_radius_at(tf, math.inf)[0], math.inf))
    for k in np.argsort(vals)[:3]:
        if not np.isfinite(vals[k]):
            continue
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        res = so.minimize_scalar(lambda w: float(_real_radii(tf.sweep(np.array([w])))[0][0]),
                                 bounds=(lo, hi), method="bounded",
                                 options={"xatol": 1e-9 * hi})
        cands.append((float(res.fun), float(res.x)))
    # the candidates' values by dense solves (the modal sweep only chose them)
    dense = [(_radius_at(tf, w)[0], w) for _, w in cands]
    delta, w = min(dense)
    return delta, w, _radius_at(tf, w)[1]


@dataclass(frozen=True, kw_only=True)
class DiscreteMargin:
    r"""The margin of the simulated one-step map (``simulate``'s RK4/Euler step, the trapezoid
    read at every stage).

    Attributes
    ----------
    dt : float
        Time step (s).
    delta_c : float
        :math:`1/\|H_d\|_\infty` with the per-stage block :math:`I_S \otimes e'^T`: every gain
        error (also time-varying) with :math:`\sup_n \|e_n\| < \delta_c` keeps ``simulate``'s
        loop stable. Sound; a lower bound on the true radius of the repeated structure.
    delta_c_lower : float
        :math:`1/(\|H_d\|_\infty (1 + tol))`, the certified part.
    certified : bool
        The Hamiltonian test (after the bilinear map) passed at :math:`\gamma (1 + tol)`.
    worst_scale : float
        The :math:`s` at which gains :math:`k + s\,\mathrm{worst}` (the semi-discrete worst
        direction, :math:`\|\mathrm{worst}\| = \delta_r`) bring the one-step map's spectral
        radius to 1: the simulated loop's real margin along that direction is
        ``worst_scale * delta_r`` (exact for that direction, by bisection to 1e-6).
    spectral_abscissa : float
        :math:`\ln \rho(A_d) / \Delta t` (1/s) of the nominal map.
    stages : int
    """

    dt: float
    delta_c: float
    delta_c_lower: float
    certified: bool
    worst_scale: float
    spectral_abscissa: float
    stages: int


@dataclass(frozen=True, kw_only=True)
class StabilityMargin:
    r"""Stability margin of a backstepping loop against a gain error (see the module text).

    Attributes
    ----------
    N : int
    scheme : str
    gain_norm : float
        :math:`\|k\|` of the nominal gains (1/s... the gains' own units).
    hinf : float
        :math:`\|h\|_\infty` (attained at ``omega_peak``).
    delta_c : float
        :math:`1/\|h\|_\infty`: the complex radius (small-gain threshold) of the semi-discrete
        loop.
    delta_c_lower : float
        :math:`1/(\|h\|_\infty (1 + tol))`: what the Hamiltonian test proves when ``certified``.
    delta_r : float
        The real stability radius (constant errors), attained by ``worst``.
    worst : (e_u, e_m)
        The minimizing real gain error on the nodes, shape (N+1,) each, with
        :math:`\|\mathrm{worst}\| = \delta_r`.
    omega_real : float
        Frequency (rad/s) at which ``worst`` puts a loop eigenvalue.
    relative_c, relative_r : float
        ``delta_c / gain_norm``, ``delta_r / gain_norm``.
    omega_peak : float
        Frequency (rad/s) of :math:`\|h\|_\infty`.
    spectral_abscissa : float
        :math:`\max \mathrm{Re}\,\sigma(A)` of the nominal loop (1/s), < 0.
    certified : bool
        :math:`H(\|h\|_\infty (1 + tol))` has no imaginary-axis eigenvalue.
    tol : float
    discrete : DiscreteMargin or None
        The same for the simulated one-step map.
    """

    N: int
    scheme: str
    gain_norm: float
    hinf: float
    delta_c: float
    delta_c_lower: float
    delta_r: float
    worst: tuple[NDArray[np.float64], NDArray[np.float64]]
    omega_real: float
    relative_c: float
    relative_r: float
    omega_peak: float
    spectral_abscissa: float
    certified: bool
    tol: float
    discrete: DiscreteMargin | None = None

    @property
    def discrete_gap(self) -> float | None:
        """``discrete.delta_c / delta_c - 1`` (how far the simulated map's radius is from the
        semi-discrete one), or None."""
        return None if self.discrete is None else self.discrete.delta_c / self.delta_c - 1.0

    def proofs(self) -> str:
        """What is proved and what is computed, in words."""
        c = ("proved (Hamiltonian test, floating point)" if self.certified
             else "NOT certified (Hamiltonian test failed at the slack)")
        out = [f"delta_c >= {self.delta_c_lower:.6g}: {c}, for the semi-discrete loop with "
               "these frozen parameters, any gain error with sup_t ||e(t)|| below it",
               f"delta_r = {self.delta_r:.6g}: attained (an error of this norm puts an "
               "eigenvalue on the axis), minimal by a frequency sweep (computed, not proved)"]
        if self.discrete is not None:
            d = self.discrete
            out.append(f"simulated map (dt = {d.dt:g}): delta_c >= {d.delta_c_lower:.6g} "
                       + ("proved" if d.certified else "NOT certified")
                       + "; along worst, unstable from "
                       f"{d.worst_scale * self.delta_r:.6g} (exact for that direction)")
        return "; ".join(out) + "."

    def __str__(self) -> str:
        s = (f"StabilityMargin(N={self.N}, {self.scheme}): delta_c = {self.delta_c:.4g} "
             f"({100 * self.relative_c:.3g} % of ||k|| = {self.gain_norm:.4g}), delta_r = "
             f"{self.delta_r:.4g} ({100 * self.relative_r:.3g} %), peak at omega = "
             f"{self.omega_peak:.4g} rad/s, nominal abscissa {self.spectral_abscissa:.4g} 1/s, "
             + ("certified" if self.certified else "NOT certified"))
        if self.discrete is not None:
            s += (f"; simulated map delta_c = {self.discrete.delta_c:.4g} "
                  f"({100 * self.discrete_gap:+.2g} %)")
        return s


def _discrete_parts(plant: Plant2x2, N: int, dt: float, scheme: str, Ku: NDArray,
                    Km: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    r"""The one-step map as :math:`q_+ = A q + B v`, :math:`y = C q + D v` with one input per
    stage (``S`` inputs, ``S (2N + 2)`` outputs); with gains :math:`k + e` the map is
    :math:`A + B (I - E D)^{-1} E C`, :math:`E = I_S \otimes e'^T`."""
    from hyperno.discretize.compiled._casadi_step import plant_step_expressions
    from hyperno.discretize.plants._transport import get_scheme

    S = get_scheme(scheme).stages
    n = N + 1
    q = ca.SX.sym("q", 2 * n)
    v = ca.SX.sym("v", S)
    c = [ca.SX(ci) for ci in plant.sample(np.arange(n) / N)]
    kw = {"u": q[:n], "m": q[n:], "c": c, "r": ca.SX(plant.r), "dt": float(dt)}
    ex = plant_step_expressions(plant.lam, plant.mu, N, scheme, "gains",
                                gains=(ca.SX(Ku), ca.SX(Km)),
                                stage_inputs=[v[i] for i in range(S)], **kw)
    scale = ca.DM(np.concatenate([_weights(N), _weights(N)]) * math.sqrt(N))
    y = ca.vertcat(*[scale * ca.vertcat(su, sm)
                     for su, sm in zip(ex["stage_u"], ex["stage_m"], strict=True)])
    out = ca.vertcat(ex["u"], ex["m"], y)
    # the step is linear in (q, v) with no constant term, so its Jacobian's columns are its
    # values at the unit vectors: one mapped evaluation instead of a symbolic Jacobian
    f = ca.Function("lft", [ca.vertcat(q, v)], [out])
    k = 2 * n + S
    J = np.asarray(f.map(k)(np.eye(k)), float)
    return J[:2 * n, :2 * n], J[:2 * n, 2 * n:], J[2 * n:, :2 * n], J[2 * n:, 2 * n:]


def _discrete_margin(plant: Plant2x2, N: int, dt: float, scheme: str, Ku: NDArray,
                     Km: NDArray, worst: tuple[NDArray, NDArray], tol: float) -> DiscreteMargin:
    from hyperno.discretize.plants._transport import get_scheme

    get_scheme(scheme).check_cfl(max(plant.lam, plant.mu), dt, 1.0 / N)
    A, B, C, D = _discrete_parts(plant, N, dt, scheme, Ku, Km)
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if rho >= 1.0:
        raise UnstableLoopError(
            f"the simulated loop (dt = {dt:g}) is not stable: spectral radius {rho:.6g} >= 1 "
            f"(abscissa {math.log(rho) / dt:.4g} 1/s), so it has no stability margin.",
            name="dt", value=dt, allowed="a step at which the nominal map is stable")
    Ac, Bc, Cc, Dc = bilinear_to_continuous(A, B, C, D)
    res = hinf_norm(Ac, Bc, Cc, Dc, tol=tol)

    S = B.shape[1]
    E1 = np.kron(np.eye(S), np.concatenate(worst)[None, :] / math.sqrt(N))

    def radius(s: float) -> float:
        J = A + B @ np.linalg.solve(np.eye(S) - s * E1 @ D, s * E1 @ C)
        return float(np.max(np.abs(np.linalg.eigvals(J))))

    # a bracket [lo, hi] of rho(s) = 1, narrowed by the Illinois variant of regula falsi (the
    # bracket stays valid at every step) to a relative width of 1e-6
    lo, hi = 0.0, 1.0
    f_lo, f_hi = rho - 1.0, radius(hi) - 1.0
    while f_hi < 0.0 and hi < 1e3:
        lo, f_lo, hi = hi, f_hi, 2.0 * hi
        f_hi = radius(hi) - 1.0
    side = 0
    for _ in range(60):
        if hi - lo <= 1e-6 * hi:
            break
        mid = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not lo < mid < hi:
            mid = 0.5 * (lo + hi)
        f_mid = radius(mid) - 1.0
        if f_mid < 0.0:
            lo, f_lo = mid, f_mid
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = mid, f_mid
            if side == 1:
                f_lo *= 0.5
            side = 1
        if abs(f_mid) < 1e-13:
            lo = hi = mid
            break
    return DiscreteMargin(dt=dt, delta_c=1.0 / res.gamma, delta_c_lower=1.0 / res.gamma_upper,
                          certified=res.certified, worst_scale=0.5 * (lo + hi),
                          spectral_abscissa=math.log(rho) / dt, stages=B.shape[1])


def _loop_gains(plant: Plant2x2, N: int, gains: tuple[NDArray, NDArray] | None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The gains ``(Ku, Km)`` (exact when ``gains`` is None), validated for the grid."""
    from hyperno.discretize.kernels._goursat import check_grid_size
    from hyperno.discretize.loop._controllers import ExactKernels

    if not isinstance(plant, Plant2x2):
        raise TypeError(f"plant must be a Plant2x2; got {type(plant).__name__}.")
    N = check_grid_size(N)
    if gains is None:
        Ku, Km = ExactKernels.for_grid(plant.lam, plant.mu, N).gains(
            plant.sample(np.arange(N + 1) / N), plant.r)
    else:
        Ku, Km = gains
    Ku, Km = np.array(Ku, dtype=float), np.array(Km, dtype=float)
    if Ku.shape != (N + 1,) or Km.shape != (N + 1,) or not (np.all(np.isfinite(Ku))
                                                           and np.all(np.isfinite(Km))):
        raise ParameterError(f"gains must be two finite arrays of shape ({N + 1},) for N = {N};"
                             f" got shapes {Ku.shape} and {Km.shape}.", name="gains",
                             value=gains, allowed=f"finite arrays of shape ({N + 1},)")
    if abs(Km[-1]) / (2 * N) >= 1.0:
        raise ParameterError("dx Km(1, 1) / 2 >= 1: the trapezoidal control law has no unique "
                             "solution on this grid; refine the grid.", name="N", value=N,
                             allowed=f"N > |Km(1, 1)| / 2 = {abs(Km[-1]) / 2:g}")
    return Ku, Km


def _check_stable(A: NDArray, N: int, scheme: str, gains: object,
                  lam: NDArray | None = None) -> float:
    lam = np.linalg.eigvals(A) if lam is None else lam
    abscissa = float(np.max(lam.real))
    if abscissa >= 0.0:
        raise UnstableLoopError(
            f"the {'nominal loop (exact gains)' if gains is None else 'loop with the given gains'}"
            f" is not stable: spectral abscissa {abscissa:.6g} >= 0 1/s "
            f"(N = {N}, {scheme}), so it has no stability margin.", name="gains",
            value="exact" if gains is None else "given", allowed="gains of a stable loop")
    return abscissa


def complex_radius(plant: Plant2x2, N: int, *, scheme: str = "upwind2",
                   gains: tuple[NDArray, NDArray] | None = None, tol: float = 1e-3
                   ) -> tuple[float, float, bool]:
    """``(delta_c, delta_c_lower, certified)`` of the semi-discrete loop only (the cheap part of
    :func:`stability_margin`, for sweeps over parameters)."""
    Ku, Km = _loop_gains(plant, N, gains)
    A, B, C, D = loop_matrices(plant, Ku.size - 1, scheme, Ku, Km)
    modal = np.linalg.eig(A)
    _check_stable(A, Ku.size - 1, scheme, gains, modal[0])
    res = hinf_norm(A, B, C, D, tol=tol, modal=modal)
    return 1.0 / res.gamma, 1.0 / res.gamma_upper, res.certified


def stability_margin(plant: Plant2x2, N: int, *, scheme: str = "upwind2",
                     gains: tuple[NDArray, NDArray] | None = None, dt: float | None = None,
                     discrete: bool = True, tol: float = 1e-3) -> StabilityMargin:
    r"""The stability margin of the backstepping loop of ``plant`` against a gain error.

    Parameters
    ----------
    plant : Plant2x2
    N : int
        Grid intervals (>= 2).
    scheme : {"upwind2", "upwind1"}
        Spatial differences (and, for the simulated map, RK4 or Euler).
    gains : (Ku, Km), optional
        The loop's gains :math:`K(1, x_j)`, shape (N+1,) each; default the exact gains (the
        compiled kernel solver).
    dt : float, optional
        Time step of the simulated map (s); default :math:`0.5\,\Delta x / \max(\lambda, \mu)`.
    discrete : bool
        Also compute the simulated one-step map's margin (:class:`DiscreteMargin`).
    tol : float
        Relative slack of the Hamiltonian certificate, in (0, 1).

    Returns
    -------
    StabilityMargin

    Raises
    ------
    UnstableLoopError
        The nominal loop is not stable (its spectral abscissa is stated).
    """
    Ku, Km = _loop_gains(plant, N, gains)
    N = Ku.size - 1
    tol = check_positive("tol", tol)
    if tol >= 1.0:
        raise ParameterError(name="tol", value=tol, allowed="0 < tol < 1")
    A, B, C, D = loop_matrices(plant, N, scheme, Ku, Km)
    modal = np.linalg.eig(A)
    abscissa = _check_stable(A, N, scheme, gains, modal[0])
    res = hinf_norm(A, B, C, D, tol=tol, modal=modal)
    delta_r, w_r, e_scaled = _real_radius(_Transfer(A, B, C, D, modal))
    knorm = gain_norm(Ku, Km)
    worst = _split(e_scaled, N)
    dm = None
    if discrete:
        if dt is None:
            dt = 0.5 / (N * max(plant.lam, plant.mu))
        dt = check_positive("dt", dt)
        dm = _discrete_margin(plant, N, dt, scheme, Ku, Km, worst, tol)
    out = StabilityMargin(N=N, scheme=scheme, gain_norm=knorm, hinf=res.gamma,
                          delta_c=1.0 / res.gamma, delta_c_lower=1.0 / res.gamma_upper,
                          delta_r=delta_r, worst=worst, omega_real=w_r,
                          relative_c=1.0 / res.gamma / knorm, relative_r=delta_r / knorm,
                          omega_peak=res.omega_peak, spectral_abscissa=abscissa,
                          certified=res.certified, tol=tol, discrete=dm)
    logger.debug("%s", out)
    return out
