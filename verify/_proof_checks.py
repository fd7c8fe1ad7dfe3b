r"""The proof's steps measured along simulated runs (issue 11, section 4; the notebooks' library).

Each function takes recorded data (a :class:`~hyperno.discretize.SimulationResult`) and returns
the quantity a step of the paper's proofs is about, so that a notebook can compare it with what
the step claims:

* :func:`target_residual_along_run`: the backstepping transformation applied to a simulated
  plant trajectory, and the residual of the target equation :math:`z_t = \mu z_x + c_4(x) z`
  (ERRATA item 1 along data rather than on manufactured states);
* :func:`identifier_run`: the identifier errors, the parameter errors and the dissipation terms
  of :math:`\dot V_1` (Lemma 1, proof in the paper's Appendix A);
* :func:`stability_functional`, :func:`measured_hypotheses`, :func:`v6_functional` and
  :func:`theorem3_estimate`: the :math:`S(t)` of Theorem 3, the integrals its
  :math:`\theta_1, \theta_2` need (:class:`~hyperno.verify.L1Hypotheses`) measured on the run,
  :math:`V_6 = V_1 + V_4 + a V_5` and the estimate
  :math:`S(t) \le 2 (k_2/k_1) \theta_2 S(0) e^{\theta_1 k_2 S(0)}`;
* :func:`kernel_rate_crosscheck`: the time-differentiated kernel system (corrected eq. B2a)
  against CasADi's forward AD of the discrete kernel scheme and a central difference.

All norms are :math:`L^2(0, 1)` by the trapezoidal rule on the run's grid; time integrals are
trapezoidal over the recorded samples (so they cover :math:`[0, T]` only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.integrate import cumulative_trapezoid, trapezoid

from hyperno._validation import ParameterError, check_positive, check_real
from hyperno.discretize import (
    AdaptationOptions,
    GoursatScheme,
    KernelSolution,
    KernelSolver,
    SimulationResult,
    build_kernel_functions,
)
from hyperno.symbolic import ParameterRates, Plant2x2

from ._checks import transformation_matrices
from ._epsilon import L1Hypotheses, TheoremConstants
from ._rate_bounds import _l2_weights

Array = NDArray[np.float64]


def _l2sq(f: Array, dx: float) -> Array:
    """Squared :math:`L^2(0, 1)` norm along the last axis (trapezoidal rule)."""
    return trapezoid(f**2, dx=dx, axis=-1)


def _uniform_dt(t: Array) -> float:
    d = np.diff(t)
    if d.size < 2 or not np.allclose(d, d[0], rtol=1e-9, atol=0.0):
        raise ParameterError("the run must have at least 3 samples, uniformly spaced in t; "
                             "record with a constant record_every.", name="result.t",
                             value=t.size, allowed="uniform samples, >= 3")
    return float(d[0])


def _adaptive(res: SimulationResult) -> None:
    if res.u_hat is None or res.c_hat is None or res.V1 is None:
        raise ParameterError(f"result of a {res.controller!r} run has no identifier record; "
                             "pass the result of an adaptive run.", name="result",
                             value=res.controller, allowed="an adaptive run")


def triangle_norm(K: Array) -> float:
    r""":math:`\|K\|_{L^2(\mathcal T)}` of a kernel array ``K[i, j]`` (NaN above the diagonal),
    by the quadrature that defines :math:`M_1..M_{10}` (:func:`sensitivity_norms`)."""
    K = np.asarray(K, dtype=float)
    if K.ndim != 2 or K.shape[0] != K.shape[1] or K.shape[0] < 2:
        raise ParameterError(f"K must be a square (N+1, N+1) array; got shape {K.shape}.",
                             name="K", value=K.shape, allowed="(N+1, N+1), N >= 1")
    _, wT = _l2_weights(K.shape[0] - 1)
    low = np.tri(K.shape[0], dtype=bool)
    return float(np.sqrt(np.sum(wT[low] * K[low] ** 2)))


def target_residual_along_run(res: SimulationResult, sol: KernelSolution, *,
                              t_min: float = 0.0) -> float:
    r"""Relative residual of the target system along a simulated plant trajectory.

    With :math:`z = T[u, m]` (:func:`transformation_matrices` of ``sol``) at every recorded
    sample, :math:`z_t` by central differences in time, :math:`z_x` by central differences in
    space, returns

    .. math::

        \frac{\| z_t - \mu z_x - c_4(x) z \|}{\| z_t \|}

    in the discrete :math:`L^2` norm over the interior nodes ``x_1 .. x_{N-1}`` and the
    interior samples with :math:`t \ge` ``t_min``. The interior equation does not depend on the
    control, so any run of the plant ``sol.plant`` will do (open loop included). Kernels of the
    corrected system give a residual that falls with the plant grid and ``dt``; kernels of the
    printed form (ERRATA item 1, varying :math:`c_4`) an :math:`O(1)` one.

    Parameters
    ----------
    res : SimulationResult
        A run of ``sol.plant`` on the grid of ``sol`` (same ``N``), uniformly recorded.
    sol : KernelSolution
        The kernels defining the transformation (any form).
    t_min : float
        Samples before this time (s) are left out (initial layers).

    Returns
    -------
    float
    """
    if res.x.size != sol.x.size:
        raise ParameterError(f"the run has N = {res.x.size - 1} and the kernels N = {sol.N}; "
                             "solve the kernels on the run's grid.", name="sol.N",
                             value=sol.N, allowed=f"{res.x.size - 1}")
    t_min = check_real("t_min", t_min)
    dt = _uniform_dt(res.t)
    plant, h = sol.plant, 1.0 / sol.N
    Au, Am = transformation_matrices(sol)
    Z = res.m - res.u @ Au.T - res.m @ Am.T
    keep = np.nonzero(res.t[1:-1] >= t_min)[0] + 1
    if keep.size == 0:
        raise ParameterError(f"t_min = {t_min:g} leaves no interior sample of the run "
                             f"(T = {res.t[-1]:g}).", name="t_min", value=t_min,
                             allowed=f"< {res.t[-2]:g}")
    z_t = (Z[keep + 1, 1:-1] - Z[keep - 1, 1:-1]) / (2 * dt)
    z_x = (Z[keep, 2:] - Z[keep, :-2]) / (2 * h)
    c4 = plant.sample(res.x)[3][1:-1]
    R = z_t - plant.mu * z_x - c4 * Z[keep, 1:-1]
    return float(np.linalg.norm(R) / np.linalg.norm(z_t))


@dataclass(frozen=True, kw_only=True, eq=False)
class IdentifierRun:
    r"""The quantities of Lemma 1 along an adaptive run (shapes: ``n_t`` recorded samples).

    Attributes
    ----------
    t : (n_t,) s
    V1 : (n_t,)
        The identifier's Lyapunov functional as recorded by the simulation.
    e1_norm2, e2_norm2 : (n_t,)
        :math:`\|e_1\|^2, \|e_2\|^2` (:math:`e_1 = u - \hat u`, :math:`e_2 = m - \hat m`).
    e1_sup, e2_sup : (n_t,)
        :math:`\|e_1\|_\infty, \|e_2\|_\infty`.
    e1_at0, e1_at1, e2_at0 : (n_t,)
        :math:`e_1(0), e_1(1), e_2(0)`.
    u_at0, m_at0, m_hat_at0 : (n_t,)
    varpi2 : (n_t,)
        :math:`\|\varpi\|^2 = \|u\|^2 + \|m\|^2`.
    c_tilde_norm2 : (n_t, 4)
        :math:`\|\tilde c_i\|^2`, :math:`\tilde c_i = c_i - \hat c_i`.
    c_hat_sup : (n_t, 4)
        :math:`\|\hat c_i\|_\infty` (the projection keeps it at most :math:`\bar c_i`).
    r_tilde : (n_t,)
    t_mid : (n_t - 1,) s
        Midpoints of the samples, where the rates are given.
    c_hat_t_norm2 : (n_t - 1, 4)
        :math:`\|\partial_t \hat c_i\|^2` by differences of the recorded estimates.
    r_hat_dot : (n_t - 1,)
    dissipation : (n_t,)
        The right-hand side :math:`D(t)` of the identifier's energy identity (Appendix A, with
        the weighted norms kept exact rather than bounded by :math:`e^{\mp\gamma_w}`):

        .. math::

            \dot V_1 \le -D = -\lambda e^{-\gamma_w} e_1(1)^2 - \lambda e_1(0)^2 m(0)^2
            - (\lambda\gamma_w + 2\rho\|\varpi\|^2) \|e_1\|^2_{-\gamma_w}
            - \mu e_2(0)^2 - (\mu\gamma_w + 2\rho\|\varpi\|^2)\|e_2\|^2_{\gamma_w},

        :math:`\|f\|^2_{\pm\gamma_w} = \int_0^1 e^{\pm\gamma_w x} f^2`; equality without
        projection, so :math:`\int_0^t D \le V_1(0) - V_1(t)`.
    c_bounds, r_bound
        The run's projection bounds :math:`\bar c_i, \bar r`.
    """

    t: Array
    V1: Array
    e1_norm2: Array
    e2_norm2: Array
    e1_sup: Array
    e2_sup: Array
    e1_at0: Array
    e1_at1: Array
    e2_at0: Array
    u_at0: Array
    m_at0: Array
    m_hat_at0: Array
    varpi2: Array
    c_tilde_norm2: Array
    c_hat_sup: Array
    r_tilde: Array
    t_mid: Array
    c_hat_t_norm2: Array
    r_hat_dot: Array
    dissipation: Array
    c_bounds: tuple[float, ...] = field(default=())
    r_bound: float = math.inf

    def integral(self, values: Array) -> float:
        """:math:`\\int_0^T` of samples at ``t`` (or at ``t_mid``, by the midpoint rule)."""
        values = np.asarray(values, dtype=float)
        if values.shape[0] == self.t.size:
            return float(trapezoid(values, self.t, axis=0).sum())
        if values.shape[0] == self.t_mid.size:
            return float((np.diff(self.t)[:, None] * values.reshape(values.shape[0], -1)).sum())
        raise ParameterError(f"values has {values.shape[0]} samples; expected {self.t.size} "
                             f"(at t) or {self.t_mid.size} (at t_mid).", name="values",
                             value=values.shape, allowed="samples at t or t_mid")

    @property
    def dissipated(self) -> Array:
        """:math:`\\int_0^t D`, shape (n_t,)."""
        return cumulative_trapezoid(self.dissipation, self.t, initial=0.0)


def identifier_run(res: SimulationResult, plant: Plant2x2, options: AdaptationOptions
                   ) -> IdentifierRun:
    """The quantities of Lemma 1 along an adaptive run of ``plant`` (see :class:`IdentifierRun`).

    Parameters
    ----------
    res : SimulationResult
        An adaptive run, uniformly recorded, with every parameter estimated.
    plant : Plant2x2
        The true plant of the run (for :math:`\\tilde c, \\tilde r`).
    options : AdaptationOptions
        The run's identifier gains and weight.
    """
    _adaptive(res)
    if not all(options.adapt):
        raise ParameterError(f"adapt = {options.adapt}: the identity of Lemma 1 needs every "
                             "parameter estimated.", name="options.adapt",
                             value=options.adapt, allowed="all True")
    _uniform_dt(res.t)
    x, dx = res.x, float(res.x[1] - res.x[0])
    lam, mu, gw, rho = plant.lam, plant.mu, options.weight, options.identifier_gain
    e1, e2 = res.u - res.u_hat, res.m - res.m_hat  # type: ignore[operator]
    varpi2 = _l2sq(res.u, dx) + _l2sq(res.m, dx)
    e1w = trapezoid(np.exp(-gw * x) * e1**2, dx=dx, axis=-1)
    e2w = trapezoid(np.exp(gw * x) * e2**2, dx=dx, axis=-1)
    D = (lam * math.exp(-gw) * e1[:, -1] ** 2 + lam * e1[:, 0] ** 2 * res.m[:, 0] ** 2
         + (lam * gw + 2 * rho * varpi2) * e1w + mu * e2[:, 0] ** 2
         + (mu * gw + 2 * rho * varpi2) * e2w)
    c = plant.sample(x)
    c_hat = res.c_hat
    dt = np.diff(res.t)
    c_rate = np.diff(c_hat, axis=0) / dt[:, None, None]  # type: ignore[arg-type]
    return IdentifierRun(
        t=res.t, V1=res.V1, e1_norm2=_l2sq(e1, dx), e2_norm2=_l2sq(e2, dx),  # type: ignore[arg-type]
        e1_sup=np.abs(e1).max(axis=1), e2_sup=np.abs(e2).max(axis=1),
        e1_at0=e1[:, 0], e1_at1=e1[:, -1], e2_at0=e2[:, 0], u_at0=res.u[:, 0],
        m_at0=res.m[:, 0], m_hat_at0=res.m_hat[:, 0], varpi2=varpi2,  # type: ignore[index]
        c_tilde_norm2=_l2sq(c[None] - c_hat, dx),  # type: ignore[operator]
        c_hat_sup=np.abs(c_hat).max(axis=2),  # type: ignore[union-attr]
        r_tilde=plant.r - res.r_hat,  # type: ignore[operator]
        t_mid=0.5 * (res.t[1:] + res.t[:-1]), c_hat_t_norm2=_l2sq(c_rate, dx),
        r_hat_dot=np.diff(res.r_hat) / dt,  # type: ignore[arg-type]
        dissipation=D, c_bounds=tuple(options.c_bounds), r_bound=options.r_bound)


def stability_functional(res: SimulationResult, plant: Plant2x2) -> Array:
    r""":math:`S(t)` of Theorem 3 along an adaptive run, shape (n_t,):

    .. math::

        S = \|u\|^2 + \|m\|^2 + \|\hat u\|^2 + \|\hat m\|^2 + \sum_{i=1}^4 \|\tilde c_i\|^2
            + \tilde r^2 .
    """
    _adaptive(res)
    dx = float(res.x[1] - res.x[0])
    c = plant.sample(res.x)
    return (_l2sq(res.u, dx) + _l2sq(res.m, dx) + _l2sq(res.u_hat, dx)  # type: ignore[arg-type]
            + _l2sq(res.m_hat, dx) + _l2sq(c[None] - res.c_hat, dx).sum(axis=1)  # type: ignore[arg-type,operator]
            + (plant.r - res.r_hat) ** 2)  # type: ignore[operator]


def measured_hypotheses(run: IdentifierRun) -> L1Hypotheses:
    r"""The three constants of :class:`~hyperno.verify.L1Hypotheses`, measured on ``run``:
    :math:`\int_0^T s\,dt / V_1(0)` for :math:`s = \sum_i \|\hat c_{it}\|^2`,
    :math:`e_1(0)^2` and :math:`\tilde r^2 z(0)^2` (:math:`z(0) = \hat m(0)`: the
    transformation is the identity at :math:`x = 0`).

    Only :math:`[0, T]` is covered: the values are what this run needs, not bounds the proof
    provides (it does not, see :mod:`hyperno.verify._epsilon`).
    """
    V0 = float(run.V1[0])
    if not V0 > 0:
        raise ParameterError(f"V1(0) = {V0!r}: nothing to normalize by (the run starts with no "
                             "identifier or parameter error).", name="V1(0)", value=V0,
                             allowed="> 0")
    return L1Hypotheses(rates=run.integral(run.c_hat_t_norm2) / V0,
                        e1_boundary=run.integral(run.e1_at0**2) / V0,
                        rz_boundary=run.integral(run.r_tilde**2 * run.m_hat_at0**2) / V0)


def v6_functional(res: SimulationResult, plant: Plant2x2, index: int, *, delta: float,
                  k: float, a: float) -> float:
    r""":math:`V_6 = V_1 + V_4 + a V_5` of the proof of Theorem 3 at the sample ``index``.

    :math:`V_4 = \int e^{-\delta x} w^2`, :math:`V_5 = \int e^{k x} z^2` with
    :math:`w = \hat u`, :math:`z = \breve T[\hat u, \hat m]`, the transformation built from the
    exact kernels of the estimates :math:`(\hat c(t), \hat r(t))` at that sample (solved on the
    run's grid, speeds of ``plant``); :math:`V_1` is the recorded one.
    """
    _adaptive(res)
    delta, k, a = (check_positive(n, v) for n, v in (("delta", delta), ("k", k), ("a", a)))
    n_t = res.t.size
    if isinstance(index, bool) or not -n_t <= int(index) < n_t:
        raise ParameterError(f"index = {index} is outside the {n_t} samples.", name="index",
                             value=index, allowed=f"[-{n_t}, {n_t})")
    i = int(index)
    x, dx = res.x, float(res.x[1] - res.x[0])
    solver = KernelSolver(plant.lam, plant.mu, x.size - 1)
    c_hat, r_hat = res.c_hat[i], float(res.r_hat[i])  # type: ignore[index]
    Ku, Km = solver.triangle(c_hat, r_hat)
    sol = KernelSolution(x=x, Ku=Ku, Km=Km, plant=plant, kernel_form="corrected",
                         backend="compiled")
    Au, Am = transformation_matrices(sol)
    w, mh = res.u_hat[i], res.m_hat[i]  # type: ignore[index]
    z = mh - Au @ w - Am @ mh
    V4 = trapezoid(np.exp(-delta * x) * w**2, dx=dx)
    V5 = trapezoid(np.exp(k * x) * z**2, dx=dx)
    return float(res.V1[i] + V4 + a * V5)  # type: ignore[index]


def theorem3_estimate(constants: TheoremConstants, S0: float) -> float:
    r""":math:`\log_{10}` of the right-hand side of Theorem 3,
    :math:`2 (k_2/k_1) \theta_2 S(0) e^{\theta_1 k_2 S(0)}` (a logarithm, since it overflows a
    float for any realistic :math:`\theta_1 k_2 S(0)`).

    ``constants`` must carry :math:`\theta_1, \theta_2`, i.e. come from
    :func:`~hyperno.verify.proof_constants` with ``hypotheses``. Returns ``inf`` (no bound)
    when :math:`k_1` underflows to zero or a constant is infinite.
    """
    if constants.theta1 is None or constants.theta2 is None:
        raise ParameterError("theta1, theta2 are not determined; compute the constants with "
                             "hypotheses=L1Hypotheses(...) (e.g. measured_hypotheses(run)).",
                             name="constants.theta1", value=None, allowed="a number")
    S0 = check_positive("S0", S0)
    c = constants
    parts = (c.k1, c.k2, c.theta1, c.theta2)
    if c.k1 <= 0.0 or not all(math.isfinite(v) for v in parts):
        return math.inf  # k1 underflowed (e^delta overflows) or a constant is infinite: no bound
    ln = (math.log(2.0 * S0) + math.log(c.k2) - math.log(c.k1) + math.log(c.theta2)
          + c.theta1 * c.k2 * S0)
    return ln / math.log(10.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class RateCheck:
    """The kernel rates three ways on one grid (:func:`kernel_rate_crosscheck`).

    Attributes
    ----------
    b2a : (Ku_t, Km_t)
        From the time-differentiated kernel system (corrected eq. B2a).
    ad : (Ku_t, Km_t)
        CasADi forward AD (``jtimes``) of the discrete kernel scheme in the rates' direction.
    fd : (Ku_t, Km_t)
        Central differences of the kernels, parameters moved by ``+- eps`` times the rates.
    scale : float
        ``max |b2a|`` (the reference for the relative errors).
    """

    N: int
    eps: float
    b2a: tuple[Array, Array]
    ad: tuple[Array, Array]
    fd: tuple[Array, Array]
    scale: float

    @staticmethod
    def _diff(p: tuple[Array, Array], q: tuple[Array, Array]) -> float:
        return float(max(np.nanmax(np.abs(p[0] - q[0])), np.nanmax(np.abs(p[1] - q[1]))))

    @property
    def ad_error(self) -> float:
        """``max |b2a - ad| / scale``."""
        return self._diff(self.b2a, self.ad) / self.scale

    @property
    def fd_error(self) -> float:
        """``max |b2a - fd| / scale``."""
        return self._diff(self.b2a, self.fd) / self.scale


def kernel_rate_crosscheck(plant: Plant2x2, rates: ParameterRates, N: int, *,
                           eps: float = 1e-6) -> RateCheck:
    r"""The kernels' time derivative from eq. (B2a), from CasADi AD and by finite differences.

    :math:`K_t = \frac{d}{ds} K(c + s c_t, r + s \dot r)|_{s=0}` three ways on the grid
    ``N``: the rate solver (:meth:`KernelSolver.triangle` with rates), forward AD of the CasADi
    kernel scheme (:func:`hyperno.discretize.build_kernel_functions`), and a central difference
    with step ``eps``. The first two agree to round-off when (B2a) is discretized as the exact
    derivative of the scheme; the third to :math:`O(\epsilon^2)` plus round-off
    :math:`O(10^{-16}/\epsilon)`.
    """
    eps = check_positive("eps", eps)
    solver = KernelSolver(plant.lam, plant.mu, N, backend="numpy")
    x = solver.x
    c, ct = plant.sample(x), rates.sample(x)
    r, rt = plant.r, rates.r_t
    b2a = [np.array(K) for K in solver.triangle(c, r, ct, rt)[2:]]
    hi = [np.array(K) for K in solver.triangle(c + eps * ct, r + eps * rt)]
    lo = [np.array(K) for K in solver.triangle(c - eps * ct, r - eps * rt)]
    fd = tuple((p - q) / (2 * eps) for p, q in zip(hi, lo, strict=True))
    tri, _ = build_kernel_functions(GoursatScheme(plant.lam, plant.mu, N))
    syms = [ca.MX.sym(f"c{j}", N + 1) for j in range(4)] + [ca.MX.sym("r")]
    out = tri(*syms)
    p = ca.vertcat(*syms)
    dirs = ca.vertcat(*[ca.DM(ct[j]) for j in range(4)], ca.DM(rt))
    jt = ca.Function("jt", syms, [ca.jtimes(ca.vec(K), p, dirs) for K in out])
    vals = jt(*[ca.DM(cj) for cj in c], r)
    n = N + 1
    ii, jj = np.nonzero(np.tri(n, dtype=bool))
    ad = []
    for v in vals:
        S = np.array(v).reshape((n, n), order="F")  # column i is row i, position k = i - j
        K = np.full((n, n), np.nan)
        K[ii, jj] = S[ii - jj, ii]
        ad.append(K)
    scale = float(max(np.nanmax(np.abs(b2a[0])), np.nanmax(np.abs(b2a[1])), 1e-300))
    return RateCheck(N=N, eps=eps, b2a=(b2a[0], b2a[1]), ad=(ad[0], ad[1]),
                     fd=(fd[0], fd[1]), scale=scale)
