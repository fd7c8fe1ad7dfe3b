"""The paper's presets."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hyperno.discretize import AdaptationOptions, arz_adaptation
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
    """A simulation set-up for the 2x2 plant (paper Section 5.1)."""

    plant: Plant2x2
    T: float = 10.0
    dt: float = 0.005
    N: int = 20
    u0: Coefficient = field(default=lambda x: np.sin(2 * np.pi * x))
    m0: Coefficient = field(default=lambda x: x)
    adaptation: AdaptationOptions = field(default_factory=lambda: AdaptationOptions(
        c_bounds=(3.0, 3.0, 3.0, 3.0), r_bound=6.0))


@dataclass(frozen=True, kw_only=True, eq=False)
class ScenarioARZ:
    """A simulation set-up for the nonlinear ARZ model (paper Section 5.2)."""

    arz: ARZ
    T: float = 300.0
    dt: float = 0.2
    N: int = 100
    rho0: Coefficient
    v0: Coefficient
    tau_guess: float = 50.0
    """Relaxation time behind the adaptive controller's initial estimate of c(x) (s)."""

    @property
    def adaptation(self) -> AdaptationOptions:
        return arz_adaptation(self.arz, self.tau_guess)


def paper_2x2_scenario() -> Scenario2x2:
    """``paper-2x2``: sigma = (4, 0.9, 20.1, 10.1), r = 4, T = 10 s, dt = 0.005 s, dx = 0.05,
    u0 = sin(2 pi x), m0 = x."""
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
from ._names import NamedFactories  # noqa: E402  (kept beside the containers it builds)

PRESETS = NamedFactories("preset", {"paper-2x2": paper_2x2_plant})
"""Plants by name: ``PRESETS["paper-2x2"]()`` is :func:`paper_2x2_plant`."""

SCENARIOS = NamedFactories("scenario", {"paper-2x2": paper_2x2_scenario,
                                        "paper-arz": paper_arz_scenario})
"""Simulation set-ups by name: ``SCENARIOS["paper-arz"]()`` is :func:`paper_arz_scenario`."""
