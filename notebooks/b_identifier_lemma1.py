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
# # (b) The identifier error dynamics and Lemma 1, measured along runs
#
# The passive identifier's errors $e_1 = u - \hat u$, $e_2 = m - \hat m$ obey (paper eq. e_1)
# $e_{1t} = -\lambda e_{1x} + \tilde c_1 u + \tilde c_2 m - \rho e_1\|\varpi\|^2$,
# $e_{2t} = \mu e_{2x} + \tilde c_3 u + \tilde c_4 m - \rho e_2\|\varpi\|^2$,
# $e_1(0) = \tilde r m(0)/(1 + m(0)^2)$ (ERRATA 2), $e_2(1) = 0$. With the update laws the
# functional $V_1 = \int e^{-\gamma_w x} e_1^2 + \int e^{\gamma_w x} e_2^2
# + \sum_i \gamma_i^{-1}\|\tilde c_i\|^2 + \frac{\lambda}{2\gamma_5}\tilde r^2$ satisfies
# $\dot V_1 \le -D(t)$ (Appendix A; $D$ in `hyperno.verify.IdentifierRun`). Lemma 1 lists what
# follows: the projection bounds, $\|e_i\| \in L^2 \cap L^\infty$, $\|e_i\|\|\varpi\| \in L^2$,
# boundary values in $L^2$, $\|\hat c_{it}\|, |\dot{\hat r}| \in L^2$ and
# $\tilde r m(0)/\sqrt{1 + m(0)^2} \in L^2$. Each is measured here on adaptive runs of the
# paper's 2x2 scenario; the ones the identity bounds by $V_1(0)$ are checked against that bound.
#
# Size: `HYPERNO_NOTEBOOK_SIZE=small` (the test suite) or `full` (default).

# %%
import math
import os

import matplotlib.pyplot as plt
import numpy as np

import hyperno
from hyperno.verify import identifier_run

SIZE = os.environ.get("HYPERNO_NOTEBOOK_SIZE", "full")
assert SIZE in ("small", "full"), f"HYPERNO_NOTEBOOK_SIZE = {SIZE!r}; use 'small' or 'full'"
sc = hyperno.SCENARIOS["paper-2x2"]()
N, T = (20, 6.0) if SIZE == "small" else (sc.N, sc.T)
plant, opts = sc.plant, sc.adaptation
ctrl = hyperno.AdaptiveBackstepping(options=opts)
res = hyperno.simulate(plant, ctrl, T=T, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, record_every=2)
run = identifier_run(res, plant, opts)
lam, mu, gw, rho = plant.lam, plant.mu, opts.weight, opts.identifier_gain
V0 = float(run.V1[0])
print(f"N = {N}, T = {T} s, dt = {sc.dt}: V1(0) = {V0:.4g}, V1(T) = {run.V1[-1]:.4g}, "
      f"state norm {res.norm()[0]:.3g} -> {res.norm()[-1]:.3g}")

# %% [markdown]
# ## $V_1$ is non-increasing, and the dissipation accounts for its decrease
#
# The identity says $V_1(0) - V_1(t) \ge \int_0^t D$ (equality while the projection is idle).
# On the grid the upwind schemes add numerical dissipation, so the measured decrease may exceed
# the integral of $D$; it must not fall short of it beyond the discretization error.

# %%
inc = np.diff(run.V1)
print(f"largest increase of V1 between samples: {inc.max():.3e} (relative to V1(0): "
      f"{inc.max() / V0:.2e}); total decrease {V0 - run.V1[-1]:.4g}")
assert inc.max() <= 1e-6 * V0, inc.max()
drop = V0 - run.V1
short = run.dissipated - drop
print(f"int_0^T D = {run.dissipated[-1]:.4g}, V1(0) - V1(T) = {drop[-1]:.4g}; the most "
      f"int_0^t D exceeds the decrease by: {short.max() / V0:.2e} V1(0)")
assert short.max() <= 0.02 * V0, short.max() / V0
assert run.dissipated[-1] >= 0.5 * drop[-1]  # D explains most of the decrease

# %%
fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
ax[0].plot(run.t, run.V1, label=r"$V_1(t)$")
ax[0].plot(run.t, V0 - run.dissipated, "--", label=r"$V_1(0) - \int_0^t D$")
ax[0].set_xlabel("t (s)")
ax[0].legend()
ax[0].set_title(r"$\dot V_1 \leq -D$")
ax[1].semilogy(run.t, run.e1_norm2, label=r"$\|e_1\|^2$")
ax[1].semilogy(run.t, run.e2_norm2, label=r"$\|e_2\|^2$")
ax[1].semilogy(run.t, run.varpi2, label=r"$\|\varpi\|^2$", alpha=0.6)
ax[1].set_xlabel("t (s)")
ax[1].legend()
fig.suptitle(f"paper-2x2, adaptive backstepping, N = {N}")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Without projection the dissipation is the whole decrease
#
# Above, the projection is active (the estimates reach their bounds), so part of the decrease of
# $V_1$ is the projection's. On a mildly coupled plant with bounds the projection never reaches,
# $\dot V_1 = -D$ holds with equality for the PDEs; on the grid $\int D$ falls short of the
# decrease only by the upwind schemes' numerical dissipation, which must shrink with the grid.

# %%
mild = hyperno.Plant2x2(lam=1.0, mu=1.0, c1=0.3, c2=-0.25, c3=lambda x: 0.5 * np.cos(2 * x),
                        c4=lambda x: 0.3 * np.sin(3 * x), r=0.8)
wide = hyperno.AdaptationOptions(c_bounds=(5.0, 5.0, 5.0, 5.0), r_bound=10.0)
share = {}
for Nm in ((20, 40) if SIZE == "small" else (20, 40, 80)):
    rm = hyperno.simulate(mild, hyperno.AdaptiveBackstepping(options=wide), T=2.0, dt=0.16 / Nm,
                          N=Nm, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    assert rm.clips.crossings == 0 and rm.clips.violations == 0  # projection idle
    ir = identifier_run(rm, mild, wide)
    share[Nm] = ir.dissipated[-1] / (ir.V1[0] - ir.V1[-1])
    assert np.all(ir.dissipated <= ir.V1[0] - ir.V1 + 1e-9 * ir.V1[0])
    print(f"N = {Nm}: int_0^T D / (V1(0) - V1(T)) = {share[Nm]:.4f}")
gaps = [1 - v for v in share.values()]
assert all(gaps[i + 1] < 0.6 * gaps[i] for i in range(len(gaps) - 1)) and gaps[-1] < 0.1, gaps

# %% [markdown]
# ## The memberships, with the bounds the identity gives
#
# From $\dot V_1 \le -D$: $\|e_1\|^2 \le e^{\gamma_w} V_1(0)$ and $\|e_2\|^2 \le V_1(0)$ for all
# $t$ ($L^\infty$), and the $L^2$ integrals below are each at most $V_1(0)$ divided by their
# coefficient in $D$. The last four items of Lemma 1 have no such bound in the proof; they are
# measured and their convergence is shown by the share of the integral in the second half of
# the run.

# %%
eg = math.exp(gw)
rows = [  # (name, measured, bound from the identity)
    ("sup ||e1||^2", run.e1_norm2.max(), eg * V0),
    ("sup ||e2||^2", run.e2_norm2.max(), V0),
    ("int ||e1||^2", run.integral(run.e1_norm2), eg * V0 / (lam * gw)),
    ("int ||e2||^2", run.integral(run.e2_norm2), V0 / (mu * gw)),
    ("int ||e1||^2 ||varpi||^2", run.integral(run.e1_norm2 * run.varpi2), eg * V0 / (2 * rho)),
    ("int ||e2||^2 ||varpi||^2", run.integral(run.e2_norm2 * run.varpi2), V0 / (eg * 2 * rho)),
    ("int e1(1)^2", run.integral(run.e1_at1**2), eg * V0 / lam),
    ("int e1(0)^2 m(0)^2", run.integral(run.e1_at0**2 * run.m_at0**2), V0 / lam),
    ("int e2(0)^2", run.integral(run.e2_at0**2), V0 / mu),
]
for name, v, b in rows:
    print(f"{name:26s} {v:11.4g} <= {b:11.4g}   (ratio {v / b:.3f})")
    assert v <= b, (name, v, b)

# %%
half = run.t >= run.t[-1] / 2
hm = run.t_mid >= run.t[-1] / 2
unbounded = [  # (name, samples at t or t_mid, mask of the second half)
    ("int e1(0)^2", run.e1_at0**2, half),
    ("int (e1(0) u(0))^2", (run.e1_at0 * run.u_at0) ** 2, half),
    ("int sum_i ||c_hat_i,t||^2", run.c_hat_t_norm2.sum(axis=1), hm),
    ("int r_hat_dot^2", run.r_hat_dot**2, hm),
    ("int r~^2 m(0)^2/(1+m(0)^2)", run.r_tilde**2 * run.m_at0**2 / (1 + run.m_at0**2), half),
]
for name, s, mask in unbounded:
    total = run.integral(s)
    second = run.integral(np.where(mask, s, 0.0))
    print(f"{name:30s} {total:11.4g}   second half of the run: {second / total:.2e} of it")
    assert np.isfinite(total) and second <= 0.05 * total, (name, total, second)

# %% [markdown]
# ## The projection keeps the estimates in the set (property 1)

# %%
cb = np.array(opts.c_bounds)
print("max_t ||c_hat_i||_inf / c-bar_i:", np.round(run.c_hat_sup.max(axis=0) / cb, 4),
      f"  max |r_hat| / r-bar: {np.abs(res.r_hat).max() / opts.r_bound:.4f}")
assert np.all(run.c_hat_sup <= cb * (1 + 1e-12)) and np.all(np.abs(res.r_hat) <= opts.r_bound)

# %%
fig, ax = plt.subplots(figsize=(5, 3.5))
for i in range(4):
    ax.plot(run.t, run.c_hat_sup[:, i] / cb[i],
            label=rf"$\|\hat c_{i + 1}\|_\infty/\bar c_{i + 1}$")
ax.plot(run.t, np.abs(res.r_hat) / opts.r_bound, label=r"$|\hat r|/\bar r$")
ax.axhline(1.0, color="k", lw=0.8)
ax.set_xlabel("t (s)")
ax.legend(fontsize=7)
ax.set_title("estimates against the projection bounds")
fig.tight_layout()
plt.show()
