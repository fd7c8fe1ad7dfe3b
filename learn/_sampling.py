r"""The two generators of kernel samples: the set of the theorem and the paper's trajectories.

Both are frozen keyword-only dataclasses (their fields are recorded in the dataset's manifest)
with a method that turns one draw's random generator into samples. Neither solves kernels: the
dataset module calls the exact :class:`~hyperno.discretize.KernelSolver` on what they return.

- :class:`TheoremSet` (set (b)): direct samples of the compact parameter set of the stability
  theorem, smooth functions with :math:`\|c_i\|_\infty \le \bar c_i` and :math:`|r| \le \bar r`.
- :class:`PaperSet` (set (a)): the paper's Section 5.1 recipe, random
  :math:`(\sigma_1..\sigma_4, r)`, one exact adaptive closed loop per draw, the estimates
  :math:`(\hat c, \hat r)` recorded along the trajectory.
- :class:`ArzSet` (set (a) for ARZ, Section 5.2): random :math:`\tau`, one exact adaptive ARZ
  loop per draw.
- :class:`FamilySet`: direct draws of the paper's family, :math:`(\sigma, r)` uniform in the
  paper's box widened by a margin, the coefficients of ``paper_2x2_plant(sigma, r)``.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.polynomial import chebyshev as cheb
from numpy.typing import NDArray

from hyperno._validation import (
    ParameterError,
    check_choice,
    check_int,
    check_interval,
    check_positive,
    check_sequence,
)

logger = logging.getLogger("hyperno.learn")

GENERATORS: tuple[str, ...] = ("theorem", "paper", "arz", "family")
ON_BLOWUP: tuple[str, ...] = ("keep", "error")
"""What a trajectory set does with a draw whose loop blows up (``on_blowup``)."""


def _check_horizon(gen: Any) -> None:
    """Check and convert the ``T``, ``dt`` and ``record_every`` fields of a trajectory set."""
    from hyperno.discretize.loop._driver import check_timing

    object.__setattr__(gen, "T", check_positive("T", gen.T))
    object.__setattr__(gen, "dt", check_positive("dt", gen.dt))
    object.__setattr__(gen, "record_every", check_int("record_every", gen.record_every, low=1))
    # the loop's own check (T a whole number of steps dt, dt <= T), here so that a dataset
    # spec that cannot run is refused before anything is written
    check_timing(gen.T, gen.dt, gen.record_every, 0.0)


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass(frozen=True, kw_only=True)
class TheoremSet:
    r"""Set (b): smooth random coefficients inside the theorem's bounds.

    Each coefficient is a random Chebyshev series on :math:`[0, 1]`,

    .. math::

        f(x) = \sum_{k=0}^{d} a_k T_k(2x - 1), \qquad a_k \sim \mathcal N(0, (1 + k)^{-2p}),

        c_i = s_i \bar c_i \, f_i / \|f_i\|_\infty, \quad s_i \sim U(0, 1), \qquad
        r \sim U(-\bar r, \bar r),

    so :math:`\|c_i\|_\infty = s_i \bar c_i \le \bar c_i` on the whole interval, not only on the
    grid: the sup norm is taken exactly, over the end points and the real roots of
    :math:`f_i'` in :math:`[0, 1]`. The amplitude :math:`s_i` is uniform so that small and
    near-bound coefficients are both represented.
    """

    c_bounds: tuple[float, float, float, float] = (3.0, 3.0, 3.0, 3.0)
    """Bounds :math:`\\bar c_1..\\bar c_4` (1/s); default: the projection bounds of the
    ``paper-2x2`` scenario, i.e. the set the adaptive estimates live in."""
    r_bound: float = 6.0
    """Bound :math:`\\bar r` (default: the ``paper-2x2`` projection bound)."""
    degree: int = 12
    """Highest Chebyshev degree :math:`d` of each coefficient."""
    decay: float = 1.5
    """Exponent :math:`p` of the coefficient standard deviation :math:`(1 + k)^{-p}`."""

    name = "theorem"

    def __post_init__(self) -> None:
        object.__setattr__(self, "c_bounds",
                           check_sequence("c_bounds", self.c_bounds, 4, check_positive))
        object.__setattr__(self, "r_bound", check_positive("r_bound", self.r_bound))
        object.__setattr__(self, "degree", check_int("degree", self.degree, low=0))
        object.__setattr__(self, "decay", check_positive("decay", self.decay, allow_zero=True))

    def params(self) -> dict:
        """The fields as a JSON-ready dict."""
        return {k: _jsonable(v) for k, v in dataclasses.asdict(self).items()}

    @property
    def bounds(self) -> dict:
        """``{"c_bounds": [...], "r_bound": ...}``."""
        return {"c_bounds": list(self.c_bounds), "r_bound": self.r_bound}

    def speeds(self, lam: float | None, mu: float | None) -> tuple[float, float]:
        """``(lam, mu)``: as given, 1 by default."""
        return (1.0 if lam is None else lam), (1.0 if mu is None else mu)

    def sample(self, rng: np.random.Generator, x: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], float]:
        """One draw: ``c`` of shape (4, N+1) sampled on ``x`` (1/s) and ``r``."""
        k = np.arange(self.degree + 1)
        std = (1.0 + k) ** (-self.decay)
        c = np.empty((4, x.size))
        for i in range(4):
            a = rng.standard_normal(self.degree + 1) * std
            s = rng.uniform(0.0, 1.0)
            sup = chebyshev_sup(a)
            scale = 0.0 if sup == 0.0 else s * self.c_bounds[i] / sup
            c[i] = scale * cheb.chebval(2.0 * x - 1.0, a)
        r = float(rng.uniform(-self.r_bound, self.r_bound))
        return c, r


def chebyshev_sup(a: NDArray[np.float64]) -> float:
    r""":math:`\max_{t \in [-1, 1]} |\sum_k a_k T_k(t)|`, over the end points and the real
    critical points (roots of the derivative) in :math:`[-1, 1]`."""
    a = np.asarray(a, dtype=np.float64)
    points = [np.array([-1.0, 1.0])]
    if a.size > 2:
        roots = cheb.chebroots(cheb.chebder(a))
        real = roots[np.abs(roots.imag) <= 1e-9 * (1.0 + np.abs(roots.real))].real
        points.append(real[(real >= -1.0) & (real <= 1.0)])
    t = np.concatenate(points)
    return float(np.max(np.abs(cheb.chebval(t, a))))


PAPER_SIGMA_RANGES: tuple[tuple[float, float], ...] = ((3.5, 4.5), (0.8, 1.0), (20.0, 21.0),
                                                       (10.0, 11.0))
"""The paper's intervals of :math:`\\sigma_1..\\sigma_4` (Section 5.1)."""
PAPER_R_RANGE: tuple[float, float] = (2.0, 5.0)
"""The paper's interval of the true :math:`r`."""


@dataclass(frozen=True, kw_only=True)
class PaperSet:
    r"""Set (a): the paper's way (Section 5.1 B), one exact adaptive closed loop per draw.

    A draw samples

    .. math::

        \sigma_1 \sim U(3.5, 4.5), \ \sigma_2 \sim U(0.8, 1), \ \sigma_3 \sim U(20, 21), \
        \sigma_4 \sim U(10, 11), \ r \sim U(2, 5),

    builds ``paper_2x2_plant(sigma, r)``, runs :func:`hyperno.simulate` with
    :class:`~hyperno.discretize.AdaptiveBackstepping` and the ``paper-2x2`` scenario's
    adaptation options and initial state, and records :math:`(\hat c, \hat r)` every
    ``record_every`` steps; the kernels are then recomputed from the recorded estimates by the
    exact solver. The paper's dataset is 10 draws of 1000 time points (``T = 10``,
    ``dt = 0.005``, ``record_every = 2`` gives 1001 per draw).
    """

    sigma_ranges: tuple[tuple[float, float], ...] = PAPER_SIGMA_RANGES
    """Intervals of :math:`\\sigma_1..\\sigma_4` (uniform)."""
    r_range: tuple[float, float] = PAPER_R_RANGE
    """Interval of the true :math:`r` (uniform)."""
    T: float = 10.0
    """Horizon of each closed loop (s)."""
    dt: float = 0.005
    """Time step (s); with the scenario's CFL limit in mind for large ``N``."""
    record_every: int = 2
    """Record the estimates every this many steps."""
    scheme: str = "upwind2"
    """Plant scheme of :func:`hyperno.simulate`."""
    on_blowup: str = "keep"
    """What to do with a draw whose exact adaptive loop blows up: ``"keep"`` the estimates
    recorded up to the blow-up (they are valid inputs, inside the projection bounds, and their
    kernels are exact), with ``t_stop`` saying when it stopped and a warning in the log; or
    ``"error"``: raise. It happens on coarse grids: seed 0, draw 1,
    sigma = (4.18, 0.85, 20.6, 10.4), r = 4.47 diverges at t = 1.47 s at N = 8 (upwind1), a
    resolution effect on c3 = sin(1 - 20.6 x) + 1. Since the identifier's exact local flow
    (issue 8) all ten draws of seed 0 converge at N = 20 up to T = 20 s; before it, draw 1
    diverged at N = 20 too."""

    name = "paper"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_ranges",
                           check_sequence("sigma_ranges", self.sigma_ranges, 4, check_interval))
        object.__setattr__(self, "r_range", check_interval("r_range", self.r_range))
        _check_horizon(self)
        from hyperno.discretize import SCHEMES

        check_choice("scheme", self.scheme, SCHEMES)
        check_choice("on_blowup", self.on_blowup, ON_BLOWUP)

    def params(self) -> dict:
        """The fields as a JSON-ready dict, with the scenario's fixed choices spelled out."""
        from hyperno import SCENARIOS

        adaptation = dataclasses.asdict(SCENARIOS["paper-2x2"]().adaptation)
        out = {k: _jsonable(v) for k, v in dataclasses.asdict(self).items()}
        out["scenario"] = "paper-2x2"
        out["initial_state"] = "u0 = sin(2 pi x), m0 = x (paper-2x2)"
        out["adaptation"] = {k: _jsonable(v) if not callable(v) else repr(v)
                             for k, v in adaptation.items()}
        return out

    @property
    def bounds(self) -> dict:
        """The projection bounds of the scenario: where every recorded estimate lies."""
        from hyperno import SCENARIOS

        a = SCENARIOS["paper-2x2"]().adaptation
        return {"c_bounds": list(a.c_bounds), "r_bound": a.r_bound}

    def check_grid(self, lam: float, mu: float, N: int) -> None:
        """Raise :class:`~hyperno.discretize.CFLError` now if ``dt`` is too large for ``N``."""
        from hyperno.discretize import SCHEMES

        SCHEMES[self.scheme].check_cfl(max(lam, mu), self.dt, 1.0 / N)

    def describe_truth(self, row: NDArray[np.float64]) -> dict:
        """The true parameters of a draw from one row of the ``truth`` array."""
        return {"sigma": [float(v) for v in row[:4]], "r": float(row[4])}

    def speeds(self, lam: float | None, mu: float | None) -> tuple[float, float]:
        """``(lam, mu)``: as given, 1 by default (ERRATA item 7)."""
        return (1.0 if lam is None else lam), (1.0 if mu is None else mu)

    def draw(self, rng: np.random.Generator) -> tuple[tuple[float, float, float, float], float]:
        """The true ``(sigma, r)`` of one draw."""
        sigma = tuple(float(rng.uniform(lo, hi)) for lo, hi in self.sigma_ranges)
        r = float(rng.uniform(*self.r_range))
        return sigma, r  # type: ignore[return-value]

    def trajectory(self, rng: np.random.Generator, *, lam: float, mu: float, N: int,
                   solver: object) -> dict[str, NDArray[np.float64]]:
        """Run one draw's adaptive loop; ``{"t", "c", "r", "truth", "t_stop"}`` along it.

        ``c`` has shape (n_t, 4, N+1), ``t`` and ``r`` (n_t,), ``truth`` (n_t, 5) the true
        ``(sigma1..sigma4, r)`` repeated, ``t_stop`` (n_t,) the time the loop ended: ``T``, or
        earlier if it blew up (see ``on_blowup``).
        """
        from hyperno import (
            SCENARIOS,
            AdaptiveBackstepping,
            ExactKernels,
            SimulationBlowUp,
            paper_2x2_plant,
        )
        from hyperno import simulate as run

        sigma, r = self.draw(rng)
        sc = SCENARIOS["paper-2x2"]()
        plant = paper_2x2_plant(sigma, r, lam=lam, mu=mu)
        ctrl = AdaptiveBackstepping(provider=ExactKernels(solver), options=sc.adaptation)
        try:
            res = run(plant, ctrl, T=self.T, dt=self.dt, N=N, u0=sc.u0, m0=sc.m0,
                      scheme=self.scheme, record_every=self.record_every)
            t_stop = self.T
        except SimulationBlowUp as exc:
            what = (f"the exact adaptive loop of sigma = {sigma}, r = {r} (N = {N}) blew up: "
                    f"{exc}")
            if self.on_blowup == "error" or exc.result is None:
                from ._data import DatasetError

                raise DatasetError(what) from None
            res = exc.result
            t_stop = float(res.t[-1])
            logger.warning("%s; keeping the %d estimates recorded up to t = %.4g s", what,
                           res.t.size, t_stop)
        n_t = res.t.size
        truth = np.tile(np.array([*sigma, r]), (n_t, 1))
        return {"t": np.asarray(res.t, dtype=np.float64), "c": np.asarray(res.c_hat),
                "r": np.asarray(res.r_hat, dtype=np.float64), "truth": truth,
                "t_stop": np.full(n_t, t_stop)}


@dataclass(frozen=True, kw_only=True)
class ArzSet:
    r"""Set (a) for ARZ traffic (paper Section 5.2): one exact adaptive loop per draw.

    A draw samples the relaxation time :math:`\tau \sim U(50, 70)` s, runs
    :func:`hyperno.simulate_arz` on the ``paper-arz`` model with that ``tau`` under
    :class:`~hyperno.discretize.AdaptiveBackstepping` with the scenario's adaptation options
    (only :math:`\hat c_3` is estimated, from the kernel of ``tau_guess = 50`` s), and records
    :math:`(\hat c, \hat r)` every ``record_every`` steps: with ``T = 300`` s and ``dt = 0.1`` s,
    3001 samples per draw, the paper's 30,000 pairs from 10 runs. The transport speeds are the
    model's (:math:`\lambda = v^*/L`, :math:`\mu = (\gamma p^* - v^*)/L` on the unit interval).
    """

    tau_range: tuple[float, float] = (50.0, 70.0)
    """Interval of the true relaxation time (s, uniform)."""
    T: float = 300.0
    """Horizon (s)."""
    dt: float = 0.1
    """Time step (s)."""
    record_every: int = 1
    """Record every this many steps."""
    on_blowup: str = "keep"
    """As in :class:`PaperSet`."""
    fv_scheme: str = "muscl"
    """Finite-volume scheme of the plant (``hyperno.discretize.ARZ_SCHEMES``; the scenario's
    default)."""

    name = "arz"

    def __post_init__(self) -> None:
        lo, hi = check_interval("tau_range", self.tau_range)
        check_positive("tau_range[0]", lo)
        object.__setattr__(self, "tau_range", (lo, hi))
        _check_horizon(self)
        check_choice("on_blowup", self.on_blowup, ON_BLOWUP)
        from hyperno.discretize import ARZ_SCHEMES

        check_choice("fv_scheme", self.fv_scheme, ARZ_SCHEMES)

    @staticmethod
    def _scenario() -> Any:
        from hyperno import SCENARIOS

        return SCENARIOS["paper-arz"]()

    def params(self) -> dict:
        """The fields as a JSON-ready dict, with the scenario's fixed choices spelled out."""
        sc = self._scenario()
        model = {k: _jsonable(v) for k, v in dataclasses.asdict(sc.arz).items() if k != "tau"}
        out = {k: _jsonable(v) for k, v in dataclasses.asdict(self).items()}
        out["scenario"] = "paper-arz"
        out["model"] = model
        out["tau_guess"] = sc.tau_guess
        out["initial_state"] = ("rho = rho* (1 + 0.1 sin(3 pi x/L)), "
                                "v = v* (1 - 0.01 sin(3 pi x/L)) (paper-arz)")
        return out

    @property
    def bounds(self) -> dict:
        a = self._scenario().adaptation
        return {"c_bounds": list(a.c_bounds), "r_bound": a.r_bound}

    def speeds(self, lam: float | None, mu: float | None) -> tuple[float, float]:
        """The model's ``(lam, mu)``; a different ``lam`` or ``mu`` is refused."""
        plant = self._scenario().arz.to_plant2x2()
        for name, given, own in (("lam", lam, plant.lam), ("mu", mu, plant.mu)):
            if given is not None and not np.isclose(given, own, rtol=1e-12, atol=0.0):
                raise ParameterError(f"{name} = {given} does not apply to the ARZ set: the "
                                     f"model fixes {name} = {own:.12g}; leave it out.",
                                     name=name, value=given, allowed=f"None or {own:.12g}")
        return float(plant.lam), float(plant.mu)

    def check_grid(self, lam: float, mu: float, N: int) -> None:
        """Nothing to check before the run (the finite-volume CFL is checked as it runs)."""

    def describe_truth(self, row: NDArray[np.float64]) -> dict:
        return {"tau": float(row[0])}

    def trajectory(self, rng: np.random.Generator, *, lam: float, mu: float, N: int,
                   solver: object) -> dict[str, NDArray[np.float64]]:
        """Run one draw's ARZ loop; the same keys as :meth:`PaperSet.trajectory`, with
        ``truth`` of shape (n_t, 1) holding ``tau``."""
        from hyperno import AdaptiveBackstepping, ExactKernels, SimulationBlowUp, simulate_arz

        tau = float(rng.uniform(*self.tau_range))
        sc = self._scenario()
        arz = dataclasses.replace(sc.arz, tau=tau)
        ctrl = AdaptiveBackstepping(provider=ExactKernels(solver), options=sc.adaptation)
        try:
            res = simulate_arz(arz, ctrl, T=self.T, dt=self.dt, N=N, rho0=sc.rho0, v0=sc.v0,
                               record_every=self.record_every, fv_scheme=self.fv_scheme).loop
            t_stop = self.T
        except SimulationBlowUp as exc:
            what = f"the exact adaptive ARZ loop of tau = {tau} s (N = {N}) blew up: {exc}"
            if self.on_blowup == "error" or exc.result is None:
                from ._data import DatasetError

                raise DatasetError(what) from None
            res = exc.result.loop
            t_stop = float(res.t[-1])
            logger.warning("%s; keeping the %d estimates recorded up to t = %.4g s", what,
                           res.t.size, t_stop)
        n_t = res.t.size
        return {"t": np.asarray(res.t, dtype=np.float64), "c": np.asarray(res.c_hat),
                "r": np.asarray(res.r_hat, dtype=np.float64), "truth": np.full((n_t, 1), tau),
                "t_stop": np.full(n_t, t_stop)}


@dataclass(frozen=True, kw_only=True)
class FamilySet:
    r"""Direct draws of the paper's family: the inputs the best gain model was trained on.

    A draw samples each of :math:`\sigma_1..\sigma_4, r` uniformly from its interval widened by
    ``margin`` times its width on both sides,

    .. math::

        \sigma_i \sim U(a_i - m (b_i - a_i), \; b_i + m (b_i - a_i)),

    and samples the coefficients of ``paper_2x2_plant(sigma, r)`` on the grid (1/s). With
    ``margin = 0`` these are uniform draws of the paper's box itself (the test set of the
    accuracy target); ``margin = 0.1`` (the default) is the training set that met it: a model
    trained on the box itself has its worst errors at the box's faces, where its training draws
    are one-sided (``benchmarks/accuracy.py ablation``, ``docs/datasets.md``).
    """

    sigma_ranges: tuple[tuple[float, float], ...] = PAPER_SIGMA_RANGES
    """Intervals of :math:`\\sigma_1..\\sigma_4` before widening (the paper's)."""
    r_range: tuple[float, float] = PAPER_R_RANGE
    """Interval of :math:`r` before widening (the paper's)."""
    margin: float = 0.1
    """Widening of every interval on both sides, a fraction of its width, in [0, 1]."""

    name = "family"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_ranges",
                           check_sequence("sigma_ranges", self.sigma_ranges, 4, check_interval))
        object.__setattr__(self, "r_range", check_interval("r_range", self.r_range))
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, int | float) or not 0.0 <= float(m) <= 1.0:
            raise ParameterError(name="margin", value=m, allowed="a number in [0, 1]")
        object.__setattr__(self, "margin", float(m))

    def params(self) -> dict:
        """The fields as a JSON-ready dict."""
        out = {k: _jsonable(v) for k, v in dataclasses.asdict(self).items()}
        out["family"] = ("paper_2x2_plant(sigma, r): c1 = cos(s1 arccos x), c2 = cos(s2 arccos x)"
                         ", c3 = sin(1 - s3 x) + 1, c4 = cos(s4 x)")
        return out

    def box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(lo, hi)``, each (5,): the widened intervals of ``(sigma1..sigma4, r)``."""
        lo = np.array([a for a, _ in self.sigma_ranges] + [self.r_range[0]], dtype=np.float64)
        hi = np.array([b for _, b in self.sigma_ranges] + [self.r_range[1]], dtype=np.float64)
        w = hi - lo
        return lo - self.margin * w, hi + self.margin * w

    @property
    def bounds(self) -> dict:
        """Bounds of the sampled coefficients: :math:`|c_i| \\le 2` (c3) or 1, and the widened
        :math:`r` interval's largest modulus."""
        lo, hi = self.box()
        return {"c_bounds": [1.0, 1.0, 2.0, 1.0], "r_bound": float(max(abs(lo[4]), abs(hi[4])))}

    def speeds(self, lam: float | None, mu: float | None) -> tuple[float, float]:
        """``(lam, mu)``: as given, 1 by default (ERRATA item 7)."""
        return (1.0 if lam is None else lam), (1.0 if mu is None else mu)

    def draw(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """The ``(sigma1..sigma4, r)`` of one draw, shape (5,)."""
        lo, hi = self.box()
        return lo + (hi - lo) * rng.random(5)

    def sample(self, rng: np.random.Generator, x: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], float]:
        """One draw: ``c`` of shape (4, N+1) sampled on ``x`` (1/s) and ``r``."""
        from hyperno import paper_2x2_plant

        d = self.draw(rng)
        return paper_2x2_plant(tuple(d[:4]), float(d[4])).sample(x), float(d[4])


Generator = TheoremSet | PaperSet | ArzSet | FamilySet
GENERATOR_CLASSES: dict[str, type] = {"theorem": TheoremSet, "paper": PaperSet, "arz": ArzSet,
                                      "family": FamilySet}
DIRECT_SETS = (TheoremSet, FamilySet)
"""Sets of independent draws (one sample per draw), as opposed to trajectories."""


def make_generator(name: str, **params: Any) -> Generator:
    """The generator called ``name`` (one of :data:`GENERATORS`) with ``params``; keys that are
    not fields (the descriptive extras of ``params()``) are ignored."""
    cls = GENERATOR_CLASSES[check_choice("set", name, GENERATORS)]
    fields = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in params.items() if k in fields})
