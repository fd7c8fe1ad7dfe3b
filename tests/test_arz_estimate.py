"""Why the ARZ estimate of c(x) does not approach the truth: parameter drift without persistent
excitation, not a defect of the update law (paper eq. lawc).

On the linearised ARZ plant (so the identifier's model is exact) the part of V1 that holds the
estimate, V = int e^{gamma_w x} eps1^2 + ||c - c_hat||^2 / gamma_3, never increases: the sign,
the weight e^{+gamma_w x}, the slot of c (c3, the m1 equation) and the regressor u1 are those
for which the cross terms cancel. With the identifier started at zero, V(0) holds the initial
identifier error, and the law may move some of it into the estimate error or take it out (with
the exact local flow of issue 8 ||c - c_hat|| ends 0.06 % lower; with the earlier Lie splitting
it ended higher): the direction is not a property of the law. Started at the measured state, it
cannot grow. In both cases the regressor u1 decays with the state and the estimate freezes.

Checked by hand: flipping the sign of the update law, or using m1 as its regressor, fails
both cases below; the weight e^{-gamma_w x} in place of e^{+gamma_w x} is not distinguishable
at these values (gamma_w = 1 on the unit interval, gamma_3 = 1e-3).
"""

import numpy as np
import pytest

from hyperno import AdaptiveBackstepping, simulate
from hyperno.discretize import arz_adaptation
from hyperno.symbolic import paper_arz


def _trap(f: np.ndarray, dx: float) -> np.ndarray:
    """Trapezoidal rule over the last axis (numpy's own needs numpy >= 2)."""
    return dx * (f.sum(axis=-1) - 0.5 * (f[..., 0] + f[..., -1]))


def _l2(f: np.ndarray, dx: float) -> np.ndarray:
    return np.sqrt(_trap(f**2, dx))


def _linear_arz_run(init: str):
    a = paper_arz()
    plant = a.to_plant2x2()
    L = a.length
    opts = arz_adaptation(a, 50.0, identifier_init=init)
    eps = 0.1  # the paper's initial state, linearised: rho* (1 + eps s), v* (1 - 0.1 eps s)
    dv = -0.1 * eps * a.v_star
    dw = dv + a.gamma * a.p_star / a.rho_star * a.rho_star * eps

    def s(z):
        return np.sin(3 * np.pi * z)

    # dt = 0.05 s: at the scenario's 0.2 s the explicit step adds a single rise of V of
    # 4e-5 V(0) in the first step; at 0.05 s there is none
    res = simulate(plant, AdaptiveBackstepping(options=opts), T=150.0, dt=0.05, N=100,
                   u0=lambda z: dw * s(z) * np.exp(L * z / (a.tau * a.v_star)),
                   m0=lambda z: dv * s(z), scheme="upwind1", record_every=10)
    x = res.x
    dx = x[1] - x[0]
    err = _l2(plant.sample(x)[2][None, :] - res.c_hat[:, 2], dx)
    eps1 = res.m - res.m_hat
    V = _trap(np.exp(opts.weight * x) * eps1**2, dx) + err**2 / opts.gains[2]
    return res, err, V


@pytest.mark.parametrize("init", ["zero", "measured"])
def test_arz_estimate_drifts_without_excitation(init: str) -> None:
    res, err, V = _linear_arz_run(init)
    assert V[-1] < V[0]
    # the estimate error stays within what V(0) allows: ||c - c_hat||^2 <= gamma_3 V(0)
    assert err.max() ** 2 <= 1e-3 * V[0] * (1 + 1e-9)
    # no persistent excitation: the regressor decays with the state, the estimate freezes
    dx = res.x[1] - res.x[0]
    exc = _l2(res.u, dx) ** 2
    assert exc[-1] < 1e-7 * exc[0]
    half = res.t.searchsorted(75.0)
    moved = np.abs(res.c_hat[:, 2] - res.c_hat[0, 2]).max()
    assert np.abs(res.c_hat[-1, 2] - res.c_hat[half, 2]).max() < 1e-2 * moved
    if init == "zero":
        # V never increases (a flipped update law or another regressor makes it rise)
        assert np.diff(V).max() <= 1e-6 * V[0], np.diff(V).max() / V[0]
    else:
        # nothing to move: the estimate error cannot grow (it grows by 0.9 % with the update
        # law's sign flipped)
        assert err.max() <= err[0] * (1 + 1e-6)
        assert err[-1] < err[0]
