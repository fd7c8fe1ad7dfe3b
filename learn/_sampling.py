r"""The two generators of kernel samples: the set of the theorem and the paper's trajectories.

Both are frozen keyword-only dataclasses (their fields are recorded in the dataset's manifest)
with a method that turns one draw's random generator into samples. Neither solves kernels: the
dataset module calls the exact :class:`~hyperno.discretize.KernelSolver` on what they return.

- :class:`TheoremSet` (set (b)): direct samples of the compact parameter set of the stability
  theorem, smooth functions with :math:`\|c_i\|_\infty \le \bar c_i` and :math:`|r| \le \bar r`.
- :class:`PaperSet` (set (a)): the paper's Section 5.1 recipe, random
  :math:`(\sigma_1..\sigma_4, r)`, one exact adaptive closed loop per draw, the estimates
  :math:`(\hat c, \hat r)` recorded along the trajectory.
- :class:`LoopSet` (the loop set, issue 18): exact adaptive runs of random plants of the family
  from random initial states with random update gains, for a network valid where the loop
  uses it.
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
    check_real,
    check_sequence,
)

logger = logging.getLogger("hyperno.learn")

GENERATORS: tuple[str, ...] = ("theorem", "paper", "arz", "family", "loop")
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
        from hyperno import SCENARIOS, AdaptiveBackstepping, ExactKernels, paper_2x2_plant
        from hyperno import simulate as run

        sigma, r = self.draw(rng)
        sc = SCENARIOS["paper-2x2"]()
        plant = paper_2x2_plant(sigma, r, lam=lam, mu=mu)
        ctrl = AdaptiveBackstepping(provider=ExactKernels(solver), options=sc.adaptation)
        return _adaptive_trajectory(
            self, lambda: run(plant, ctrl, T=self.T, dt=self.dt, N=N, u0=sc.u0, m0=sc.m0,
                              scheme=self.scheme, record_every=self.record_every),
            f"the exact adaptive loop of sigma = {sigma}, r = {r} (N = {N})", [*sigma, r])


def _adaptive_trajectory(gen: Any, run: Any, what: str, truth: list[float]
                         ) -> dict[str, NDArray[np.float64]]:
    """Run ``run()`` (a 2x2 adaptive :func:`hyperno.simulate`), apply ``gen.on_blowup`` to a
    blow-up, and return the trajectory dict of :meth:`PaperSet.trajectory` with ``truth``
    repeated on every sample."""
    from hyperno import SimulationBlowUp

    try:
        res = run()
        t_stop = gen.T
    except SimulationBlowUp as exc:
        what = f"{what} blew up: {exc}"
        if gen.on_blowup == "error" or exc.result is None:
            from ._data import DatasetError

            raise DatasetError(what) from None
        res = exc.result
        t_stop = float(res.t[-1])
        logger.warning("%s; keeping the %d estimates recorded up to t = %.4g s", what,
                       res.t.size, t_stop)
    n_t = res.t.size
    return {"t": np.asarray(res.t, dtype=np.float64), "c": np.asarray(res.c_hat),
            "r": np.asarray(res.r_hat, dtype=np.float64),
            "truth": np.tile(np.asarray(truth, dtype=np.float64), (n_t, 1)),
            "t_stop": np.full(n_t, t_stop)}


INITIAL_FAMILIES: tuple[str, ...] = ("sine", "smooth")
"""The initial-state families of :class:`LoopSet` (their codes in ``truth`` are the indices)."""

LOOP_TRUTH: tuple[str, ...] = ("sigma1", "sigma2", "sigma3", "sigma4", "r", "family", "omega0",
                               "amp_u", "amp_m", "gain_scale")
"""The columns of a :class:`LoopSet` draw's ``truth`` row."""


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def random_smooth(rng: np.random.Generator, x: NDArray[np.float64], *, modes: int,
                  decay: float) -> NDArray[np.float64]:
    r"""A random smooth function on ``x`` with sup norm 1 over ``[0, 1]``:

    .. math::

        f(x) = \sum_{k=0}^{K} a_k \cos(k \pi x) + b_k \sin(k \pi x), \qquad
        a_k, b_k \sim \mathcal N(0, (1 + k)^{-2p}),

    normalized by its maximum over 1,001 points of ``[0, 1]`` (so a grid's samples are at most
    1 in magnitude); ``K`` = ``modes``, ``p`` = ``decay``."""
    k = np.arange(modes + 1)
    std = (1.0 + k) ** (-decay)
    a, b = rng.standard_normal(modes + 1) * std, rng.standard_normal(modes + 1) * std

    def f(s: NDArray[np.float64]) -> NDArray[np.float64]:
        arg = np.pi * np.outer(s, k)
        return np.cos(arg) @ a + np.sin(arg) @ b

    sup = float(np.max(np.abs(f(np.linspace(0.0, 1.0, 1001)))))
    return f(x) / sup


@dataclass(frozen=True, kw_only=True)
class LoopSet(PaperSet):
    r"""The loop set: many exact adaptive runs of random plants from random initial states, the
    estimates :math:`(\hat c(t), \hat r(t))` recorded along each run (issue 18).

    The adaptive controller feeds the kernel operator its estimates, so a network used in the
    loop must be accurate on the estimates the loop produces, from initial states and plants
    it has not seen. A draw samples

    - a plant of the paper's family, :math:`\sigma_i` and :math:`r` uniform in
      ``sigma_ranges`` and ``r_range`` (as :class:`PaperSet`);
    - an initial state of family ``"sine"`` with probability ``sine_fraction``:
      :math:`u_0 = a_u \sin(\omega_0 \pi x)`, :math:`\omega_0 \sim U(\text{omega\_range})`,
      :math:`m_0 = a_m x` (the paper's RL comparison uses :math:`a_u = a_m = 1`); else of
      family ``"smooth"``: :math:`u_0 = a_u f_u`, :math:`m_0 = a_m f_m` with :func:`random_smooth`
      functions of ``smooth_modes`` modes; :math:`a_u, a_m` log-uniform in ``amp_range``;
    - update gains :math:`\gamma_i = g\, j_i`, :math:`g` log-uniform in ``gain_range`` and
      :math:`j_i` log-uniform in ``[1/gain_jitter, gain_jitter]``, the other adaptation options
      (projection box, identifier gain, weight) the ``paper-2x2`` scenario's;

    runs the exact adaptive loop with the compiled backend (``simulate(...,
    backend="compiled")``) and records the estimates every ``record_every`` steps. The gains
    are the exact solver's, as for every set. ``truth`` rows hold :data:`LOOP_TRUTH`
    (``family`` is the index in :data:`INITIAL_FAMILIES`, ``omega0`` is 0 for ``"smooth"``),
    so held-out splits by initial-state family, frequency band or plant can be made
    afterwards (:func:`hyperno.learn.holdout_split`).
    """

    T: float = 20.0
    """Horizon of each run (s): the ``paper-2x2`` scenario's."""
    record_every: int = 40
    """Record every this many steps (0.2 s at ``dt = 0.005``: 101 samples per run)."""
    sine_fraction: float = 0.6
    """Probability of the ``"sine"`` initial-state family."""
    omega_range: tuple[float, float] = (1.0, 12.0)
    """Interval of :math:`\\omega_0` of the ``"sine"`` family (uniform)."""
    amp_range: tuple[float, float] = (0.3, 3.0)
    """Interval of the amplitudes :math:`a_u, a_m` (log-uniform)."""
    smooth_modes: int = 8
    """Highest mode of the ``"smooth"`` family."""
    smooth_decay: float = 1.0
    """Decay exponent of the ``"smooth"`` family's mode amplitudes."""
    gain_range: tuple[float, float] = (10.0, 40.0)
    """Interval of the common update gain :math:`g` (log-uniform; the scenario has 20)."""
    gain_jitter: float = 1.5
    """Per-gain factor range ``[1/gain_jitter, gain_jitter]`` (log-uniform; >= 1)."""

    name = "loop"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_real("sine_fraction", self.sine_fraction, low=0.0, high=1.0)
        for name in ("omega_range", "amp_range", "gain_range"):
            lo, hi = check_interval(name, getattr(self, name))
            check_positive(f"{name}[0]", lo)
            object.__setattr__(self, name, (lo, hi))
        object.__setattr__(self, "smooth_modes", check_int("smooth_modes", self.smooth_modes,
                                                           low=1))
        check_positive("smooth_decay", self.smooth_decay, allow_zero=True)
        check_real("gain_jitter", self.gain_jitter, low=1.0)

    def params(self) -> dict:
        """The fields as a JSON-ready dict, with the scenario's fixed choices spelled out."""
        out = super().params()
        out["initial_state"] = ("sine: u0 = a_u sin(omega0 pi x), m0 = a_m x; smooth: random "
                                "cosine/sine series (see LoopSet)")
        out["adaptation"]["gains"] = (f"random: g * j_i, g log-uniform in {list(self.gain_range)}"
                                      f", j_i in [1/{self.gain_jitter:g}, {self.gain_jitter:g}]")
        out["truth_columns"] = list(LOOP_TRUTH)
        out["backend"] = "compiled"
        return out

    def describe_truth(self, row: NDArray[np.float64]) -> dict:
        """The true plant, initial state and gains of a draw from one ``truth`` row."""
        d = dict(zip(LOOP_TRUTH, (float(v) for v in row), strict=True))
        return {"sigma": [d["sigma1"], d["sigma2"], d["sigma3"], d["sigma4"]], "r": d["r"],
                "family": INITIAL_FAMILIES[int(d["family"])], "omega0": d["omega0"],
                "amp_u": d["amp_u"], "amp_m": d["amp_m"], "gain_scale": d["gain_scale"]}

    def initial_state(self, rng: np.random.Generator, x: NDArray[np.float64]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], int, float, float,
                                 float]:
        """``(u0, m0, family, omega0, a_u, a_m)`` of one draw, sampled on ``x``."""
        a_u, a_m = (_log_uniform(rng, *self.amp_range) for _ in range(2))
        if rng.uniform() < self.sine_fraction:
            omega = float(rng.uniform(*self.omega_range))
            return a_u * np.sin(omega * np.pi * x), a_m * x, 0, omega, a_u, a_m
        fu = random_smooth(rng, x, modes=self.smooth_modes, decay=self.smooth_decay)
        fm = random_smooth(rng, x, modes=self.smooth_modes, decay=self.smooth_decay)
        return a_u * fu, a_m * fm, 1, 0.0, a_u, a_m

    def trajectory(self, rng: np.random.Generator, *, lam: float, mu: float, N: int,
                   solver: object) -> dict[str, NDArray[np.float64]]:
        """Run one draw's exact adaptive loop (compiled); the keys of
        :meth:`PaperSet.trajectory`, with ``truth`` of shape (n_t, 10) (:data:`LOOP_TRUTH`)."""
        from hyperno import SCENARIOS, AdaptiveBackstepping, ExactKernels, paper_2x2_plant
        from hyperno import simulate as run

        sigma, r = self.draw(rng)
        x = np.arange(N + 1) / N
        u0, m0, family, omega, a_u, a_m = self.initial_state(rng, x)
        g = _log_uniform(rng, *self.gain_range)
        gains = tuple(g * _log_uniform(rng, 1.0 / self.gain_jitter, self.gain_jitter)
                      if self.gain_jitter > 1.0 else g for _ in range(5))
        opts = dataclasses.replace(SCENARIOS["paper-2x2"]().adaptation, gains=gains)
        plant = paper_2x2_plant(sigma, r, lam=lam, mu=mu)
        ctrl = AdaptiveBackstepping(provider=ExactKernels(solver), options=opts)
        what = (f"the exact adaptive loop of sigma = {sigma}, r = {r}, {INITIAL_FAMILIES[family]}"
                f" initial state (omega0 = {omega:.3g}), gains {g:.3g} (N = {N})")
        return _adaptive_trajectory(
            self, lambda: run(plant, ctrl, T=self.T, dt=self.dt, N=N, u0=u0, m0=m0,
                              scheme=self.scheme, record_every=self.record_every,
                              backend="compiled"),
            what, [*sigma, r, family, omega, a_u, a_m, float(np.exp(np.mean(np.log(gains))))])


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


Generator = TheoremSet | PaperSet | ArzSet | FamilySet | LoopSet
GENERATOR_CLASSES: dict[str, type] = {"theorem": TheoremSet, "paper": PaperSet, "arz": ArzSet,
                                      "family": FamilySet, "loop": LoopSet}
DIRECT_SETS = (TheoremSet, FamilySet)
"""Sets of independent draws (one sample per draw), as opposed to trajectories."""


def make_generator(name: str, **params: Any) -> Generator:
    """The generator called ``name`` (one of :data:`GENERATORS`) with ``params``; keys that are
    not fields (the descriptive extras of ``params()``) are ignored."""
    cls = GENERATOR_CLASSES[check_choice("set", name, GENERATORS)]
    fields = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in params.items() if k in fields})
