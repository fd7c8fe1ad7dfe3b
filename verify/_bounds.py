r"""K-bar, L-bar and Gamma-bar over a compact parameter set, each estimated from below and above.

Lemma 2 of the paper bounds the backstepping kernels uniformly over the set
:class:`~hyperno.verify.ParameterSet` that the projection keeps the estimates in, and Theorem 3
needs the constants numerically. Every constant here is reported as a :class:`BoundEstimate`:
a *lower* estimate (the kernel of an actual plant of the set, found by random sampling and then
maximized with IPOPT, recomputed independently on a finer grid) and *upper* estimates, with the
gap between them.

Upper estimate 1: Gronwall bound along characteristics
--------------------------------------------------------
Write :math:`a = \bar c_3/(\lambda+\mu)`, :math:`\bar\rho = \lambda \bar r/\mu`,
:math:`A = \bar c_1 + \bar c_4`, and let :math:`\varphi(x)`, :math:`\psi(x)` be the suprema of
:math:`|K^u|`, :math:`|K^m|` over :math:`\{(x', \xi): \xi \le x' \le x\}` (non-decreasing in x).
Integrating the kernel equations (ERRATA item 1) along their characteristics,

* :math:`K^u` along :math:`(\mu, -\lambda)` from the diagonal point :math:`(p, p)`, with
  :math:`ds = dx'/\mu`:
  :math:`K^u(x,\xi) = -\frac{c_3(p)}{\lambda+\mu} + \frac1\mu\int_p^x
  [(c_1(\xi') - c_4(x')) K^u + c_3(\xi') K^m]\,dx'`;
* :math:`K^m` along :math:`(1, 1)` from :math:`(x - \xi, 0)`:
  :math:`K^m(x,\xi) = \frac{\lambda r}{\mu} K^u(x-\xi, 0) + \frac1\mu\int_{x-\xi}^x
  [c_2(\xi') K^u + (c_4(\xi') - c_4(x')) K^m]\,dx'`,

and bounding every coefficient by its sup (:math:`|c_4(\xi') - c_4(x')| \le 2\bar c_4`) and every
integral over :math:`[0, x]`:

.. math::

    \varphi(x) \le a + I_\varphi(x), \quad
    I_\varphi = \frac1\mu\int_0^x (A\varphi + \bar c_3 \psi), \qquad
    \psi(x) \le \bar\rho\,\varphi(x) + I_\psi(x), \quad
    I_\psi = \frac1\mu\int_0^x (\bar c_2 \varphi + 2 \bar c_4 \psi).

With :math:`y = a + I_\varphi` this gives :math:`z = (y, I_\psi)`,
:math:`z' \le P z`, :math:`z(0) = (a, 0)`,

.. math::

    P = \frac1\mu \begin{pmatrix} A + \bar c_3 \bar\rho & \bar c_3 \\
        \bar c_2 + 2 \bar c_4 \bar\rho & 2 \bar c_4 \end{pmatrix} \ge 0,

and since :math:`P` is non-negative (a cooperative system) the comparison lemma gives
:math:`z(x) \le e^{P x} z(0)`, so :math:`\sup|K^u| \le y(1)` and
:math:`\sup|K^m| \le \bar\rho\,y(1) + I_\psi(1)`. This uses :math:`\bar c_i, \bar r, \lambda, \mu`
only and holds for merely bounded coefficients; it is loose (exponentially, in the growth
rate) because every characteristic is charged the length of the whole interval.

Upper estimate 2: the majorant kernel (successive approximations)
-----------------------------------------------------------------
The Picard iterates of the characteristic integral equations above are dominated, point by
point, by those of the same equations with every coefficient replaced by a non-negative
majorant, so the kernels are dominated by the majorant problem's solution
:math:`(\bar U, \bar M)`:

.. math::

    \mu\bar U_x - \lambda\bar U_\xi = (\bar c_1 + \bar c_4 + \bar c_4'(x - \xi))\bar U
        + \bar c_3 \bar M, \quad
    \mu(\bar M_x + \bar M_\xi) = \bar c_2 \bar U + \bar c_4'(x - \xi)\bar M,

    \bar U(x, x) = a, \qquad \bar M(x, 0) = \bar\rho\,\bar U(x, 0),

using :math:`|c_4(\xi) - c_4(x)| \le \bar c_4'(x - \xi)` from the smoothness class. It is the
kernel of the (out-of-set) plant :math:`c_1 = \bar c_1 + \bar c_4 - \bar c_4' s`,
:math:`c_2 = -\bar c_2`, :math:`c_3 = -\bar c_3`, :math:`c_4 = -\bar c_4' s`, :math:`r = -\bar r`,
whose :math:`(K^u, -K^m) = (\bar U, \bar M)`, so the exact solver computes it; the reported
value adds the solver's own Richardson error estimate. It is sharp up to the
:math:`\bar c_4'` terms: for :math:`\bar c_4' = 0` the constant plant at the bounds attains it.

Upper estimate 3: the exponentially weighted majorant (no smoothness)
----------------------------------------------------------------------
With the constant majorant :math:`\kappa = 2\bar c_4 \ge |c_4(\xi) - c_4(x)|` in the
:math:`K^m` equation instead, the majorant system is solved exactly through
:math:`(\bar U, \bar M) = e^{\kappa x/\mu}(\tilde U, \tilde M)`: the weight removes the
:math:`\kappa` term from the :math:`K^m` equation, turns :math:`\bar c_1 + \bar c_4` into
:math:`\bar c_1 - \bar c_4` in the :math:`K^u` equation, keeps the boundary condition and
multiplies the diagonal data by :math:`e^{-\kappa x/\mu} \le 1`. Replacing that data by
:math:`a` (larger; the solution operator is positive even for a negative zeroth-order
coefficient, by its integrating factor) gives the kernel of the plant
:math:`c_1 = \bar c_1 - \bar c_4`, :math:`c_2 = -\bar c_2`, :math:`c_3 = -\bar c_3`,
:math:`c_4 = 0`, :math:`r = -\bar r`, and
:math:`|K(x, \xi)| \le e^{\kappa x/\mu} |K_{\tilde P}(x, \xi)|`. Both majorants hold point by
point, so their pointwise minimum does too; the reported majorant is the sup of that minimum.

L-bar
-----
The inverse kernels solve :math:`L^u = K^u + \int_\xi^x K^m(x,s) L^u(s,\xi) ds` (and the same
for :math:`L^m`), a Volterra equation with a non-negative majorant kernel, so
:math:`|L^{u,m}| \le \bar L^{u,m}`, the resolvent of the pointwise majorant
:math:`(\bar U, \bar M)`, and by Gronwall :math:`|L| \le \bar K e^{\bar K^m}`. Both grow like
the exponential of :math:`\bar K^m` and are useless (reported as ``inf``) once that is large: the
trapezoid resolvent is then not grid-converged either (checked against every second point), and
the actual inverse kernels of such plants are not grid-converged at ``N = 200`` (for the
``paper-2x2`` maximizer sup |L| is 3738, 452, 109, 69 at N = 100, 200, 400, 800), so the lower
estimate only keeps candidates whose inverse kernels agree to 2% on ``N`` and ``N/2``.
Gamma-bar = 1 + L-bar.

Upper estimate of L-bar from the inverse kernels' own Goursat system
--------------------------------------------------------------------
The inverse transformation :math:`m = z + \int_0^x L^u u\,d\xi + \int_0^x L^m z\,d\xi` must
map the target system (:math:`z_t = \mu z_x + c_4(x) z`, and the plant's own
:math:`u_t = -\lambda u_x + c_1 u + c_2 m`) onto the plant's
:math:`m_t = \mu m_x + c_3 u + c_4 m`, with :math:`u(0) = r m(0) = r z(0)`. Differentiating,
integrating by parts and writing the :math:`c_2(\xi) m(\xi)` under the integral through the
inverse transformation again (this is where the target system's :math:`\omega = c_2 L^u`,
:math:`\kappa = c_2 L^m` come from), the coefficients of :math:`u(x)`, of :math:`z(0)` and of
:math:`u(\xi)`, :math:`z(\xi)` under the integrals vanish iff

.. math::

    \mu L^u_x - \lambda L^u_\xi &= (c_1(\xi) - c_4(x)) L^u
        + \int_\xi^x L^u(x, s) c_2(s) L^u(s, \xi)\,ds, \\
    \mu (L^m_x + L^m_\xi) &= (c_4(\xi) - c_4(x)) L^m + c_2(\xi) L^u
        + \int_\xi^x L^u(x, s) c_2(s) L^m(s, \xi)\,ds, \\
    L^u(x, x) &= -\frac{c_3(x)}{\lambda + \mu}, \qquad
    L^m(x, 0) = \frac{\lambda r}{\mu} L^u(x, 0).

(:math:`c_3` enters through the diagonal only; the coupling is quadratic, through the target
system's integral terms. ``tests/test_bounds.py`` checks these equations on the resolvent of a
varying-coefficient plant: the residuals fall at second order.) Along the characteristics these
are Volterra integral equations whose right-hand sides are increasing in :math:`|L|` when every
coefficient is replaced by its majorant, so by the majorant method (Picard iterates dominated
term by term, the dominating iterates increasing) :math:`|L^u| \le \Lambda^u`,
:math:`|L^m| \le \Lambda^m` for the non-negative solution of

.. math::

    \mu\Lambda^u_x - \lambda\Lambda^u_\xi = (\bar c_1 + \bar c_4)\Lambda^u
        + \bar c_2\int\Lambda^u\Lambda^u, \quad
    \mu(\Lambda^m_x + \Lambda^m_\xi) = 2\bar c_4\Lambda^m + \bar c_2\Lambda^u
        + \bar c_2\int\Lambda^u\Lambda^m,

    \Lambda^u(x, x) = \frac{\bar c_3}{\lambda + \mu}, \qquad
    \Lambda^m(x, 0) = \bar\rho\,\Lambda^u(x, 0),

the limit of the dominating iterates, which lies below every non-negative solution (the
iteration is monotone), in particular below the plant's inverse kernels below, which are
checked to be non-negative. The weight of upper estimate 3,
:math:`\Lambda^m = e^{2\bar c_4 x/\mu}\tilde\Lambda^m`, removes the :math:`2\bar c_4` term
(:math:`e^{2\bar c_4 (s - x)/\mu} \le 1` under the integral, and the boundary datum only
shrinks), and :math:`(\Lambda^u, \tilde\Lambda^m)` is then at most the pair of inverse
kernels (a non-negative solution of the weighted system) of the (out-of-set) constant
plant :math:`c_1 = \bar c_1 + \bar c_4`, :math:`c_2 = +\bar c_2`,
:math:`c_3 = -\bar c_3`, :math:`c_4 = 0`, :math:`r = +\bar r`
(:func:`inverse_majorant_plant`), whose every source is non-negative. So

.. math::

    |L^u| \le L^u_P, \qquad |L^m(x, \xi)| \le e^{2\bar c_4 x/\mu} L^m_P(x, \xi),

computed by the exact solver and the resolvent on ``N`` and ``N/2`` (and ``N/4`` to check the
second order), raised by the Richardson estimate :math:`|L_N - L_{N/2}|/3` of their error
(:func:`inverse_majorant`). Unlike the resolvent of the majorant it grows with the
coefficients, not with :math:`e^{\bar K}`. It is attained where :math:`c_1 = c_2 = c_4 = 0`
(then :math:`L^u = -c_3(p)/(\lambda+\mu)` and :math:`L^m = (\lambda r/\mu) L^u(x-\xi, 0)`
exactly, as for ``paper-arz``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno._executor import run_tasks
from hyperno._validation import ParameterError, check_int
from hyperno.discretize import (
    GoursatScheme,
    KernelSolution,
    KernelSolver,
    build_kernel_functions,
    inverse_kernels,
    solve_kernels,
)
from hyperno.symbolic import Plant2x2

from ._majorants import (
    Majorant,
    _sup_with_error,
    gronwall_kernel_bound,
    inverse_majorant,
    majorant_kernels,
    majorant_plant,
)
from ._parameter_set import ParameterSet, chebyshev_matrices

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class BoundEstimate:
    """A constant of the proof, estimated from below and from above.

    Attributes
    ----------
    name : str
    lower : float
        Attained by an actual plant of the set (its kernel recomputed on a fine grid, less the
        solver's error estimate).
    upper : float
        The smallest of the upper estimates in ``uppers``.
    uppers : dict
        Each upper estimate by method.
    lower_method, upper_method : str
    seconds : float
        Wall time to compute both.
    converged : bool
        Whether the maximization behind ``lower`` converged (IPOPT success for at least one
        start); ``False`` means the lower value is only the best sample.
    notes : str
    """

    name: str
    lower: float
    upper: float
    uppers: dict[str, float]
    lower_method: str
    upper_method: str
    seconds: float
    converged: bool
    notes: str = ""
    failure: str = "NLP NOT converged: lower is the best sample"
    """What ``converged = False`` means for this constant."""

    @property
    def gap(self) -> float:
        """``upper / lower`` (inf if the lower estimate is zero)."""
        return self.upper / self.lower if self.lower > 0 else math.inf

    @property
    def value(self) -> float:
        """The value to use in the proof's constants: the (conservative) upper estimate."""
        return self.upper

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "lower": self.lower, "upper": self.upper,
                "uppers": dict(self.uppers), "gap": self.gap, "lower_method": self.lower_method,
                "upper_method": self.upper_method, "seconds": self.seconds,
                "converged": self.converged, "notes": self.notes, "failure": self.failure}

    def __str__(self) -> str:
        conv = "" if self.converged else f" ({self.failure})"
        others = ", ".join(f"{k} {v:.4g}" for k, v in self.uppers.items()) or "not computed"
        return (f"{self.name}: {self.lower:.4g} <= {self.name} <= {self.upper:.4g} "
                f"(gap {self.gap:.3g}x; lower: {self.lower_method}; upper: {others}; "
                f"{self.seconds:.1f} s){conv}")


@dataclass(frozen=True, kw_only=True)
class LowerSearchOptions:
    """How the lower estimates search the set."""

    samples: int = 64
    """Random plants of the Chebyshev subset (half at the constant corners)."""
    starts: int = 3
    """IPOPT multistart: the best samples (distinct) start a local maximization each."""
    N_sample: int = 40
    """Grid of the sampled kernels."""
    N_nlp: int = 24
    """Grid of the CasADi kernel scheme the NLP differentiates through (moderate, so that
    IPOPT with exact gradients and a limited-memory Hessian takes seconds)."""
    N_check: int = 200
    """Grid of the independent recomputation (extrapolated, with error estimate)."""
    max_iter: int = 200
    seed: int = 0
    backend: str = "compiled"
    """Backend of the sampled and recomputed kernels."""


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """Where the sampling and multistart runs of the bounds execute
    (:func:`hyperno._executor.run_tasks`, the executor of dataset generation too). The results
    do not depend on it."""

    workers: int = 1
    """1 (the default): in this process; more: that many spawned local processes. In-process
    is the default because it was faster for the presets' work (paper-2x2: 25 s against 65 s on
    2 processes, 2026-12-14, 2-core dev VM, ``docs/bounds.md``)."""
    scheduler: Any = None
    """A Dask distributed scheduler address or ``Client`` (overrides ``workers``)."""
    progress: bool = False
    """Show tqdm progress bars."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "workers", check_int("workers", self.workers, low=1))


def _nlp_task(pset: ParameterSet, start: Maximizer, opts: LowerSearchOptions
              ) -> tuple[NDArray[np.float64] | None, bool, str]:
    """:func:`_nlp_maximize`, with IPOPT failing outright reported rather than raised."""
    try:
        return _nlp_maximize(pset, start, opts)
    except RuntimeError as exc:
        return None, False, f"error: {exc}"


@dataclass(frozen=True, kw_only=True)
class Maximizer:
    """A plant of the set and where its kernel is largest."""

    z: NDArray[np.float64] = field(repr=False)
    kernel: str
    i: int
    j: int
    value: float
    sign: float
    L: float
    """sup of the inverse kernels of this plant (same grid)."""
    source: str


def _sup_point(Ku: NDArray[np.float64], Km: NDArray[np.float64]
               ) -> tuple[str, int, int, float, float]:
    best = ("Ku", 0, 0, -1.0, 1.0)
    for name, K in (("Ku", Ku), ("Km", Km)):
        A = np.abs(K)
        idx = np.unravel_index(int(np.nanargmax(A)), A.shape)
        if A[idx] > best[3]:
            best = (name, int(idx[0]), int(idx[1]), float(A[idx]), float(np.sign(K[idx]) or 1))
    return best


def _sample_search(pset: ParameterSet, opts: LowerSearchOptions, run: RunOptions | None = None
                   ) -> list[Maximizer]:
    """The samples of the set, ranked by their largest kernel value; chunks of them go through
    :func:`hyperno._executor.run_tasks` (same result whatever the executor)."""
    run = run or RunOptions()
    rng = np.random.default_rng(opts.seed)
    Z = pset.sample(rng, opts.samples)
    n_chunks = 1 if run.scheduler is None and run.workers == 1 else min(len(Z), 4 * run.workers)
    chunks = [c for c in np.array_split(Z, n_chunks) if len(c)]
    done = dict(run_tasks(_sample_chunk, [(pset, opts, c) for c in chunks], workers=run.workers,
                          scheduler=run.scheduler,
                          progress="K-bar samples" if run.progress else None))
    out = [m for k in range(len(chunks)) for m in done[k]]
    out.sort(key=lambda m: -m.value)
    return out


def _sample_chunk(pset: ParameterSet, opts: LowerSearchOptions, Z: NDArray[np.float64]
                  ) -> list[Maximizer]:
    """Kernels, their largest value and the inverse kernels' sup at the samples ``Z``."""
    solver = KernelSolver(pset.lam, pset.mu, opts.N_sample, backend=opts.backend)  # type: ignore[arg-type]
    x = solver.x
    out = []
    for z in Z:
        Ku, Km = solver.triangle(pset.coefficients(z, x), float(z[-1]))
        name, i, j, v, sg = _sup_point(Ku, Km)
        Lu, Lm = inverse_kernels(KernelSolution(x=x, Ku=Ku, Km=Km, plant=None,  # type: ignore[arg-type]
                                                kernel_form="corrected", backend=opts.backend))
        L = float(max(np.nanmax(np.abs(Lu)), np.nanmax(np.abs(Lm))))
        out.append(Maximizer(z=z, kernel=name, i=i, j=j, value=v, sign=sg, L=L, source="sample"))
    return out


def _nlp_maximize(pset: ParameterSet, start: Maximizer, opts: LowerSearchOptions
                  ) -> tuple[NDArray[np.float64], bool, str]:
    """Maximize ``s K(x_i, xi_j)`` over the Chebyshev subset from ``start`` with IPOPT."""
    N = opts.N_nlp
    scheme = GoursatScheme(pset.lam, pset.mu, N)
    triangle, _ = build_kernel_functions(scheme)
    x = np.arange(N + 1) / N
    V, _ = chebyshev_matrices(pset.degree, x)
    xc = pset.constraint_points()
    Vc, Dc = chebyshev_matrices(pset.degree, xc)
    z = ca.MX.sym("z", pset.n_vars)
    d = pset.degree + 1
    cs: list[Any] = [ca.MX.zeros(N + 1, 1) for _ in range(4)]
    g, lbg, ubg = [], [], []
    for k, i in enumerate(pset.active):
        zi = z[k * d:(k + 1) * d]
        cs[i] = ca.mtimes(ca.DM(V), zi)
        g += [ca.mtimes(ca.DM(Vc), zi), ca.mtimes(ca.DM(Dc), zi)]
        lbg += [-pset.c_bounds[i]] * len(xc) + [-pset.slope_bounds[i]] * len(xc)
        ubg += [pset.c_bounds[i]] * len(xc) + [pset.slope_bounds[i]] * len(xc)
    Ku, Km = triangle(*cs, z[-1])
    # storage order: column i is row i, position k = i - j
    i0 = round(start.i * N / opts.N_sample)
    j0 = min(round(start.j * N / opts.N_sample), i0)
    K = Ku if start.kernel == "Ku" else Km
    # log scale: the kernel grows exponentially in the coefficients; the start is feasible and
    # close to a maximum, so IPOPT starts with a small barrier and no push off the bounds
    f = -ca.log(ca.fmax(start.sign * K[i0 - j0, i0], 1e-300))
    lbx = [-math.inf] * (pset.n_vars - 1) + [-pset.r_bound]
    ubx = [math.inf] * (pset.n_vars - 1) + [pset.r_bound]
    nlp = {"x": z, "f": f, "g": ca.vertcat(*g) if g else ca.MX.zeros(0, 1)}
    ipopt = {"print_level": 0, "max_iter": opts.max_iter, "tol": 1e-6, "acceptable_tol": 1e-4,
             "acceptable_iter": 5,
             "hessian_approximation": "limited-memory", "sb": "yes", "mu_init": 1e-4,
             "bound_push": 1e-6, "bound_frac": 1e-6, "warm_start_init_point": "yes"}
    solver = ca.nlpsol("kbar", "ipopt", nlp, {"ipopt": ipopt, "print_time": False})
    res = solver(x0=start.z, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    stats = solver.stats()
    return np.array(res["x"]).ravel(), bool(stats["success"]), str(stats["return_status"])


def _recompute(pset: ParameterSet, z: NDArray[np.float64], opts: LowerSearchOptions
               ) -> tuple[NDArray[np.float64], KernelSolution, float]:
    """Scale ``z`` into the set (checked on a fine grid) and solve it on ``N_check``
    (extrapolated): returns the admissible ``z``, its solution and ``sup|K| - error``."""
    z = pset.scale_into(z)
    plant = pset.plant(z)
    bad = pset.violations(plant)
    if bad:
        raise RuntimeError(f"a maximizer left the set after scaling: {bad}")
    sol = solve_kernels(plant, opts.N_check, backend=opts.backend,  # type: ignore[arg-type]
                        extrapolate=True, error_estimate=True)
    su, sm, eu, em = _sup_with_error(sol)
    return z, sol, max(su - eu, sm - em)


def _inverse_sup(sol: KernelSolution) -> float:
    Lu, Lm = inverse_kernels(sol)
    return float(max(np.nanmax(np.abs(Lu)), np.nanmax(np.abs(Lm))))


def _converged_inverse_sup(plant: Plant2x2, N: int, backend: str, rtol: float = 0.02
                           ) -> float | None:
    """``sup |L|`` on grid ``N`` if it agrees with grid ``N/2`` to ``rtol``, else ``None``."""
    a = _inverse_sup(solve_kernels(plant, N, backend=backend))  # type: ignore[arg-type]
    b = _inverse_sup(solve_kernels(plant, N // 2, backend=backend))  # type: ignore[arg-type]
    return a if abs(a - b) <= rtol * a else None


def _majorant_resolvent(maj: Majorant, pset: ParameterSet, rtol: float = 0.02
                        ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """Resolvent of the majorant kernels (non-negative; monotone in both), or ``(None, None)``
    unless it is non-negative and agrees with the one on every second point to ``rtol``."""
    def res(U: NDArray[np.float64], M: NDArray[np.float64], x: NDArray[np.float64]
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return inverse_kernels(KernelSolution(x=x, Ku=U, Km=M, plant=majorant_plant(pset),
                                              kernel_form="corrected", backend="numpy"))
    Lu, Lm = res(maj.U, maj.M, maj.x)
    Lu2, Lm2 = res(maj.U[::2, ::2], maj.M[::2, ::2], maj.x[::2])
    top = float(max(np.nanmax(Lu), np.nanmax(Lm)))
    top2 = float(max(np.nanmax(Lu2), np.nanmax(Lm2)))
    ok = (np.nanmin(Lu) >= 0 and np.nanmin(Lm) >= 0 and math.isfinite(top)
          and abs(top - top2) <= rtol * top)
    return (Lu, Lm) if ok else (None, None)


@dataclass(frozen=True, kw_only=True)
class KernelBounds:
    """K-bar, L-bar and Gamma-bar of a parameter set, with the plants behind the lower
    estimates."""

    pset: ParameterSet
    K: BoundEstimate
    L: BoundEstimate
    Gamma: BoundEstimate
    maximizer: NDArray[np.float64] = field(repr=False)
    """Variables of the plant that attains the lower K-bar (see :meth:`ParameterSet.plant`)."""
    nlp_status: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"set": self.pset.name, "K_bar": self.K.to_dict(), "L_bar": self.L.to_dict(),
                "Gamma_bar": self.Gamma.to_dict(), "maximizer": self.maximizer.tolist(),
                "nlp_status": list(self.nlp_status)}

    def __str__(self) -> str:
        return "\n".join(str(b) for b in (self.K, self.L, self.Gamma))


def kernel_bounds(pset: ParameterSet, options: LowerSearchOptions | None = None, *,
                  run: RunOptions | None = None) -> KernelBounds:
    """Estimate K-bar, L-bar and Gamma-bar over ``pset`` from below and above (module docstring).

    Parameters
    ----------
    pset : ParameterSet
    options : LowerSearchOptions, optional
    run : RunOptions, optional
        Executor of the sampling and of the IPOPT starts (default: this process).

    Returns
    -------
    KernelBounds
    """
    opts = options or LowerSearchOptions()
    t0 = time.perf_counter()
    # upper estimates
    gu, gm = gronwall_kernel_bound(pset)
    maj = majorant_kernels(pset, opts.N_check, opts.backend)
    uppers = {"Gronwall": max(gu, gm), **maj.sups}
    t_upper = time.perf_counter() - t0
    # lower estimates: samples, then IPOPT from the best distinct ones
    t1 = time.perf_counter()
    ranked = _sample_search(pset, opts, run)
    best_z, _, best = _recompute(pset, ranked[0].z, opts)
    method = f"best of {opts.samples} samples"
    statuses: list[str] = []
    converged = False
    starts: list[Maximizer] = []
    for m in ranked:
        if len(starts) >= opts.starts:
            break
        if all(np.linalg.norm(m.z - s.z) > 1e-6 * (1 + np.linalg.norm(s.z)) for s in starts):
            starts.append(m)
    run = run or RunOptions()
    found = dict(run_tasks(_nlp_task, [(pset, s, opts) for s in starts], workers=run.workers,
                           scheduler=run.scheduler,
                           progress="IPOPT starts" if run.progress else None))
    for k in range(len(starts)):
        z, ok, status = found[k]
        statuses.append(status)
        if z is None:  # IPOPT failed outright: reported, the samples kept
            continue
        converged |= ok
        z, _, v = _recompute(pset, z, opts)
        if v > best:
            best, best_z, method = v, z, f"IPOPT from {opts.starts} of {opts.samples} samples"
    t_lower = time.perf_counter() - t1
    note = (f"lower recomputed at N = {opts.N_check} (extrapolated, less its error estimate), "
            f"NLP at N = {opts.N_nlp}, Chebyshev degree {pset.degree}")
    Kb = BoundEstimate(name="K_bar", lower=best, upper=min(uppers.values()), uppers=uppers,
                       lower_method=method, upper_method=min(uppers, key=uppers.get),
                       seconds=t_upper + t_lower, converged=converged, notes=note)
    # L-bar: inverse kernels of candidate plants, kept only where grid-converged (the
    # trapezoid resolvent needs h |Km| small), and the resolvent of the majorant
    t2 = time.perf_counter()
    L_low, rejected = 0.0, 0
    for z in [best_z] + [m.z for m in ranked]:
        v = _converged_inverse_sup(pset.plant(pset.scale_into(z)), opts.N_check, opts.backend)
        if v is None:
            rejected += 1
        else:
            L_low = max(L_low, v)
    Mu, Mm = _majorant_resolvent(maj, pset)
    L_maj = math.inf if Mu is None else float(max(np.nanmax(Mu), np.nanmax(Mm)))
    L_gr = max(gu, gm) * math.exp(gm) if gm < 700 else math.inf  # overflow: no bound
    try:
        L_inv = inverse_majorant(pset, opts.N_check - opts.N_check % 4, opts.backend).sup
    except (RuntimeError, ParameterError) as exc:  # not converged, or N_check < 8
        log.warning("L-bar inverse-kernel majorant not available: %s", exc)
        L_inv = math.inf
    Luppers = {"Gronwall": L_gr, "majorant resolvent": L_maj,
               "inverse-kernel majorant": L_inv}
    secs = time.perf_counter() - t2
    note = ("lower: candidates whose inverse kernels agree to 2% on N and N/2 "
            f"({rejected} of {1 + len(ranked)} rejected as not grid-converged); upper: "
            "inverse kernels of the constant majorant plant of the inverse Goursat system "
            "(weighted, plus its Richardson error), the resolvent of the pointwise majorant "
            "(inf when it is not grid-converged), Gronwall K-bar exp(K-bar_m) (inf on overflow)")
    Lb = BoundEstimate(name="L_bar", lower=L_low, upper=min(Luppers.values()), uppers=Luppers,
                       lower_method="inverse kernels of the K-bar maximizer and the samples",
                       upper_method=min(Luppers, key=Luppers.get), seconds=secs,
                       converged=L_low > 0, notes=note,
                       failure="no grid-converged candidate: no lower estimate")
    Gb = BoundEstimate(name="Gamma_bar", lower=1 + Lb.lower, upper=1 + Lb.upper,
                       uppers={k: 1 + v for k, v in Luppers.items()},
                       lower_method="1 + L_bar lower", upper_method=Lb.upper_method,
                       seconds=0.0, converged=Lb.converged, notes="Gamma-bar = 1 + L-bar",
                       failure=Lb.failure)
    log.info("K-bar for %s: %s", pset.name, Kb)
    return KernelBounds(pset=pset, K=Kb, L=Lb, Gamma=Gb, maximizer=best_z,
                        nlp_status=tuple(statuses))


