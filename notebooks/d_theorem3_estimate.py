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
# # (d) Theorem 3's estimate along simulated trajectories: how loose is it?
#
# Theorem 3 ends with the global estimate
# $$S(t) \le 2\,\frac{k_2}{k_1}\,\theta_2\, S(0)\, e^{\theta_1 k_2 S(0)},$$
# $S = \|u\|^2 + \|m\|^2 + \|\hat u\|^2 + \|\hat m\|^2 + \sum_i \|\tilde c_i\|^2 + \tilde r^2$.
# `hyperno.verify.proof_constants` writes $k_1, k_2, \theta_1, \theta_2$ as functions of the bounds
# (K-bar, L-bar, Gamma-bar, M_j over the set) and the design gains. $\theta_1, \theta_2$ need three
# integrals that the printed proof does not bound (`docs/bounds.md`); here they are **measured on
# the run itself** (`measured_hypotheses`), so the estimate is checked for this run only.
# The bounds used must hold for the *estimates*, which the projection keeps in the amplitude box
# but not in the slope class, so only the upper estimates that need no smoothness are used:
# K-bar from the Gronwall and exponentially weighted majorants, L-bar from Gronwall,
# $M_j$ from the weighted majorant rate map ($M_4, M_9$ by the majorant march of their $c_4$
# sources); a constant without a finite upper estimate would be taken from the lower (sampled)
# one: **not certified**, and listed below.
#
# Checked: the two-sided bound $k_1 S \le V_6 = V_1 + V_4 + a V_5 \le k_2 S$ at sampled times
# (with the transformation built from the kernels of the estimates), and the estimate itself.
#
# Size: `HYPERNO_NOTEBOOK_SIZE=small` (the test suite) or `full` (default).

# %%
import math
import os

import matplotlib.pyplot as plt
import numpy as np

import hyperno
from hyperno.verify import (
    DesignGains,
    LowerSearchOptions,
    ParameterSet,
    ProofBounds,
    identifier_run,
    kernel_bounds,
    maximize_epsilon0,
    measured_hypotheses,
    sensitivity_bounds,
    stability_functional,
    theorem3_estimate,
    v6_functional,
)

SIZE = os.environ.get("HYPERNO_NOTEBOOK_SIZE", "full")
assert SIZE in ("small", "full"), f"HYPERNO_NOTEBOOK_SIZE = {SIZE!r}; use 'small' or 'full'"
N, T, N_check = (20, 8.0, 64) if SIZE == "small" else (40, 20.0, 200)
# a set small enough for the Gronwall L-bar (K-bar exp(K-bar_m), no smoothness) to be moderate
pset = ParameterSet(lam=1.0, mu=1.5, c_bounds=(0.5, 0.4, 0.6, 0.35), r_bound=1.0,
                    slope_bounds=(3.0, 3.0, 3.0, 2.0), degree=4, name="theorem3-small")
plant = hyperno.Plant2x2(lam=1.0, mu=1.5, c1=0.3, c2=-0.25, c3=lambda x: 0.5 * np.cos(2 * x),
                         c4=lambda x: 0.3 * np.sin(3 * x), r=0.8)
pset.check_contains(plant)
opts = hyperno.AdaptationOptions(c_bounds=pset.c_bounds, r_bound=pset.r_bound)
res = hyperno.simulate(plant, hyperno.AdaptiveBackstepping(options=opts), T=T, dt=0.01, N=N,
                       u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, record_every=2)
S = stability_functional(res, plant)
run = identifier_run(res, plant, opts)
hyp = measured_hypotheses(run)
print(f"S(0) = {S[0]:.4g}, max S = {S.max():.4g}, S(T) = {S[-1]:.3g}; V1(0) = {run.V1[0]:.4g}")
print("measured hypotheses (integrals over [0, T] / V1(0)):", hyp)

# %%
lso = LowerSearchOptions(samples=12, starts=1, N_sample=24, N_nlp=16, N_check=N_check,
                         max_iter=60, backend="numpy")
kb = kernel_bounds(pset, lso)
sens = sensitivity_bounds(pset, kb, lso, N=12, extra_samples=2)
K_bar = min(kb.K.uppers["Gronwall"], kb.K.uppers["majorant (exp weight)"])
L_bar = kb.L.uppers["Gronwall"]
M = tuple(m.upper if math.isfinite(m.upper) else m.lower for m in sens)
uncertified = [m.name for m in sens if not math.isfinite(m.upper)]
bounds = ProofBounds(K_bar=K_bar, M=M, L_bar=L_bar, Gamma_bar=1 + L_bar, c_bar=pset.c_bounds,
                     r_bar=pset.r_bound, lam=pset.lam, mu=pset.mu)
print(f"K-bar = {K_bar:.4g} (no smoothness), L-bar = {L_bar:.4g} (Gronwall), M = "
      + ", ".join(f"{v:.3g}" for v in M) + f"; from lower estimates: {uncertified}")

# %% [markdown]
# ## The constants at the maximizer of epsilon_0, for two Young weights
#
# The Lyapunov parameters $(\delta, k, a)$ are those that maximize $\epsilon_0$; $\nu$ trades
# $\epsilon_0$ against $\theta_1, \theta_2$ (`docs/bounds.md`).

# %%
design = DesignGains.from_options(opts)
logS = math.log10(S.max())
table = []
for nu in (1.0, 1e-2):
    eps = maximize_epsilon0(bounds, young_weight=nu, design=design, hypotheses=hyp)
    assert eps.converged, eps.status
    C = eps.constants
    log_bound = theorem3_estimate(C, float(S[0]))
    table.append((nu, eps, log_bound))
    print(f"nu = {nu:g}: delta = {C.delta:.4g}, k = {C.k:.4g}, a = {C.a:.4g}; k1 = {C.k1:.3g}, "
          f"k2 = {C.k2:.3g}, theta1 = {C.theta1:.3g}, theta2 = {C.theta2:.3g}; "
          f"log10 epsilon0 = {eps.log10_value:.2f}")
    print(f"    bound: log10(2 k2/k1 theta2 S(0) exp(theta1 k2 S(0))) = {log_bound:.4g}; "
          f"log10 max S(t) = {logS:.3f}: loose by 10^{log_bound - logS:.4g}")
    assert logS <= log_bound

# %% [markdown]
# ## The norm equivalence $k_1 S \le V_6 \le k_2 S$ along the run
#
# The step of the proof that turns the Lyapunov estimate into one on $S$. Both sides are measured
# at 12 sampled times (the kernels of the estimates solved at each).

# %%
idx = np.linspace(0, S.size - 1, 12).astype(int)
ratios = {}
for nu, eps, _ in table:
    C = eps.constants
    V6 = np.array([v6_functional(res, plant, int(i), delta=C.delta, k=C.k, a=C.a) for i in idx])
    ratios[nu] = V6 / S[idx]
    print(f"nu = {nu:g}: V6/S in [{ratios[nu].min():.4g}, {ratios[nu].max():.4g}], "
          f"[k1, k2] = [{C.k1:.4g}, {C.k2:.4g}]")
    assert np.all(C.k1 <= ratios[nu]) and np.all(ratios[nu] <= C.k2)

# %%
fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
ax[0].plot(res.t, np.log10(S), label=r"$\log_{10} S(t)$, measured")
ax[0].axhline(math.log10(S[0]), color="0.6", ls=":", label=r"$\log_{10} S(0)$")
bound_text = "\n".join(rf"$\nu$ = {nu:g}: bound $= 10^{{{lb:.4g}}}$" for nu, _, lb in table)
ax[0].text(0.35, 0.6, "Theorem 3:\n" + bound_text, transform=ax[0].transAxes, fontsize=8)
ax[0].set_xlabel("t (s)")
ax[0].legend(fontsize=7, loc="lower left")
ax[0].set_title("S(t); the estimate is far off the scale")
for nu, r in ratios.items():
    ax[1].semilogy(res.t[idx], r, "o-", label=rf"$V_6/S$, $\nu$ = {nu:g}")
C0, C1 = table[0][1].constants, table[1][1].constants
ax[1].axhline(C0.k1, color="C3", ls=":", label=r"$k_1$, $k_2$ ($\nu$ = 1)")
ax[1].axhline(C0.k2, color="C3", ls=":")
ax[1].axhline(C1.k1, color="C1", ls=":", label=r"$k_1$, $k_2$ ($\nu$ = 0.01)")
ax[1].axhline(C1.k2, color="C1", ls=":")
ax[1].set_xlabel("t (s)")
ax[1].legend(fontsize=7)
ax[1].set_title(r"$k_1 \leq V_6/S \leq k_2$")
fig.tight_layout()
plt.show()

# %% [markdown]
# **How loose?** The printed estimate is an exponential of $\theta_1 k_2 S(0)$, and $\theta_1$
# carries $e^{k + \delta}$ of the maximizer and the $1/\nu$ of the Young splits; the factor
# printed above is the answer for this run (measured at the small size: $10^{3.6 \cdot 10^8}$ at
# $\nu = 0.01$ and $10^{1.1 \cdot 10^{32}}$ at $\nu = 1$). It holds, but it says nothing
# quantitative: the run's $S$ stays within a few times $S(0)$.
