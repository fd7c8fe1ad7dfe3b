"""The paper's presets."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hyperno.discretize import DEFAULT_ARZ_SCHEME, AdaptationOptions, arz_adaptation
from hyperno.symbolic import ARZ, Coefficient, Plant2x2, paper_arz

PAPER_SIGMA = (4.0, 0.9, 20.1, 10.1)
PAPER_R = 4.0


def paper_2x2_plant(sigma: tuple[float, float, float, float] = PAPER_SIGMA, r: float = PAPER_R,
                    *, lam: float = 1.0, mu: float = 1.0) -> Plant2x2:
    r"""The paper's 2x2 test plant (Section 5.1), with :math:`\lambda = \mu = 1` (ERRATA item 7).

    .. math::

        c_1 = \cos(\sigma_1 \arccos x), \quad c_2 = \cos(\sigma_2 \arccos x), \quad
        c_3 = \sin(1 - \sigma_3 x) + 1, \quad c_4 = \cos(\sigma_4 x).
    """
    s1, s2, s3, s4 = (float(s) for s in sigma)
    return Plant2x2(
        lam=lam,
        mu=mu,
        c1=lambda x: np.cos(s1 * np.arccos(np.clip(x, -1.0, 1.0))),
        c2=lambda x: np.cos(s2 * np.arccos(np.clip(x, -1.0, 1.0))),
        c3=lambda x: np.sin(1.0 - s3 * x) + 1.0,
        c4=lambda x: np.cos(s4 * x),
        r=r,
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class Scenario2x2:
    """A simulation set-up for the 2x2 plant (paper Section 5.1).

    The defaults are those of ``paper-2x2`` (see :func:`paper_2x2_scenario` for the choices).
    """

    plant: Plant2x2
    T: float = 20.0
    dt: float = 0.005
    N: int = 80
    u0: Coefficient = field(default=lambda x: np.sin(2 * np.pi * x))
    m0: Coefficient = field(default=lambda x: x)
    adaptation: AdaptationOptions = field(default_factory=lambda: AdaptationOptions(
        c_bounds=(1.5, 1.5, 3.0, 1.5), r_bound=6.0))


@dataclass(frozen=True, kw_only=True, eq=False)
class ScenarioARZ:
    """A simulation set-up for the nonlinear ARZ model (paper Section 5.2)."""

    arz: ARZ
    T: float = 300.0
    dt: float = 0.1
    """Time step (s): CFL 0.38 at 100 cells, inside the MUSCL scheme's limit 1/2."""
    N: int = 100
    fv_scheme: str = DEFAULT_ARZ_SCHEME
    """Finite-volume scheme of the plant (``hyperno.discretize.ARZ_SCHEMES``): second-order MUSCL
    by default, 12x smaller error than Rusanov at 100 cells (``docs/arz_schemes.md``)."""
    rho0: Coefficient
    v0: Coefficient
    tau_guess: float = 50.0
    """Relaxation time behind the adaptive controller's initial estimate of c(x) (s)."""

    @property
    def adaptation(self) -> AdaptationOptions:
        return arz_adaptation(self.arz, self.tau_guess)


def paper_2x2_scenario() -> Scenario2x2:
    """``paper-2x2``: sigma = (4, 0.9, 20.1, 10.1), r = 4, u0 = sin(2 pi x), m0 = x and
    dt = 0.005 s as in the paper's Section 5.1; N = 80 (dx = 0.0125) instead of the paper's
    dx = 0.05, T = 20 s instead of 10 s, and projection bounds 1.5 times the true sup norms.

    Bounds and T. The adaptive controller starts from c-hat = 0, r-hat = 0, i.e. from zero gains,
    so the (open-loop unstable) plant first grows while the estimates settle. The paper does not
    give the update gains, the identifier gain, the weight or the bounds. With the bounds used
    before (3 for every c-hat, 6 for r-hat; N = 20) the norm peaked at 44 (from 0.91) near
    t = 3 s, was still 0.6 at t = 10 s and 1e-5 only at t = 30 s. With bounds 1.5 times the true
    sup norms of c1..c4 (1, 1, 2, 1) and r_bound = 6 (r = 4) the projection keeps the estimates
    closer: at N = 20 the peak is 34, the norm 0.065 at t = 10 s and 5e-5 at t = 20 s. Gains 20,
    identifier gain 1 and weight 1 are kept: measured at N = 20, dt = 0.005 with bounds 3, gains
    5 end at 4e-3 at t = 30 s, gains 80 peak at 192, identifier gain 10 peaks at 130, and bounds
    30 blow up at t = 1.1 s.

    N and dt (``benchmarks/adaptive_convergence.py``, table in ``benchmarks/RESULTS.md``). As
    for non-adaptive backstepping (ERRATA item 9) the decay after the transient is set by the
    grid: the norm at t = 10 s is 0.070, 4.1e-3, 1.06e-3 and 0.91e-3 for N = 20, 40, 80, 160, so
    N = 80 is the coarsest grid within 15 % of the finest. The adaptive step is stable up to the
    transport CFL limit (dt <= 0.0075 at N = 80; the stiff identifier and update laws are
    integrated exactly), and at N = 80 halving dt from 0.005 changes the norm at t = 10 s by
    1 %, the final estimates by 8e-3 (L2, of norms 0.7-1.2), and the changes halve with each
    further halving (first order, set by the projection events). The final norm, 2.5e-8 at
    dt = 0.005, is the least converged number: 5.6e-8 at dt = 0.000625.
    """
    return Scenario2x2(plant=paper_2x2_plant())


def paper_arz_scenario() -> ScenarioARZ:
    """``paper-arz``: L = 600 m, T = 300 s, the paper's sinusoidal initial state
    rho = rho* (1 + 0.1 sin(3 pi x/L)), v = v* (1 - 0.01 sin(3 pi x/L))."""
    arz = paper_arz()
    return ScenarioARZ(
        arz=arz,
        rho0=lambda s: arz.rho_star * (1 + 0.1 * np.sin(3 * np.pi * s)),
        v0=lambda s: arz.v_star * (1 - 0.01 * np.sin(3 * np.pi * s)),
    )


# The containers: read-only mappings whose unknown names raise a KeyError listing the valid ones.
from hyperno._names import NamedFactories  # noqa: E402  (kept beside the containers it builds)

PRESETS = NamedFactories("preset", {"paper-2x2": paper_2x2_plant})
"""Plants by name: ``PRESETS["paper-2x2"]()`` is :func:`paper_2x2_plant`."""

SCENARIOS = NamedFactories("scenario", {"paper-2x2": paper_2x2_scenario,
                                        "paper-arz": paper_arz_scenario})
"""Simulation set-ups by name: ``SCENARIOS["paper-arz"]()`` is :func:`paper_arz_scenario`."""
