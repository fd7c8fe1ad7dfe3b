# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # (f) The loop's stability margin against gain error, in the time domain
#
# A kernel provider enters the backstepping loop only through $U = \mathrm{trapz}(K^u u + K^m m)$,
# so a gain error $e$ is a rank-one feedback around the nominal loop, and its exact robustness
# margin is computable: `hyperno.verify.stability_margin` gives the complex radius
# $\delta_c = 1/\|h\|_\infty$ (certified by a Hamiltonian test), the real radius $\delta_r$ with
# its minimizing error `worst`, and the same for the map `simulate` iterates (RK4, the trapezoid
# read at every stage): the scaling `worst_scale` of `worst` at which that map's spectral radius
# reaches 1. Here the claim is checked where it matters, in `simulate`: gains
# $k + s\cdot$`worst_scale`$\cdot$`worst` decay at $s = 0.9$ and grow at $s = 1.1$.
#
# Size: `HYPERNO_NOTEBOOK_SIZE=small` (the test suite: N = 20) or `full` (default: N = 40).

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import hyperno
from hyperno.verify import stability_margin

SIZE = os.environ.get("HYPERNO_NOTEBOOK_SIZE", "full")
assert SIZE in ("small", "full"), f"HYPERNO_NOTEBOOK_SIZE = {SIZE!r}; use 'small' or 'full'"
N = 20 if SIZE == "small" else 40
plant = hyperno.paper_2x2_plant()
m = stability_margin(plant, N)
print(m)
print(m.proofs())

# %% [markdown]
# The margin is a few per cent of the gains' norm: a network with a relative gain error of
# 1e-3 sits well inside it, Theorem 3's $\epsilon_0 \approx 10^{-3790}$ (`docs/bounds.md`) far
# outside any network's reach. Below, the perturbed gains are given to `simulate` through a
# provider of fixed gains.

# %%
class Fixed:
    """A KernelProvider returning fixed gains."""

    def __init__(self, Ku, Km):
        self.Ku, self.Km = Ku, Km

    def gains(self, c, r):
        return self.Ku, self.Km


x = np.arange(N + 1) / N
Ku, Km = hyperno.ExactKernels.for_grid(1.0, 1.0, N).gains(plant.sample(x), plant.r)
d = m.discrete
T = 40.0 if SIZE == "small" else 60.0
runs = {}
for s in (0.0, 0.9, 1.1):
    a = s * d.worst_scale
    prov = Fixed(Ku + a * m.worst[0], Km + a * m.worst[1])
    res = hyperno.simulate(plant, hyperno.Backstepping(provider=prov), T=T, dt=d.dt, N=N,
                           u0=lambda x: np.sin(np.pi * x), m0=1.0, record_every=20)
    nrm = res.norm()
    half = len(nrm) // 2
    rate = np.log(nrm[-1] / nrm[half]) / (res.t[-1] - res.t[half])
    print(f"s = {s}: ||e|| = {a * m.delta_r:.4g}, growth rate over the second half {rate:+.4f} 1/s")
    runs[s] = (res, rate)

assert runs[0.9][1] < 0 < runs[1.1][1], "the 0.9x / 1.1x claim fails in the time domain"

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
for s, (res, rate) in runs.items():
    ax.semilogy(res.t, res.norm(), label=f"s = {s} (rate {rate:+.3f} 1/s)")
ax.set_xlabel("t (s)")
ax.set_ylabel("||(u, m)(t)||")
ax.set_title(f"gains k + s * worst_scale * worst, N = {N}, dt = {d.dt:g}")
ax.legend()
plt.show()
