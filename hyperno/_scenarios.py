"""The paper's presets."""

from __future__ import annotations

import numpy as np

from hyperno.symbolic import Plant2x2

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


PRESETS = {"paper-2x2": paper_2x2_plant}
