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
# # (a) The transformation maps the plant to the target system
#
# The backstepping transformation
# $z = m - \int_0^x K^u(x,\xi) u(\xi)\,d\xi - \int_0^x K^m(x,\xi) m(\xi)\,d\xi$
# maps solutions of the plant $u_t = -\lambda u_x + c_1 u + c_2 m$, $m_t = \mu m_x + c_3 u + c_4 m$,
# $u(0) = r m(0)$ onto solutions of the target system $z_t = \mu z_x + c_4(x) z$ exactly when the
# kernels solve the kernel equations of ERRATA item 1. Here the plant is **simulated** (the paper's
# 2x2 plant, $c_4 = \cos(10.1 x)$ varies), the transformation is applied to the recorded states
# with the corrected and with the printed kernels, and the residual of the target equation is
# measured, with $z_t$ from time differences of the data. Then the closed loop: with the exact
# corrected kernels $z(1, t) = 0$ and $z$ is transported out in $1/\mu$.
#
# Size: `HYPERNO_NOTEBOOK_SIZE=small` (the test suite) or `full` (default).

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import hyperno
from hyperno.verify import (
    target_residual_along_run,
    target_system_residual,
    transformation_matrices,
)

SIZE = os.environ.get("HYPERNO_NOTEBOOK_SIZE", "full")
assert SIZE in ("small", "full"), f"HYPERNO_NOTEBOOK_SIZE = {SIZE!r}; use 'small' or 'full'"
GRIDS = (40, 80) if SIZE == "small" else (80, 160, 320)
# small mode solves single kernels in numpy: every new (lam, mu, N, form) would otherwise
# compile C once (1-10 s each; the suite runs with a fresh cache)
BACKEND = "numpy" if SIZE == "small" else "compiled"
plant = hyperno.paper_2x2_plant()

# %% [markdown]
# ## Residuals along an open-loop run
#
# Initial data $u_0 = m_0 = \sin^2(\pi x)$ satisfy $u(0) = r m(0)$, $m(1) = 0$ and their first
# compatibility conditions, so the solution is smooth enough for differences. The interior target
# equation does not involve the control, so the open loop will do (it is unstable, but
# $T = 1.5$ s is short). $dt$ is tied to the grid (CFL 0.4, RK4 and second-order upwind).

# %%
def u0(x):
    return np.sin(np.pi * x) ** 2


rows = []
for N in GRIDS:
    run = hyperno.simulate(plant, hyperno.OpenLoop(), T=1.5, dt=0.4 / N, N=N, u0=u0, m0=u0)
    kc = hyperno.solve_kernels(plant, N, backend=BACKEND)
    kp = hyperno.solve_kernels(plant, N, kernel_form="as_printed", backend=BACKEND)
    res_c = target_residual_along_run(run, kc, t_min=0.1)
    res_p = target_residual_along_run(run, kp, t_min=0.1)
    rows.append((N, res_c, res_p))
    print(f"N = {N:4d}: relative residual, corrected kernels {res_c:.3e}, printed {res_p:.3e}")

# %%
Ns = np.array([r[0] for r in rows])
corr = np.array([r[1] for r in rows])
printed = np.array([r[2] for r in rows])
orders = np.log2(corr[:-1] / corr[1:])
print("observed order of the corrected residual:", np.round(orders, 2))
# the corrected kernels: the residual is discretization error and falls with the grid
assert np.all(orders > 0.8), orders
assert corr[-1] < 0.05, corr
# the printed kernels: an O(1) residual that the grid does not remove
assert np.all(printed > 0.1) and printed[-1] > 0.8 * printed[0], printed
assert np.all(printed > 5 * corr)

# %% [markdown]
# The same check on manufactured states (no simulation: $u_t, m_t$ from the plant equations),
# `hyperno.verify.target_system_residual`, for comparison.

# %%
manu = [tuple(target_system_residual(hyperno.solve_kernels(plant, N, kernel_form=f,
                                                           backend=BACKEND))
              for f in ("corrected", "as_printed")) for N in GRIDS]
for N, (c, p) in zip(GRIDS, manu, strict=True):
    print(f"N = {N:4d}: manufactured states, corrected {c:.3e}, printed {p:.3e}")
assert manu[-1][0] < manu[0][0] and all(p > 10 * c for c, p in manu)

# %%
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.loglog(Ns, corr, "o-", label="corrected kernels (simulated data)")
ax.loglog(Ns, printed, "s-", label="printed kernels (simulated data)")
ax.loglog(Ns, [m[0] for m in manu], "o--", label="corrected (manufactured states)")
ax.loglog(Ns, [m[1] for m in manu], "s--", label="printed (manufactured states)")
ax.set_xlabel("N")
ax.set_ylabel(r"$\|z_t - \mu z_x - c_4 z\| / \|z_t\|$")
ax.set_title("target-system residual, paper 2x2 plant")
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The boundary condition $z(1, t) = 0$ under exact backstepping
#
# The control $U = \int_0^1 K^u(1, \xi) u + K^m(1, \xi) m$ makes $z(1, t) = 0$ for either kernel
# set (on the grid up to $O(h)$: the quadrature uses $m(1)$ of the previous step). With the
# corrected kernels $z$ then obeys a transport equation with zero inflow, so it vanishes after
# $1/\mu$ and the plant state after $1/\lambda + 1/\mu$; with the printed kernels $z$ obeys
# no such equation and does not vanish.

# %%
T = 4.0


def closed_loop(N, form):
    prov = hyperno.ExactKernels.for_grid(plant.lam, plant.mu, N, kernel_form=form,
                                         backend=BACKEND)
    run = hyperno.simulate(plant, hyperno.Backstepping(provider=prov), T=T, dt=0.4 / N, N=N,
                           u0=u0, m0=u0)
    Au, Am = transformation_matrices(hyperno.solve_kernels(plant, N, kernel_form=form,
                                                             backend=BACKEND))
    return run, run.m - run.u @ Au.T - run.m @ Am.T


out = {(N, "corrected"): closed_loop(N, "corrected") for N in GRIDS[-2:]}
out[GRIDS[-1], "as_printed"] = closed_loop(GRIDS[-1], "as_printed")
summary = {}
for (N, form), (run, Z) in out.items():
    i1 = np.searchsorted(run.t, 1.0 / plant.mu + 0.2)
    summary[N, form] = (np.abs(Z[1:, -1]).max() / np.abs(Z).max(),
                        np.abs(Z[i1:]).max() / np.abs(Z).max(), run.norm()[-1])
    print(f"N = {N}, {form:10s}: max |z(1,t)| / max |z| = {summary[N, form][0]:.2e}, "
          f"max |z| after t = 1/mu + 0.2 (relative) = {summary[N, form][1]:.2e}, "
          f"state norm at T = {summary[N, form][2]:.2e}")
Nc, Nf = GRIDS[-2:]
assert summary[Nf, "corrected"][0] < 0.6 * summary[Nc, "corrected"][0]  # O(h) -> 0
assert summary[Nf, "corrected"][0] < 0.05 and summary[Nf, "as_printed"][0] < 0.05
assert summary[Nf, "corrected"][1] < 0.1 < summary[Nf, "as_printed"][1]
assert summary[Nf, "corrected"][2] < 0.1 * summary[Nf, "as_printed"][2]

# %%
fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
for form in ("corrected", "as_printed"):
    run, Z = out[Nf, form]
    ax[0].semilogy(run.t, np.sqrt(np.mean(Z**2, axis=1)), label=form)
    ax[1].semilogy(run.t, run.norm(), label=form)
for a_ in ax:
    a_.axvline(1 / plant.mu, color="0.7", ls=":")
    a_.axvline(1 / plant.lam + 1 / plant.mu, color="0.7", ls="--")
    a_.set_xlabel("t (s)")
    a_.legend()
ax[0].set_ylabel(r"rms of $z(\cdot, t)$")
ax[1].set_ylabel(r"$\|(u, m)\|$")
fig.suptitle(f"exact backstepping, N = {Nf}: corrected vs printed kernels (ERRATA 1)")
fig.tight_layout()
plt.show()
