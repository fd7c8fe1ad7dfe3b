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
# # (e) Every ERRATA item, checked and shown
#
# The seed paper's printing errors and traps (`docs/errata.md`, from the project's ERRATA), one
# section each: the check, its numbers and an assertion that would fail if the item were wrong
# or the toolkit followed the printed form.
#
# Size: `HYPERNO_NOTEBOOK_SIZE=small` (the test suite) or `full` (default).

# %%
import dataclasses
import math
import os
import time

import matplotlib.pyplot as plt
import numpy as np

import hyperno
from hyperno.symbolic import ARZ, PlantParameterError, paper_arz, veh_per_km
from hyperno.verify import (
    arz_boundary_coefficient,
    arz_type_kernels,
    identifier_boundary_residual,
    kernel_pde_residual,
    spectrum_row,
    target_system_residual,
)

SIZE = os.environ.get("HYPERNO_NOTEBOOK_SIZE", "full")
assert SIZE in ("small", "full"), f"HYPERNO_NOTEBOOK_SIZE = {SIZE!r}; use 'small' or 'full'"
SMALL = SIZE == "small"
# small mode solves single kernels in numpy: every new (lam, mu, N, form) would otherwise
# compile C once (1-10 s each; the suite runs with a fresh cache)
BACKEND = "numpy" if SIZE == "small" else "compiled"

# %% [markdown]
# ## 1. Kernel equations with spatially varying $c_4$
#
# The corrected system has $(c_1(\xi) - c_4(x))K^u$ and $(c_4(\xi) - c_4(x))K^m$; the printed one
# $(c_1(\xi) - c_4(\xi))K^u$ and no $c_4$ term for $K^m$. On the paper's plant
# ($c_4 = \cos(10.1 x)$) the two kernels differ by about 25 %; the corrected kernels satisfy the
# corrected PDE and map the plant to the target system, the printed ones do neither; and in
# closed loop (true parameters, $r = 1$) only the corrected kernels converge.
# (Along simulated data: notebook (a).)

# %%
plant = hyperno.paper_2x2_plant()
N1 = 100 if SMALL else 200
sc_, sp_ = (hyperno.solve_kernels(plant, N1, kernel_form=f, backend=BACKEND)
            for f in ("corrected", "as_printed"))
rel = max(np.nanmax(np.abs(sc_.Ku - sp_.Ku)) / np.nanmax(np.abs(sc_.Ku)),
          np.nanmax(np.abs(sc_.Km - sp_.Km)) / np.nanmax(np.abs(sc_.Km)))
pde = {f: max(kernel_pde_residual(s)) for f, s in (("corrected", sc_), ("as_printed", sp_))}
tsr = {f: target_system_residual(s) for f, s in (("corrected", sc_), ("as_printed", sp_))}
print(f"relative difference printed vs corrected kernels: {rel:.1%}")
print(f"corrected-PDE residual: {pde}; target-system residual: {tsr}")
assert 0.1 < rel < 0.5
assert pde["as_printed"] > 30 * pde["corrected"] and tsr["as_printed"] > 10 * tsr["corrected"]

# %%
plant_r1 = hyperno.paper_2x2_plant(r=1.0)
grids = (50, 100) if SMALL else (100, 200, 400)
norms = {}
for form in ("corrected", "as_printed"):
    for N in grids:
        prov = hyperno.ExactKernels.for_grid(1.0, 1.0, N, kernel_form=form, backend=BACKEND)
        run = hyperno.simulate(plant_r1, hyperno.Backstepping(provider=prov), T=2.5,
                               dt=0.25 / N, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                               m0=lambda x: x)
        norms[form, N] = run.norm()[-1]
for form in ("corrected", "as_printed"):
    print(f"{form:10s}: state norm at t = 2.5 for N = {grids}: "
          + ", ".join(f"{norms[form, N]:.2e}" for N in grids))
assert norms["corrected", grids[-1]] < 0.75 * norms["corrected", grids[0]]
assert norms["as_printed", grids[-1]] > 10 * norms["corrected", grids[-1]]
assert norms["as_printed", grids[-1]] > 0.7 * norms["as_printed", grids[0]]

# %%
fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
for a_, K, title in ((ax[0], sc_.Ku - sp_.Ku, "$K^u$ corrected - printed"),
                     (ax[1], sc_.Km - sp_.Km, "$K^m$ corrected - printed")):
    im = a_.imshow(K, origin="lower", extent=(0, 1, 0, 1))
    a_.set_xlabel(r"$\xi$")
    a_.set_ylabel("x")
    a_.set_title(title)
    fig.colorbar(im, ax=a_, shrink=0.8)
fig.suptitle(f"ERRATA 1: paper plant, N = {N1} (relative difference {rel:.0%})")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 2. Identifier boundary condition
#
# Only $\hat u(0) = (\hat r m(0) + u(0) m(0)^2)/(1 + m(0)^2)$ gives the error boundary value
# $e_1(0) = \tilde r m(0)/(1 + m(0)^2)$ the proof uses; the printed $\hat r u(0)$ does not.

# %%
e2c, e2p = identifier_boundary_residual("corrected"), identifier_boundary_residual("as_printed")
print(f"max |e1(0) - r~ m(0)/(1 + m(0)^2)| over random states: corrected {e2c:.2e}, "
      f"printed {e2p:.3g}")
assert e2c < 1e-12 and e2p > 0.1

# %% [markdown]
# ## 3. ARZ boundary coefficient
#
# $r_0 = (\rho^* V'(\rho^*) + v^*)/v^* = (v^* - \gamma p^*)/v^*$, with the derivative $V'$. Checked
# against a central difference of the nonlinear inflow condition; the printed form (with $V$) is
# another number. The 2x2 form's speeds and coefficient: $\lambda = v^*$,
# $\mu = \gamma p^* - v^*$, $c(x) = -e^{-x/(\tau v^*)}/\tau$.

# %%
arz = paper_arz()
r0, r0_num, r0_printed = arz_boundary_coefficient(arz)
print(f"r0 = {r0:.6g}, from the nonlinear boundary condition {r0_num:.6g}, printed form "
      f"{r0_printed:.6g}; lam = {arz.lam:g} m/s, mu = {arz.mu:g} m/s")
assert abs(r0 - r0_num) < 1e-6 * abs(r0) and abs(r0_printed - r0) > 0.5
assert math.isclose(r0, -2.0) and math.isclose(arz.lam, arz.v_star)
assert math.isclose(arz.mu, arz.gamma * arz.p_star - arz.v_star)

# %% [markdown]
# ## 4. ARZ equilibrium numbers
#
# Greenshields with $v_m = 40$ m/s, $\rho_m = 160$ veh/km, $\rho^* = 120$ veh/km, $\gamma = 1$
# gives $v^* = 10$ m/s, not the printed 36; an equilibrium off the fundamental diagram and a
# free-flow one are refused with messages that say so.

# %%
print(f"v* = V(rho*) = {arz.v_star:g} m/s")
assert math.isclose(arz.v_star, 10.0)
kw = dict(v_max=40.0, rho_max=veh_per_km(160.0), tau=60.0, gamma=1.0, length=600.0)
for bad, fragment in ((dict(rho_star=veh_per_km(120.0), v_star=36.0), "fundamental diagram"),
                      (dict(rho_star=veh_per_km(40.0)), "free flow")):
    try:
        ARZ(**kw, **bad)
    except PlantParameterError as exc:
        print(f"{bad}: {exc}")
        assert fragment in str(exc)
    else:
        raise AssertionError(f"{bad} was accepted")

# %% [markdown]
# ## 5. $\hat c(\xi, t)$, not $\hat c(x, t)$, in the ARZ kernel equations
#
# With the coefficient at $\xi$ the ARZ kernel problem ($c_3 = c(\xi)$, the other coefficients
# zero) has a closed form (`arz_type_kernels`), derived independently; the solver, which uses
# $c(\xi)$, converges to it at second order. (The paper's ARZ plant on the unit interval:
# $C = -1/\tau$, $b = L/(\tau v^*)$; a larger $1/\tau$ makes the test sharper, so both are run.)

# %%
for tau in (arz.tau, 10.0):
    p2 = arz.to_plant2x2(tau=tau)
    errs = []
    for N in (50, 100):
        sol = hyperno.solve_kernels(p2, N, backend=BACKEND)
        X, XI = np.meshgrid(sol.x, sol.x, indexing="ij")
        Ku, Km = arz_type_kernels(X, XI, lam=p2.lam, mu=p2.mu, r=p2.r, C=-1.0 / tau,
                                  b=arz.length / (tau * arz.v_star))
        low = XI <= X
        errs.append(max(np.abs(sol.Ku - Ku)[low].max(), np.abs(sol.Km - Km)[low].max())
                    / np.abs(Ku[low]).max())
    order = math.log2(errs[0] / errs[1])
    print(f"tau = {tau:g} s: relative error {errs[0]:.2e} (N = 50), {errs[1]:.2e} (N = 100), "
          f"order {order:.2f}")
    assert errs[1] < 5e-3 and order > 1.7

# %% [markdown]
# ## 6. Symbol clashes
#
# The ARZ pressure exponent is `ARZ.gamma`; the Lyapunov weight of the update laws is
# `AdaptationOptions.weight` and the identifier gain `AdaptationOptions.identifier_gain`
# (the paper's $\rho$, distinct from the density `rho_star`). No options field reuses `gamma`
# or `rho`. ($\|\chi\|_2$ is the squared norm: every norm in the toolkit says which it is.)

# %%
adapt_fields = {f.name for f in dataclasses.fields(hyperno.AdaptationOptions)}
arz_fields = {f.name for f in dataclasses.fields(ARZ)}
print("AdaptationOptions:", sorted(adapt_fields))
print("ARZ:", sorted(arz_fields))
assert {"weight", "identifier_gain"} <= adapt_fields and not {"gamma", "rho"} & adapt_fields
assert "gamma" in arz_fields and "rho" not in arz_fields

# %% [markdown]
# ## 7. Unstated speeds: $\lambda = \mu$, $\lambda > \mu$ and $\lambda < \mu$
#
# The solver must work for all three (a public port returns zero kernels when $\lambda = \mu$):
# against the closed form of item 5 with $C = -1$, $b = 0.7$, $r = 0.9$.

# %%
for lam, mu in ((1.0, 1.0), (2.0, 1.0), (0.5, 1.0)):
    p = hyperno.Plant2x2(lam=lam, mu=mu, c3=lambda x: -np.exp(-0.7 * x), r=0.9)
    sol = hyperno.solve_kernels(p, 100, backend=BACKEND)
    X, XI = np.meshgrid(sol.x, sol.x, indexing="ij")
    Ku, Km = arz_type_kernels(X, XI, lam=lam, mu=mu, r=0.9, C=-1.0, b=0.7)
    low = XI <= X
    err = np.abs(sol.Ku - Ku)[low].max() / np.abs(Ku[low]).max()
    print(f"lam = {lam:g}, mu = {mu:g}: max |Ku| = {np.nanmax(np.abs(sol.Ku)):.4g}, "
          f"relative error {err:.2e}")
    assert np.nanmax(np.abs(sol.Ku)) > 0.1 and err < 1e-3

# %% [markdown]
# ## 8. Table 1's grid sizes
#
# The paper lists dx = 0.01 as cheaper than dx = 0.05. Measured here (shown, not asserted: the
# suite makes no timing assertions; the small size times the numpy backend, the full size the
# compiled one). The finer grid has 25 times the triangle's nodes; measured on the 2-core dev VM,
# the numpy solve costs more on it, while a compiled solve at these sizes is dominated by its
# fixed call overhead (about 1 ms for either grid), so neither is cheaper. Table 1's order is
# not reproduced; our own timings are in `benchmarks/RESULTS.md`.

# %%
times = {}
for N in (20, 100):
    hyperno.solve_kernels(plant, N, backend=BACKEND)  # compile / load once
    t0 = time.perf_counter()
    for _ in range(20):
        hyperno.solve_kernels(plant, N, backend=BACKEND)
    times[N] = (time.perf_counter() - t0) / 20
print(", ".join(f"dx = {1 / N:g}: {1e3 * t:.3f} ms per solve" for N, t in times.items()))

# %% [markdown]
# ## 9. Closed-loop claims on two plant schemes
#
# The paper's 2x2 family with only $c_3$ nonzero, $r = 4$, exact kernels, true parameters: both
# the first-order (the paper's) and the second-order upwind scheme converge after
# $t = 1/\lambda + 1/\mu$; the second-order one also with an actuation delay of 0.01 s. The decay
# rate is the slope of $\log\|(u, m)\|$ after $t = 2.5$.

# %%
fam = hyperno.Plant2x2(lam=1.0, mu=1.0, c3=lambda x: np.sin(1 - 20.1 * x) + 1, r=4.0)
N9, T9 = (40, 5.0) if SMALL else (160, 8.0)
rates9 = {}
fig, ax = plt.subplots(figsize=(5.5, 3.5))
for scheme, delay in (("upwind1", 0.0), ("upwind2", 0.0), ("upwind2", 0.01)):
    dt = 0.4 / N9 if scheme == "upwind2" else 0.8 / N9
    prov = hyperno.ExactKernels.for_grid(1.0, 1.0, N9, backend=BACKEND)
    run = hyperno.simulate(fam, hyperno.Backstepping(provider=prov), T=T9, dt=dt, N=N9,
                           scheme=scheme, delay=delay, u0=lambda x: np.sin(2 * np.pi * x),
                           m0=lambda x: x)
    nrm = run.norm()
    late = run.t >= 2.5
    rate = np.polyfit(run.t[late], np.log(nrm[late]), 1)[0]
    rates9[scheme, delay] = rate
    ax.semilogy(run.t, nrm, label=f"{scheme}, delay {delay:g} s: rate {rate:.2f}/s")
    print(f"{scheme}, delay {delay:g} s, N = {N9}: decay rate after t = 2.5: {rate:.3f} 1/s, "
          f"norm at T = {nrm[-1]:.2e}")
ax.axvline(2.0, color="0.7", ls="--")
ax.set_xlabel("t (s)")
ax.set_ylabel(r"$\|(u, m)\|$")
ax.set_title(f"ERRATA 9: exact backstepping on two schemes, N = {N9}")
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()
assert all(r < -0.2 for r in rates9.values()), rates9

# %% [markdown]
# ## 10. The paper's ARZ configuration is open-loop stable
#
# Constant inflow flux at $x = 0$, speed actuated at $x = L$: the linearization is a delay
# equation with loop gain $|r_0| v^*/\mu\,(1 - e^{-L/(\tau v^*)}) \approx 0.63 < 1$, so the open
# loop decays, slowly (root $\approx -1/90$ 1/s). Shown as the spectral abscissa of the discretized
# linear open loop, against N. The controller's value here is the speed of convergence, not
# stabilization.

# %%
gain = abs(arz.r0) * arz.v_star / arz.mu * (1 - math.exp(-arz.length / (arz.tau * arz.v_star)))
print(f"loop gain = {gain:.4f}")
assert 0.6 < gain < 0.66
p_arz = arz.to_plant2x2()
spec = [spectrum_row(p_arz, N, case="paper-arz", loop="open-loop")
        for N in ((20, 50) if SMALL else (20, 50, 100, 200))]
for row in spec:
    print(f"N = {row.N}: spectral abscissa {row.abscissa:+.5f} 1/s (1/90 = {1 / 90:.5f})")
assert all(row.abscissa < 0 for row in spec)
assert abs(spec[-1].abscissa + 1 / 90) < 0.3 / 90
fig, ax = plt.subplots(figsize=(4.5, 3.2))
ax.plot([r.N for r in spec], [r.abscissa for r in spec], "o-")
ax.axhline(-1 / 90, color="C3", ls="--", label="-1/90 (delay equation)")
ax.axhline(0.0, color="k", lw=0.8)
ax.set_xlabel("N")
ax.set_ylabel("spectral abscissa (1/s)")
ax.set_title("ERRATA 10: paper ARZ open loop")
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()
