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
# # (c) Lemma 2's kernel bounds: K-bar and M_i against sampled kernels
#
# Lemma 2 bounds the kernels uniformly over the parameter set, $|K^u|, |K^m| \le \bar K$, and
# their time derivatives by the estimates' rates,
# $\|K^u_t\| \le \sum_{j \le 4} M_j \|\hat c_{jt}\| + M_5 |\dot{\hat r}|$ (and $M_6..M_{10}$ for
# $K^m_t$). `hyperno.verify` computes each constant from below (an actual plant of the set) and
# from above (majorants; `docs/bounds.md`). Here both are put against kernels of plants drawn
# from the set, and the time-differentiated kernel system (corrected eq. B2a) is checked against
# CasADi's AD of the discrete scheme and against finite differences.
#
# Size: `HYPERNO_NOTEBOOK_SIZE=small` (a small set, the test suite) or `full` (the `paper-arz`
# set and more samples; `paper-2x2`'s set takes minutes, see `hyperno bounds`).

# %%
import os

import matplotlib.pyplot as plt
import numpy as np
from scipy.integrate import trapezoid

import hyperno
from hyperno.verify import (
    LowerSearchOptions,
    ParameterSet,
    kernel_bounds,
    kernel_rate_crosscheck,
    majorant_kernels,
    parameter_set,
    sensitivity_bounds,
    sensitivity_norms,
    triangle_norm,
)

SIZE = os.environ.get("HYPERNO_NOTEBOOK_SIZE", "full")
assert SIZE in ("small", "full"), f"HYPERNO_NOTEBOOK_SIZE = {SIZE!r}; use 'small' or 'full'"
if SIZE == "small":
    pset = ParameterSet(lam=1.0, mu=1.5, c_bounds=(1.0, 0.8, 1.2, 0.7), r_bound=1.5,
                        slope_bounds=(3.0, 3.0, 3.0, 2.0), degree=4, name="small")
    opts = LowerSearchOptions(samples=12, starts=1, N_sample=24, N_nlp=16, N_check=64,
                              max_iter=60, backend="numpy")
    n_draw, N_M = 20, 12
else:
    pset = parameter_set("paper-arz")
    opts = LowerSearchOptions()
    n_draw, N_M = 60, 24
kb = kernel_bounds(pset, opts)
sens = sensitivity_bounds(pset, kb, opts, N=N_M, extra_samples=2)
print(kb)
for m in sens:
    print(m)

# %% [markdown]
# ## K-bar against kernels drawn from the set
#
# Every drawn kernel (Richardson-extrapolated, as the majorants are) must lie below the upper
# estimate and point by point below the majorant kernels; the lower estimate is attained by a
# plant of the set, so it is at most the upper one and, being a maximization, usually above the
# draws.

# %%
rng = np.random.default_rng(123)
Z = pset.sample(rng, n_draw)
maj = majorant_kernels(pset, opts.N_check, backend=opts.backend)
valid = ~np.isnan(maj.U)
sups = []
for z in Z:
    # extrapolated like the majorant, so that the plain solver's O(h^2) error (1e-5 relative on
    # the corner plants of paper-arz, which attain the majorant) does not enter the comparison
    sol = hyperno.solve_kernels(pset.plant(z), opts.N_check, backend=opts.backend,
                                extrapolate=True)
    sups.append(float(max(np.nanmax(np.abs(sol.Ku)), np.nanmax(np.abs(sol.Km)))))
    assert np.all((np.abs(sol.Ku) <= maj.U)[valid]) and np.all((np.abs(sol.Km) <= maj.M)[valid])
sups = np.array(sups)
print(f"{n_draw} drawn plants: sup|K| in [{sups.min():.4g}, {sups.max():.4g}]; "
      f"K-bar in [{kb.K.lower:.4g}, {kb.K.upper:.4g}] (gap {kb.K.gap:.3g}x)")
assert sups.max() <= kb.K.upper
assert kb.K.lower <= kb.K.upper
assert kb.K.lower >= 0.99 * sups.max() or not kb.K.converged

# %%
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.hist(sups, bins=12, color="0.6", label="drawn plants")
ax.axvline(kb.K.lower, color="C0", label=f"lower {kb.K.lower:.3g}")
ax.axvline(kb.K.upper, color="C3", label=f"upper {kb.K.upper:.3g}")
for v in kb.K.uppers.values():
    if np.isfinite(v) and v != kb.K.upper:
        ax.axvline(v, color="C3", ls=":", lw=0.8)
ax.set_xlabel(r"$\sup |K|$")
ax.set_title(f"K-bar over the set '{pset.name}'")
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## M_1..M_10 against drawn plants, and the inequality they stand for
#
# `sensitivity_norms` is the operator norm of the rate map at one plant; the upper estimates
# (`sensitivity_upper`; $M_4, M_9$ by the majorant march of their $c_4$ sources) must dominate it
# at every drawn plant. Then the inequality itself: for random rate directions at a drawn plant,
# $\|K^u_t\|_{L^2(\mathcal T)} \le \sum_{j\le4} M_j\|c_{jt}\| + M_5|\dot r|$ with the rates
# solved from (B2a).

# %%
lower = np.array([m.lower for m in sens])
upper = np.array([m.upper for m in sens])
drawn = np.array([sensitivity_norms(pset, z, N_M) for z in Z[:3]])
fin = np.isfinite(upper)
assert np.all(drawn[:, fin] <= upper[fin] * (1 + 1e-9)), (drawn, upper)
assert np.all(lower <= upper)
x = np.linspace(0.0, 1.0, N_M + 1)
checked = 0
for z in Z[:3]:
    plant = pset.plant(z)
    Mz = sensitivity_norms(pset, z, N_M)
    for _ in range(3):
        ct = rng.normal(size=(4, N_M + 1))
        rt = float(rng.normal())
        rates = hyperno.ParameterRates(c1_t=ct[0], c2_t=ct[1], c3_t=ct[2], c4_t=ct[3], r_t=rt)
        d = hyperno.solve_kernel_rates(plant, rates, N_M, backend="numpy")
        cn = np.sqrt(trapezoid(ct**2, x, axis=1))
        for K, M5 in ((d.Ku_t, Mz[:5]), (d.Km_t, Mz[5:])):
            rhs = float(M5[:4] @ cn + M5[4] * abs(rt))
            assert triangle_norm(K) <= rhs * (1 + 1e-9), (triangle_norm(K), rhs)
            checked += 1
print(f"||K_t|| <= sum M_j ||c_jt|| + M_5 |r_t| held in {checked} random directions")

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
j = np.arange(1, 11)
ax.semilogy(j, lower, "o", label="lower (set)")
ax.semilogy(j[fin], upper[fin], "v", color="C3", label="upper (set)")
for row in drawn:
    ax.semilogy(j, row, "_", color="0.4", ms=12)
ax.set_xticks(j)
ax.set_xlabel("j")
ax.set_ylabel(r"$M_j$")
ax.set_title("rate constants: drawn plants (bars), lower and upper estimates")
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The differentiated kernel system against AD and finite differences
#
# (B2a) solved by the rate solver, the forward derivative of the CasADi kernel scheme, and a
# central difference of the kernel solver, in a random direction at a drawn plant and at the
# paper's plant. The rate solver is the exact derivative of the discrete scheme, so it matches AD
# to round-off and the difference to $O(\epsilon^2)$.

# %%
checks = []
for name, plant in (("drawn plant", pset.plant(Z[0])),
                    ("paper-2x2 plant", hyperno.paper_2x2_plant())):
    xs = np.linspace(0.0, 1.0, N_M + 1)
    rates = hyperno.ParameterRates(c1_t=np.cos(3 * xs), c2_t=xs, c3_t=np.sin(5 * xs) - 0.3,
                                   c4_t=lambda s: 1 - s**2, r_t=0.7)
    chk = kernel_rate_crosscheck(plant, rates, N_M, eps=1e-6)
    checks.append((name, chk))
    print(f"{name:16s}: max|K_t| = {chk.scale:.3g}; relative |B2a - AD| = {chk.ad_error:.2e}, "
          f"|B2a - FD| = {chk.fd_error:.2e}")
    assert chk.ad_error < 1e-10 and chk.fd_error < 1e-6

# %%
name, chk = checks[-1]
fig, ax = plt.subplots(1, 3, figsize=(11, 3.2))
for a_, data, title in zip(ax, (chk.b2a[0], chk.b2a[0] - chk.ad[0], chk.b2a[0] - chk.fd[0]),
                           ("$K^u_t$ from (B2a)", "(B2a) - AD", "(B2a) - FD"), strict=True):
    im = a_.imshow(data, origin="lower", extent=(0, 1, 0, 1))
    a_.set_title(title)
    a_.set_xlabel(r"$\xi$")
    a_.set_ylabel("x")
    fig.colorbar(im, ax=a_, shrink=0.8)
fig.suptitle(f"{name}, N = {chk.N}")
fig.tight_layout()
plt.show()
