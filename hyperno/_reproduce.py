r"""The paper's tables and figures from one call: :func:`reproduce` (``hyperno reproduce``).

Every item (:data:`ITEMS`) writes its files under ``DIR/<item>/`` and a cache record
``DIR/.cache/<item>.json`` holding the content hash of its inputs (:func:`item_key`: the
package's source, the options, the seeds, the shipped models' checksums and the keys of the items
it reads) and the SHA-256 of each file it wrote. A later run with the same inputs finds the record
and the files intact and skips the item; a killed run therefore resumes at the item it was in
(each file is written atomically). A record that cannot be read, or whose files are missing or
changed, is reported in one line and the item is made again.

The shipped models (:func:`hyperno.learn.pretrained`) are used; items that need a model or result
another part of the project has not produced yet (the loop-trained 2x2 model
``paper-2x2-loop``) say "not available in this build" in the report instead of
failing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import HypernoError, ParameterError

log = logging.getLogger("hyperno.reproduce")

GAIN_MODEL = "paper-2x2-gain"
"""The shipped paper-family gain model (direct draws, N = 20)."""
LOOP_MODEL = "paper-2x2-loop"
"""The loop-trained 2x2 model of the network-in-the-loop issue (used when shipped)."""
ARZ_MODEL = "paper-arz-gain"
"""The shipped ARZ model of Table 2 (N = 100)."""
TEST_SIGMA = (4.0, 0.9, 20.1, 10.1)
TEST_R = 4.0
SEED = 0
"""Root seed of every random draw here (the test draws of Table 1 use ``SEED + 1``, never a
training seed)."""

SEED_TABLE1 = (  # the seed's Table 1, rows in the printed order (see ERRATA item 8)
    # dx, numerical solver (s), NO (s), speedup as printed, error as printed
    (0.01, 8.221e-3, 4.38e-3, "2x", 0.024),
    (0.05, 2.432e-2, 4.42e-3, "58x", 0.031),
    (0.001, 8.701e-1, 4.513e-3, "192x", 0.037),
    (0.0005, 3.191, 4.631e-3, "689x", 0.045),
)
SEED_TABLE2 = {"exact": (1.51, 0.0, 0.0), "network": (0.043, 0.021, 0.011)}
"""The seed's Table 2: computation time (s), MSE % of rho and of v."""


PPO_BUDGET: dict[str, Any] = {"timesteps": 100_000_000}
"""Overrides of the tuned PPO configuration (``hyperno.rl._search.tuned_config``: VecNormalize,
8 environments, the best of the 2026-12-22 search) for the ``--retrain`` run (one seed,
trained at omega_0 = 2): a step count it does not reach, so :data:`PPO_CPU_SECONDS` ends it."""
PPO_CPU_SECONDS = 1800.0
"""Training CPU-time cap of that run (s of process CPU time, ``train_seed(max_cpu_seconds=)``):
30 CPU-min, the budget of the tuned PPO row of ``benchmarks/ppo_compare.py``
(benchmarks/RESULTS.md, docs/datasets.md). CPU time, not wall time, so that a loaded machine
trains the same budget, only slower; a resumed run continues from the CPU time saved in its
checkpoint."""


class ReproduceError(HypernoError, ValueError):
    """A reproduce run cannot start or go on (a bad ``--out``, a damaged cache it cannot
    replace)."""


@dataclass(frozen=True, kw_only=True)
class Options:
    """What a run does; every field enters each item's cache key."""

    quick: bool = False
    """Shipped models and short horizons (<= 10 min on 2 cores)."""
    retrain: bool = False
    """Also train what the quick run takes from the shipped models (PPO's budget)."""
    seed: int = SEED


@dataclass
class Done:
    """What an item produced: files (relative to the output folder) and a JSON-ready result."""

    files: list[str] = field(default_factory=list)
    result: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Item:
    name: str
    title: str
    make: Callable[[Context], Done]
    needs: tuple[str, ...] = ()
    models: tuple[str, ...] = ()


@dataclass
class Context:
    """Handed to each item: where to write, the options, the results of the items it needs."""

    out: Path
    options: Options
    results: dict[str, dict[str, Any]]

    def path(self, item: str, name: str) -> Path:
        p = self.out / item / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def rel(self, p: Path) -> str:
        return p.relative_to(self.out).as_posix()


# ---------------------------------------------------------------------------------------------
# helpers


def _atomic_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _save_fig(fig: Any, path: Path, dpi: int = 110) -> Path:
    from io import BytesIO

    from hyperno._plots import _plt

    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    _plt().close(fig)
    _atomic_bytes(path, buf.getvalue())
    return path


def _save_npz(path: Path, **arrays: NDArray) -> Path:
    from io import BytesIO

    buf = BytesIO()
    np.savez_compressed(buf, **arrays)
    _atomic_bytes(path, buf.getvalue())
    return path


def _sha(path: Path) -> str:
    from hyperno.learn._pretrained import file_sha256

    return file_sha256(path)


def source_hash() -> str:
    """SHA-256 over the package's Python sources (the code version of every cache key)."""
    import hyperno

    root = Path(hyperno.__file__).resolve().parent.parent
    h = hashlib.sha256()
    pkgs = ("hyperno", "symbolic", "discretize", "learn", "verify")
    files = sorted(p for d in pkgs for p in (root / d).rglob("*.py") if (root / d).is_dir())
    if not files:  # an installed package: hyperno/ holds every room
        files = sorted((root / "hyperno").rglob("*.py"))
    for p in files:
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def _model_sha(name: str) -> str | None:
    from hyperno.learn._pretrained import FOLDER

    p = FOLDER / f"{name}.json"
    if not p.is_file():
        return None
    try:
        return str(json.loads(p.read_text()).get("sha256"))
    except (OSError, ValueError):
        return "unreadable"


def have_model(name: str) -> bool:
    """Whether the shipped model ``name`` is in this build."""
    from hyperno.learn._pretrained import catalog

    return name in catalog()


def _heat(ax: Any, x: NDArray, t: NDArray, Z: NDArray, title: str, *, xlabel: str,
          label: str, centred: bool = True, cmap: str | None = None) -> None:
    """:func:`hyperno._plots._heat` in the report's style: a diverging scale centred on zero
    for signed data (``centred``), viridis otherwise; the y label left to the caller."""
    from hyperno._plots import _heat as heat

    heat(ax, x, t, Z, title, xlabel=xlabel, cmap=cmap or ("RdBu_r" if centred else "viridis"),
         label=label, ylabel=None, title_size=10)


def _rel_l2(a: NDArray, ref: NDArray) -> float:
    return float(np.linalg.norm(a - ref) / max(np.linalg.norm(ref), 1e-300))


# ---------------------------------------------------------------------------------------------
# the items


def make_table1(ctx: Context) -> Done:
    """Kernel time per call against the grid: exact solvers and the network (Table 1)."""
    import torch

    from hyperno.learn import FamilySet, gain_errors, load_dataset, pretrained

    torch.set_num_threads(1)
    sizes = (20, 100, 200) if ctx.options.quick else (20, 100, 200, 1000, 2000)
    budget = 0.3 if ctx.options.quick else 0.8
    net20 = pretrained(GAIN_MODEL, on_ood="count")
    rows = [_table1_row(ctx, N, net20, budget) for N in sizes]
    n_test = 1000 if ctx.options.quick else 4000
    test_dir = ctx.out / ".cache" / "data" / f"family-test-N20-n{n_test}-s{ctx.options.seed + 1}"
    from hyperno.learn import DatasetSpec, generate_dataset

    generate_dataset(test_dir, DatasetSpec(generator=FamilySet(margin=0.0), n=n_test, N=20,
                                           seed=ctx.options.seed + 1), workers=1,
                     progress=False)
    test = load_dataset(test_dir)
    e = gain_errors(net20.model, test)
    acc = {"draws": n_test, "seed": ctx.options.seed + 1, "median": float(np.median(e)),
           "p99": float(np.quantile(e, 0.99)), "max": float(e.max())}
    md = ["| dx | N | exact, numpy triangle (s) | exact, compiled triangle (s) | exact, "
          "compiled gains (s) | network gains, batch 1 (s) | numpy triangle / network | "
          "compiled gains / network | seed: solver (s), NO (s), speed-up, error |",
          "|---|---|---|---|---|---|---|---|---|"]
    seed_by_dx = {round(r[0], 6): r for r in SEED_TABLE1}
    for r in rows:
        s = seed_by_dx.get(round(r["dx"], 6))
        md.append(f"| {r['dx']:g} | {r['N']} | {r['numpy_triangle_s']:.3g} | "
                  f"{r['compiled_triangle_s']:.3g} | {r['compiled_gain_s']:.3g} | "
                  f"{r['network_s']:.3g} ({r['network_note']}) | "
                  f"{r['numpy_triangle_s'] / r['network_s']:.3g}x | "
                  f"{r['compiled_gain_s'] / r['network_s']:.2f}x | "
                  + (f"{s[1]:g}, {s[2]:g}, {s[3]}, {s[4]:g}" if s else "-") + " |")
    md.append("")
    md.append(f"Network gain error of `{GAIN_MODEL}` at N = 20 on {n_test} fresh uniform draws "
              f"of the paper's box (seed {acc['seed']}): relative L2 median {acc['median']:.2e}, "
              f"99th percentile {acc['p99']:.2e}, max {acc['max']:.2e} (the seed prints an "
              "average absolute error of 0.024-0.045).")
    p = ctx.path("table1", "table1.md")
    _atomic_bytes(p, ("\n".join(md) + "\n").encode())
    return Done([ctx.rel(p)], {"rows": rows, "accuracy": acc, "markdown": "\n".join(md)})


def _table1_row(ctx: Context, N: int, net20: Any, budget: float) -> dict[str, Any]:
    """One grid of Table 1: seconds per call of each solver and of the network."""
    from hyperno import KernelSolver, paper_2x2_plant
    from hyperno.learn import NetworkKernels, build_model, fit_statistics, make_config

    solver = KernelSolver(1.0, 1.0, N)
    slow = KernelSolver(1.0, 1.0, N, backend="numpy")
    c = paper_2x2_plant(TEST_SIGMA, TEST_R).sample(solver.x)
    row: dict[str, Any] = {"N": N, "dx": 1.0 / N}
    row["numpy_triangle_s"] = _timed(lambda: slow.triangle(c, TEST_R), budget)
    row["compiled_triangle_s"] = _timed(lambda: solver.triangle(c, TEST_R), budget)
    row["compiled_gain_s"] = _timed(lambda: solver.gain(c, TEST_R), budget)
    if N == net20.N:
        net = net20
        row["network_note"] = f"shipped {GAIN_MODEL}"
    else:  # time does not depend on the weights: an untrained model of the same shape
        cfg = make_config("gain", **{**_gain_shape(net20), "N": N})
        if cfg.n_basis > N + 1:
            cfg = make_config("gain", **{**_gain_shape(net20), "N": N, "n_basis": N + 1})
        draws = _family_draws(ctx, N, 16, seed=ctx.options.seed)
        net = NetworkKernels(build_model(cfg, fit_statistics(cfg, draws)), on_ood="count")
        row["network_note"] = "untrained, same shape: timing only"
    row["network_s"] = _timed(lambda: net.gains(c, TEST_R), budget)
    return row


def _gain_shape(net: Any) -> dict[str, Any]:
    cfg = net.model.config
    return {"width": cfg.width, "depth": cfg.depth, "activation": cfg.activation,
            "n_basis": cfg.n_basis}


def _family_draws(ctx: Context, N: int, n: int, *, seed: int) -> Any:
    from hyperno.learn import DatasetSpec, FamilySet, generate_dataset, load_dataset

    d = ctx.out / ".cache" / "data" / f"family-N{N}-n{n}-s{seed}"
    generate_dataset(d, DatasetSpec(generator=FamilySet(), n=n, N=N, seed=seed), workers=1,
                     progress=False)
    return load_dataset(d)


def _timed(f: Callable[[], Any], budget: float) -> float:
    """Seconds per call of ``f``: the best of short blocks (the least disturbed on a shared
    machine), about ``budget`` seconds in all (:func:`hyperno._bench.best_block_seconds`)."""
    from hyperno._bench import best_block_seconds

    return best_block_seconds(f, budget=budget)


def _arz_setup(ctx: Context) -> tuple[Any, Any]:
    from hyperno import SCENARIOS

    sc = SCENARIOS["paper-arz"]()
    return sc, sc.arz.to_plant2x2()


def make_table2(ctx: Context) -> Done:
    """ARZ: exact-kernel against network-based adaptive loop over 300 s (Table 2), and the
    runs the ARZ figures read."""
    import torch

    from hyperno import AdaptiveBackstepping, ExactKernels, OpenLoop, simulate_arz
    from hyperno.discretize import gain_errors_along, loop_mse_percent
    from hyperno.learn import pretrained

    torch.set_num_threads(1)
    sc, plant = _arz_setup(ctx)
    N = sc.N
    net = pretrained(ARZ_MODEL, on_ood="count")
    if net.N != N:
        raise ReproduceError(f"shipped model {ARZ_MODEL} has N = {net.N}; paper-arz uses {N}.")
    exact = ExactKernels.for_grid(plant.lam, plant.mu, N, backend="compiled")

    def run(prov: Any, T: float) -> tuple[Any, dict]:
        ctrl = OpenLoop() if prov is None else AdaptiveBackstepping(provider=prov,
                                                                    options=sc.adaptation)
        tm: dict = {}
        c0 = time.process_time()
        res = simulate_arz(sc.arz, ctrl, T=T, dt=sc.dt, N=N, rho0=sc.rho0, v0=sc.v0,
                           fv_scheme=sc.fv_scheme, timings=tm)
        tm["cpu"] = time.process_time() - c0
        return res, tm

    for prov in (exact, net, None):  # warm-up: a process's first loop pays for first calls
        run(prov, 20 * sc.dt)
    net = pretrained(ARZ_MODEL, on_ood="count")  # counting from zero
    T = sc.T
    runs = {"exact": run(exact, T), "network": run(net, T), "open": run(None, T)}
    ref = runs["exact"][0]
    ood = {"count": int(net.ood_count), "calls": int(net.calls)}  # the run's own calls
    err = gain_errors_along(runs["network"][0].loop, net, exact)
    replay = {}
    for name, prov in (("exact", exact), ("network", net)):
        lp = runs[name][0].loop
        pairs = [(c, float(r)) for c, r in zip(lp.c_hat, lp.r_hat, strict=True)]
        best = float("inf")
        for _ in range(3):
            c0 = time.process_time()
            for c, r in pairs:
                prov.gains(c, r)
            best = min(best, time.process_time() - c0)
        replay[name] = best
    rows = {}
    for name, (res, tm) in runs.items():
        m = loop_mse_percent(res, ref, sc.arz)
        rows[name] = {"kernel_s": float(tm.get("kernel", 0.0)), "loop_cpu_s": tm["cpu"],
                      "replay_cpu_s": replay.get(name), "mse_rho": m["rho"], "mse_v": m["v"],
                      "mse_rho_dev": m["rho_dev"], "mse_v_dev": m["v_dev"],
                      "final_deviation": float(res.deviation(sc.arz)[-1])}
    n_calls = int(ref.t.size)
    md = ["| controller | kernel/gain calls over 300 s, CPU replayed (s) | per call (us) | "
          "whole loop CPU (s) | MSE % rho | MSE % v | MSE % of the deviation, rho / v | "
          "seed: time (s), MSE % rho, v |", "|---|---|---|---|---|---|---|---|"]
    labels = {"exact": "exact kernels (compiled solver)", "network": f"network ({ARZ_MODEL})",
              "open": "open loop (U = 0)"}
    for name, r in rows.items():
        s = SEED_TABLE2.get(name)
        rp = r["replay_cpu_s"]
        md.append(f"| {labels[name]} | " + (f"{rp:.3f} | {rp / n_calls * 1e6:.1f}" if rp else
                                            "- | -")
                  + f" | {r['loop_cpu_s']:.2f} | {r['mse_rho']:.2e} | {r['mse_v']:.2e} | "
                  f"{r['mse_rho_dev']:.2e} / {r['mse_v_dev']:.2e} | "
                  + (f"{s[0]:g}, {s[1]:g}, {s[2]:g}" if s else "-") + " |")
    md.append("")
    md.append(f"tau = {sc.arz.tau:g} s, T = {T:g} s, dt = {sc.dt:g} s, {N} cells, "
              f"{sc.fv_scheme}; {n_calls} gain calls per adaptive run; network: {ood['count']} "
              f"of {ood['calls']} calls out of distribution, relative gain error along its run "
              f"median {np.median(err['rel']):.2e}, max {err['rel'].max():.2e}.")
    p = ctx.path("table2", "table2.md")
    _atomic_bytes(p, ("\n".join(md) + "\n").encode())
    every = 10  # the figures need every 10th record (1 s), the MSE above used all of them
    sl = slice(None, None, every)
    arrays = {"t": ref.t[sl], "x": ref.x, "x_unit": ref.loop.x,
              "c3_true": plant.sample(ref.loop.x)[2]}
    for name, (res, _) in runs.items():
        arrays[f"rho_{name}"] = res.rho[sl]
        arrays[f"v_{name}"] = res.v[sl]
        if name != "open":
            arrays[f"chat3_{name}"] = res.loop.c_hat[sl, 2]
            arrays[f"tloop_{name}"] = res.loop.t[sl]
    npz = _save_npz(ctx.path("table2", "arz_runs.npz"), **arrays)
    return Done([ctx.rel(p), ctx.rel(npz)],
                {"rows": rows, "calls": n_calls, "ood": ood,
                 "gain_error_median": float(np.median(err["rel"])),
                 "gain_error_max": float(err["rel"].max()), "markdown": "\n".join(md),
                 "tau": sc.arz.tau, "rho_star": sc.arz.rho_star, "v_star": sc.arz.v_star,
                 "length": sc.arz.length})


def make_fig3(ctx: Context) -> Done:
    """The training and test loss of the shipped models (from their checkpoints)."""
    from hyperno._plots import _plt
    from hyperno.learn._pretrained import pretrained_path
    from hyperno.learn._train import load_checkpoint

    plt = _plt()
    names = [n for n in (GAIN_MODEL, ARZ_MODEL, LOOP_MODEL) if have_model(n)]
    fig, axs = plt.subplots(1, len(names), figsize=(5.2 * len(names), 4.0), squeeze=False)
    final = {}
    for ax, name in zip(axs[0], names, strict=True):
        h = load_checkpoint(pretrained_path(name), check_version=False).history
        ax.semilogy(h["epoch"], h["train"], "C0", label="train")
        ax.semilogy(h["epoch"], h["test"], "C3", label="test (held-out draws/runs)")
        ax.set_xlabel("epoch")
        ax.set_ylabel("relative L2 error of the gains")
        ax.set_title(name, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        final[name] = {"epochs": int(h["epoch"][-1]), "train": float(h["train"][-1]),
                       "test": float(h["test"][-1])}
    fig.suptitle("Training and test loss of the shipped models (the paper's Fig. 3)")
    fig.tight_layout()
    p = _save_fig(fig, ctx.path("fig3", "fig3_loss.png"))
    return Done([ctx.rel(p)], {"final": final})


def make_fig4(ctx: Context) -> Done:
    """Kernels at the test point: exact triangles, the network's gains and their error."""
    from hyperno import KernelSolver, paper_2x2_plant
    from hyperno._plots import _plt
    from hyperno.learn import pretrained

    net = pretrained(GAIN_MODEL, on_ood="count")
    N = net.N
    fine = 200
    sol = KernelSolver(1.0, 1.0, fine)
    c_f = paper_2x2_plant(TEST_SIGMA, TEST_R).sample(sol.x)
    Ku, Km = sol.triangle(c_f, TEST_R)
    coarse = KernelSolver(1.0, 1.0, N)
    c = paper_2x2_plant(TEST_SIGMA, TEST_R).sample(coarse.x)
    eu, em = coarse.gain(c, TEST_R)
    gu, gm = net.gains(c, TEST_R)
    plt = _plt()
    fig, axs = plt.subplots(3, 2, figsize=(11, 11.5))
    x = sol.x
    for k, (nm, K) in enumerate((("K^u", Ku), ("K^m", Km))):
        _heat(axs[0, k], x, x, np.asarray(K).T, rf"exact $\breve {nm}(x, \xi)$ (N = {fine})",
              xlabel="x", label=rf"${nm}$")
        axs[0, k].set_ylabel(r"$\xi$")
        axs[0, k].plot([0, 1], [0, 1], "k-", lw=0.6)
    xs = coarse.x
    for k, (nm, e, g) in enumerate((("K^u", eu, gu), ("K^m", em, gm))):
        ax = axs[1, k]
        ax.plot(xs, e, "k-", lw=2, label=rf"exact $\breve {nm}(1, \xi)$")
        ax.plot(xs, g, "C1--o", ms=3, lw=1.5, label=rf"network $\hat {nm}(1, \xi)$")
        ax.set_xlabel(r"$\xi$")
        ax.set_ylabel(rf"${nm}(1, \xi)$")
        ax.set_title(f"gains at x = 1 (N = {N}, the control law's input)", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax = axs[2, k]
        ax.plot(xs, e - g, "C3-o", ms=3)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel(r"$\xi$")
        ax.set_ylabel("error")
        ax.set_title(rf"$\breve {nm}(1, \xi) - \hat {nm}(1, \xi)$", fontsize=10)
        ax.grid(True, alpha=0.3)
    rel = float(np.linalg.norm(np.concatenate([gu - eu, gm - em]))
                / np.linalg.norm(np.concatenate([eu, em])))
    fig.suptitle(rf"Kernels at $\sigma$ = {TEST_SIGMA}, r = {TEST_R:g} (the paper's Fig. 4); "
                 f"model {GAIN_MODEL} (gains only): relative error {rel:.1e}")
    fig.tight_layout()
    p = _save_fig(fig, ctx.path("fig4", "fig4_kernels.png"))
    return Done([ctx.rel(p)], {"relative_gain_error": rel, "model": GAIN_MODEL,
                               "ood": int(net.ood_count)})


def _loop_model() -> str:
    return LOOP_MODEL if have_model(LOOP_MODEL) else GAIN_MODEL


def _run_2x2(prov: Any, *, T: float, N: int, omega0: float | None = None,
             record_every: int = 10) -> tuple[Any, float | None]:
    from hyperno import SCENARIOS, AdaptiveBackstepping, SimulationBlowUp, paper_2x2_plant
    from hyperno import simulate as sim

    sc = SCENARIOS["paper-2x2"]()
    u0 = sc.u0 if omega0 is None else (lambda x: np.sin(omega0 * np.pi * x))
    kw = {} if prov is None else {"provider": prov}
    try:
        res = sim(paper_2x2_plant(), AdaptiveBackstepping(options=sc.adaptation, **kw), T=T,
                  dt=sc.dt, N=N, u0=u0, m0=sc.m0, record_every=record_every)
        return res, None
    except SimulationBlowUp as exc:
        if exc.result is None:
            raise
        return exc.result, float(exc.result.t[-1])


def make_loop2x2(ctx: Context) -> Done:
    """The paper-2x2 adaptive loop with exact kernels and with the network's gains: the runs
    Figs. 5 and 6 read."""
    import torch

    from hyperno.learn import pretrained

    torch.set_num_threads(1)
    name = _loop_model()
    net = pretrained(name, on_ood="count")
    T = 10.0 if ctx.options.quick else 20.0
    ex, ex_blow = _run_2x2(None, T=T, N=net.N)
    no, no_blow = _run_2x2(net, T=T, N=net.N)
    n = min(ex.t.size, no.t.size)
    from hyperno import paper_2x2_plant

    c_true = paper_2x2_plant().sample(ex.x)
    npz = _save_npz(ctx.path("loop2x2", "loop2x2.npz"), t=ex.t[:n], x=ex.x, u=ex.u[:n],
                    m=ex.m[:n], u_no=no.u[:n], m_no=no.m[:n], c_hat=ex.c_hat[:n],
                    c_hat_no=no.c_hat[:n], r_hat=ex.r_hat[:n], r_hat_no=no.r_hat[:n],
                    c_true=c_true, norm=ex.norm()[:n], norm_no=no.norm()[:n])
    return Done([ctx.rel(npz)], {
        "model": name, "T": T, "N": net.N, "ood": int(net.ood_count), "calls": int(net.calls),
        "blowup_exact": ex_blow, "blowup_network": no_blow,
        "final_norm_exact": float(ex.norm()[-1]), "final_norm_network": float(no.norm()[-1]),
        "state_error": _rel_l2(np.stack([no.u[:n], no.m[:n]]), np.stack([ex.u[:n], ex.m[:n]])),
        "loop_trained": name == LOOP_MODEL})


def make_fig5(ctx: Context) -> Done:
    """Closed-loop u(x, t), m(x, t): exact kernels, the network, their difference."""
    from hyperno._plots import _plt

    info = ctx.results["loop2x2"]
    d = np.load(ctx.out / "loop2x2" / "loop2x2.npz")
    plt = _plt()
    fig, axs = plt.subplots(2, 3, figsize=(15, 8.4))
    for i, (s, lab) in enumerate((("u", "u"), ("m", "m"))):
        a, b = d[s], d[f"{s}_no"]
        _heat(axs[i, 0], d["x"], d["t"], a, f"{lab}(x, t), exact kernels", xlabel="x",
              label=lab)
        _heat(axs[i, 1], d["x"], d["t"], b, rf"${lab}_{{NO}}(x, t)$, network gains",
              xlabel="x", label=lab)
        _heat(axs[i, 2], d["x"], d["t"], b - a, rf"${lab}_{{NO}} - {lab}$", xlabel="x",
              label="difference")
        for ax in axs[i]:
            ax.set_ylabel("t (s)")
    note = (f"model {info['model']}: {info['ood']} of {info['calls']} gain calls out of its "
            "training distribution")
    if not info["loop_trained"]:
        note += (f"; {LOOP_MODEL} is not available in this build, so the direct-draw model "
                 "runs the loop (ERRATA 12: the loop's estimates are not family members)")
    if info["blowup_network"] is not None:
        note += f"; the network loop blew up at t = {info['blowup_network']:.2f} s"
    fig.suptitle("paper-2x2 closed loop, adaptive control (the paper's Fig. 5)")
    fig.text(0.5, 0.01, note, ha="center", fontsize=9, style="italic", wrap=True)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    p = _save_fig(fig, ctx.path("fig5", "fig5_states.png"))
    return Done([ctx.rel(p)], {"note": note})


def make_fig6(ctx: Context) -> Done:
    r"""The estimates :math:`\hat c_1..\hat c_4` (final, against x) and :math:`\hat r(t)` of the
    network loop, with the exact-kernel loop's and the truth."""
    from hyperno import paper_2x2_plant
    from hyperno._plots import _plt

    info = ctx.results["loop2x2"]
    d = np.load(ctx.out / "loop2x2" / "loop2x2.npz")
    plt = _plt()
    fig, axs = plt.subplots(1, 5, figsize=(20, 4.2))
    x = d["x"]
    for i in range(4):
        ax = axs[i]
        ax.plot(x, d["c_true"][i], "b--", lw=2, label="true")
        ax.plot(x, d["c_hat_no"][-1, i], "r-", lw=1.5, label="estimate, network")
        ax.plot(x, d["c_hat"][-1, i], "C7:", lw=1.5, label="estimate, exact kernels")
        ax.set_xlabel("x")
        ax.set_ylabel(rf"$\hat c_{i + 1}(x)$ (1/s)")
        ax.set_title(rf"$\hat c_{i + 1}$ at t = {d['t'][-1]:g} s", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    ax = axs[4]
    ax.axhline(paper_2x2_plant().r, color="b", ls="--", lw=2, label="true r")
    ax.plot(d["t"], d["r_hat_no"], "r-", lw=1.5, label="network")
    ax.plot(d["t"], d["r_hat"], "C7:", lw=1.5, label="exact kernels")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\hat r(t)$")
    ax.set_title(r"$\hat r(t)$", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(f"paper-2x2 parameter estimates (the paper's Fig. 6); model {info['model']}")
    fig.tight_layout()
    p = _save_fig(fig, ctx.path("fig6", "fig6_estimates.png"))
    dx = float(x[1] - x[0])
    err = [float(np.sqrt(dx) * np.linalg.norm(d["c_hat_no"][-1, i] - d["c_true"][i])) for i in
           range(4)]
    return Done([ctx.rel(p)], {"c_error_l2_network": err,
                               "r_hat_final_network": float(d["r_hat_no"][-1]),
                               "r_hat_final_exact": float(d["r_hat"][-1])})


def make_fig7(ctx: Context) -> Done:
    """The RL comparison at omega_0 = 2 and 10: the adaptive loop (network gains) against PPO
    (trained only with ``--retrain``)."""
    import torch

    from hyperno._plots import _plt
    from hyperno.learn import pretrained

    torch.set_num_threads(1)
    name = _loop_model()
    T = 10.0
    runs: dict[tuple[str, float], tuple[Any, float | None]] = {}
    ood = {}
    for w in (2.0, 10.0):
        net = pretrained(name, on_ood="count")
        runs[("network", w)] = _run_2x2(net, T=T, N=net.N, omega0=w)
        ood[w] = (int(net.ood_count), int(net.calls))
        runs[("exact", w)] = _run_2x2(None, T=T, N=net.N, omega0=w)
    ppo = _ppo_runs(ctx, T=T, N=net.N)
    plt = _plt()
    fig, axs = plt.subplots(2, 3, figsize=(16, 8.6))
    result: dict[str, Any] = {"model": name, "ppo": "trained" if ppo else
                              "not trained (run with --retrain)"}
    for i, w in enumerate((2.0, 10.0)):
        res, blow = runs[("network", w)]
        _heat(axs[i, 0], res.x, res.t, res.u,
              rf"u(x, t), adaptive + network, $\omega_0$ = {w:g}"
              + (f"\n(blew up at {blow:.2f} s)" if blow is not None else ""), xlabel="x",
              label="u")
        axs[i, 0].set_ylabel("t (s)")
        if ppo:
            pr = ppo[w]
            _heat(axs[i, 1], pr.result.x, pr.result.t, pr.result.u,
                  rf"u(x, t), PPO, $\omega_0$ = {w:g}"
                  + (f"\n(blew up at {pr.blowup_t:.2f} s)" if pr.blowup_t is not None else ""),
                  xlabel="x", label="u")
            axs[i, 1].set_ylabel("t (s)")
        else:  # the exact-kernel adaptive loop in PPO's place, said so
            er, eb = runs[("exact", w)]
            _heat(axs[i, 1], er.x, er.t, er.u,
                  rf"u(x, t), adaptive + exact kernels, $\omega_0$ = {w:g}"
                  + (f"\n(blew up at {eb:.2f} s)" if eb is not None else ""), xlabel="x",
                  label="u")
            axs[i, 1].set_ylabel("t (s)")
        ax = axs[i, 2]
        for (kind, ww), (r, _) in runs.items():
            if ww == w:
                ax.semilogy(r.t, r.norm() + 1e-300, "r-" if kind == "network" else "k:",
                            label="adaptive, network" if kind == "network" else
                            "adaptive, exact kernels")
        if ppo:
            ax.semilogy(ppo[w].result.t, ppo[w].result.norm() + 1e-300, "C0--", label="PPO")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(r"$\|(u, m)\|_{L^2}$")
        ax.set_title(rf"state norm, $\omega_0$ = {w:g}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        result[f"omega{w:g}"] = {
            "network_final_norm": float(res.norm()[-1]), "network_blowup": blow,
            "ood": ood[w][0], "calls": ood[w][1],
            "exact_final_norm": float(runs[("exact", w)][0].norm()[-1]),
            "ppo_final_norm": float(ppo[w].result.norm()[-1]) if ppo else None,
            "ppo_blowup": ppo[w].blowup_t if ppo else None}
    fig.suptitle(rf"NO-based adaptive control against RL, initial state u0 = sin($\omega_0 \pi$ "
                 f"x) (the paper's Fig. 7); model {name}")
    if not ppo:
        fig.text(0.5, 0.01, "PPO not trained in this run (hyperno reproduce --retrain trains "
                 "it; ERRATA 13: untuned PPO blew up at omega_0 = 2 and 10 in our runs, tuned "
                 "PPO was bounded for one seed of two); the "
                 "middle column is the exact-kernel adaptive loop", ha="center", fontsize=9,
                 style="italic")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    p = _save_fig(fig, ctx.path("fig7", "fig7_rl.png"))
    return Done([ctx.rel(p)], result)


def _ppo_runs(ctx: Context, *, T: float, N: int) -> dict[float, Any] | None:
    """The tuned PPO (``tuned_config``, VecNormalize statistics frozen at evaluation) trained
    at omega_0 = 2 (seed 0) for :data:`PPO_CPU_SECONDS` of training CPU time, rolled out at 2
    and 10 (the rollout of ``benchmarks/ppo_compare.py``); only with ``--retrain`` (needs
    ``hyperno[rl]``)."""
    if not ctx.options.retrain:
        return None
    try:
        from hyperno.envs import Hyperbolic2x2Options
        from hyperno.rl._ppo import rollout_ppo, train_seed
        from hyperno.rl._search import tuned_config
    except ImportError as exc:  # stable-baselines3 or gymnasium missing
        log.warning("PPO not trained: %s (pip install 'hyperno[rl]')", exc)
        return None
    out = ctx.out / ".cache" / "ppo"
    cfg = tuned_config(**PPO_BUDGET)
    train_seed(out, 0, cfg, resume=(out / "seed0" / "state.json").is_file(),
               max_cpu_seconds=PPO_CPU_SECONDS)
    opts = Hyperbolic2x2Options(N=cfg.N, T=T, scheme=cfg.scheme)
    return {w: rollout_ppo(out / "seed0" / "model.zip", opts, w, seed=0) for w in (2.0, 10.0)}


def make_fig8(ctx: Context) -> Done:
    """The ARZ open loop: rho(x, t), v(x, t)."""
    from hyperno._plots import _arz_note, _plt

    sc, _ = _arz_setup(ctx)
    d = np.load(ctx.out / "table2" / "arz_runs.npz")
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(13, 4.8))
    _heat(axs[0], d["x"], d["t"], 1000 * d["rho_open"], r"$\rho(x, t)$ (veh/km)",
          xlabel="x (m)", label="veh/km", centred=False)
    _heat(axs[1], d["x"], d["t"], d["v_open"], "v(x, t) (m/s)", xlabel="x (m)", label="m/s",
          centred=False)
    for ax in axs:
        ax.set_ylabel("t (s)")
    fig.suptitle("ARZ open loop, U = 0 (the paper's Fig. 8)")
    fig.text(0.5, 0.01, _arz_note(sc.arz), ha="center", fontsize=9, style="italic")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    p = _save_fig(fig, ctx.path("fig8", "fig8_arz_open_loop.png"))
    return Done([ctx.rel(p)], {})


def make_fig9(ctx: Context) -> Done:
    """ARZ rho and v: exact kernels, the network, and the relative error."""
    from hyperno._plots import _arz_note, _plt

    sc, _ = _arz_setup(ctx)
    d = np.load(ctx.out / "table2" / "arz_runs.npz")
    plt = _plt()
    fig, axs = plt.subplots(2, 3, figsize=(16, 8.6))
    for i, (q, scale, unit, star) in enumerate((("rho", 1000.0, "veh/km", sc.arz.rho_star),
                                                ("v", 1.0, "m/s", sc.arz.v_star))):
        sym = r"\rho" if q == "rho" else "v"
        a, b = scale * d[f"{q}_exact"], scale * d[f"{q}_network"]
        _heat(axs[i, 0], d["x"], d["t"], a, rf"${sym}(x, t)$ ({unit}), exact kernels",
              xlabel="x (m)", label=unit, centred=False)
        _heat(axs[i, 1], d["x"], d["t"], b, rf"${sym}_{{NO}}(x, t)$ ({unit}), network",
              xlabel="x (m)", label=unit, centred=False)
        _heat(axs[i, 2], d["x"], d["t"], (b - a) / (scale * star),
              rf"$({sym}_{{NO}} - {sym}) / {sym}^*$", xlabel="x (m)", label="relative error")
        for ax in axs[i]:
            ax.set_ylabel("t (s)")
    fig.suptitle(f"ARZ closed loop, exact against network kernels ({ARZ_MODEL}; the paper's "
                 "Fig. 9)")
    fig.text(0.5, 0.01, _arz_note(sc.arz), ha="center", fontsize=9, style="italic")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    p = _save_fig(fig, ctx.path("fig9", "fig9_arz_states.png"))
    return Done([ctx.rel(p)], {})


def make_fig10(ctx: Context) -> Done:
    r"""ARZ :math:`\hat c` (the estimated coefficient) of both loops against the truth."""
    from hyperno._plots import _plt

    sc, _ = _arz_setup(ctx)
    d = np.load(ctx.out / "table2" / "arz_runs.npz")
    L = sc.arz.length
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(16, 4.6))
    xu = d["x_unit"]
    ax = axs[0]
    ax.plot(L * xu, d["c3_true"], "b--", lw=2, label="true c(x)")
    ax.plot(L * xu, d["chat3_network"][-1], "r-", lw=1.5, label="estimate, network")
    ax.plot(L * xu, d["chat3_exact"][-1], "C7:", lw=1.5, label="estimate, exact kernels")
    ax.set_xlabel("x (m)")
    ax.set_ylabel(r"$\hat c(x)$ (on the unit interval)")
    ax.set_title(rf"$\hat c$ at t = {d['tloop_exact'][-1]:g} s", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    _heat(axs[1], L * xu, d["tloop_network"], d["chat3_network"],
          r"$\hat c(x, t)$, network", xlabel="x (m)", label=r"$\hat c$")
    axs[1].set_ylabel("t (s)")
    dx = float(xu[1] - xu[0])
    for key, style, lab in (("exact", "C7-", "exact kernels"), ("network", "r--", "network")):
        e = np.sqrt(dx) * np.linalg.norm(d[f"chat3_{key}"] - d["c3_true"][None, :], axis=1)
        axs[2].plot(d[f"tloop_{key}"], e, style, label=lab)
    axs[2].set_xlabel("t (s)")
    axs[2].set_ylabel(r"$\|\hat c(\cdot, t) - c\|_{L^2}$")
    axs[2].set_title("estimate error of both loops", fontsize=10)
    axs[2].ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axs[2].grid(True, alpha=0.3)
    axs[2].legend(fontsize=8)
    fig.suptitle("ARZ parameter estimate (the paper's Fig. 10)")
    fig.tight_layout()
    p = _save_fig(fig, ctx.path("fig10", "fig10_arz_estimate.png"))
    diff = float(np.max(np.abs(d["chat3_network"][-1] - d["chat3_exact"][-1])))
    return Done([ctx.rel(p)], {"final_estimate_difference": diff})


def make_certificate(ctx: Context) -> Done:
    """The certificate of the shipped paper-family gain model: the loop's stability margin at
    the paper's test point against the network's gain error there, and the verdict of
    :func:`hyperno.verify.certify_network` over the paper's box (a shorter budget with
    ``--quick``), with what each part proves."""
    from hyperno import paper_2x2_plant, solve_kernels
    from hyperno.learn import pretrained
    from hyperno.verify import certify_network, stability_margin

    net = pretrained(GAIN_MODEL, on_ood="count")
    plant = paper_2x2_plant()
    m = stability_margin(plant, net.N)
    Ku, Km = solve_kernels(plant, net.N).gains
    Ku_net, Km_net = net.gains(plant.sample(np.linspace(0.0, 1.0, net.N + 1)), plant.r)
    w = np.full(net.N + 1, 1.0 / net.N)  # the margin's norm: dx * sum of squares
    err = float(np.sqrt(np.sum(w * ((Ku_net - Ku) ** 2 + (Km_net - Km) ** 2))))
    quick = ctx.options.quick
    cert = certify_network(net, samples=16 if quick else 32, starts=2 if quick else 4,
                           max_evals=20 if quick else 40, budget=30.0 if quick else 120.0,
                           seed=ctx.options.seed)
    p = ctx.path("certificate", "certificate.md")
    _atomic_bytes(p, cert.report().encode())
    return Done([ctx.rel(p)], {
        "available": True, "model": GAIN_MODEL, "N": net.N,
        "delta_c_test_point": m.delta_c, "relative_c_test_point": m.relative_c,
        "gain_error_test_point": err, "margin_over_error_test_point": m.delta_c / err,
        "verdict": cert.verdict, "proved_fraction": cert.proved_fraction,
        "certified_fraction": cert.certified_fraction,
        "smallest_ratio": cert.smallest_ratio,
        "sampled_proved_fraction": cert.sampled["proved_fraction"],
        "adversarial_max_ratio": cert.adversarial["max_ratio"],
        "seconds": cert.seconds, "summary": cert.summary(), "statements": cert.statements()})


ITEMS: dict[str, Item] = {it.name: it for it in (
    Item("table1", "Table 1: kernel time per call against the grid", make_table1,
         models=(GAIN_MODEL,)),
    Item("table2", "Table 2: ARZ, exact against network-based adaptive control", make_table2,
         models=(ARZ_MODEL,)),
    Item("fig3", "Fig. 3: training and test loss", make_fig3,
         models=(GAIN_MODEL, ARZ_MODEL, LOOP_MODEL)),
    Item("fig4", "Fig. 4: kernels at the test point", make_fig4, models=(GAIN_MODEL,)),
    Item("loop2x2", "paper-2x2 loops, exact and network (for Figs. 5, 6)", make_loop2x2,
         models=(GAIN_MODEL, LOOP_MODEL)),
    Item("fig5", "Fig. 5: closed-loop u, m with the network", make_fig5, needs=("loop2x2",)),
    Item("fig6", "Fig. 6: estimates c-hat_1..4, r-hat", make_fig6, needs=("loop2x2",)),
    Item("fig7", "Fig. 7: RL comparison at omega_0 = 2, 10", make_fig7,
         models=(GAIN_MODEL, LOOP_MODEL)),
    Item("fig8", "Fig. 8: ARZ open loop", make_fig8, needs=("table2",)),
    Item("fig9", "Fig. 9: ARZ rho, v, exact against network", make_fig9, needs=("table2",)),
    Item("fig10", "Fig. 10: ARZ c-hat comparison", make_fig10, needs=("table2",)),
    Item("certificate", "the certificate: stability margin against the network's gain error",
         make_certificate, models=(GAIN_MODEL,)),
)}


# ---------------------------------------------------------------------------------------------
# the cache


def item_key(item: Item, options: Options, code: str, dep_keys: dict[str, str]) -> str:
    """The content hash of an item's inputs."""
    doc = {"item": item.name, "code": code, "options": dataclasses.asdict(options),
           "models": {m: _model_sha(m) for m in item.models},
           "needs": {n: dep_keys[n] for n in item.needs}}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _record_path(out: Path, name: str) -> Path:
    return out / ".cache" / f"{name}.json"


def read_record(out: Path, name: str, key: str) -> tuple[dict | None, str | None]:
    """``(record, None)`` if item ``name``'s cache entry matches ``key`` and its files are
    intact; ``(None, None)`` if there is none or it is of other inputs; ``(None, why)`` if it is
    damaged."""
    p = _record_path(out, name)
    if not p.exists():
        return None, None
    try:
        rec = json.loads(p.read_text())
        if not isinstance(rec, dict) or not {"key", "files", "result"} <= set(rec):
            raise ValueError("fields missing")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return None, f"{p} is unreadable ({type(exc).__name__})"
    if rec["key"] != key:
        return None, None
    for rel, digest in rec["files"].items():
        f = out / rel
        if not f.is_file():
            return None, f"{f} is missing"
        if _sha(f) != digest:
            return None, f"{f} was changed or damaged (checksum differs)"
    return rec, None


def write_record(out: Path, name: str, key: str, done: Done, seconds: float) -> dict:
    rec = {"key": key, "files": {f: _sha(out / f) for f in done.files}, "result": done.result,
           "seconds": seconds}
    p = _record_path(out, name)
    p.parent.mkdir(parents=True, exist_ok=True)
    _atomic_bytes(p, (json.dumps(rec, indent=1, default=_json_default) + "\n").encode())
    return json.loads(json.dumps(rec, default=_json_default))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


# ---------------------------------------------------------------------------------------------
# the run


def parse_only(only: str | None) -> list[str]:
    """The item names of ``--only a,b`` (all if None); a :class:`ParameterError` lists the
    names if one is unknown."""
    if only is None:
        return list(ITEMS)
    names = [s.strip() for s in only.split(",") if s.strip()]
    bad = [n for n in names if n not in ITEMS]
    if bad or not names:
        raise ParameterError(f"--only {only}: unknown item {bad[0] if bad else '(none)'!r}; the "
                             f"items are {', '.join(ITEMS)}.", name="only", value=only,
                             allowed=", ".join(ITEMS))
    return names


def check_out(out: str | os.PathLike) -> Path:
    """``out`` as a directory to write into (created); a :class:`ReproduceError` if it is a
    file or cannot be created."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ReproduceError(f"--out {p} is a file; give a directory.")
    try:
        (p / ".cache").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReproduceError(f"--out {p} cannot be created ({exc.strerror}).") from None
    return p


def _unavailable(name: str) -> str | None:
    """Why item ``name`` cannot run in this build (a shipped model it needs is absent)."""
    item = ITEMS[name]
    need = [m for m in item.models if m not in (LOOP_MODEL,) and not have_model(m)]
    for dep in item.needs:
        need += [m for m in ITEMS[dep].models if m not in (LOOP_MODEL,) and not have_model(m)]
    return f"shipped model {need[0]} is not in this build" if need else None


def reproduce(out: str | os.PathLike, *, only: list[str] | None = None, quick: bool = False,
              retrain: bool = False, progress: Callable[[str], None] | None = None) -> Path:
    """Make the paper's tables and figures in ``out``; return the report's path.

    Parameters
    ----------
    out : path
        Output directory (created); ``out/report.md`` and ``out/report.html`` are written last.
    only : list of str, optional
        Item names (:data:`ITEMS`) to make; the items they read are made too (or found in the
        cache). Default all.
    quick : bool
        Shipped models and short horizons.
    retrain : bool
        Also train PPO for Fig. 7.
    progress : callable, optional
        Called with one line per item (name, what happened, seconds).
    """
    say = progress or (lambda s: log.info("%s", s))
    root = check_out(out)
    options = Options(quick=quick, retrain=retrain)
    wanted = list(ITEMS) if only is None else list(only)
    order: list[str] = []
    for n in wanted:
        for dep in ITEMS[n].needs:
            if dep not in order:
                order.append(dep)
        if n not in order:
            order.append(n)
    order = [n for n in ITEMS if n in order]
    code = source_hash()
    keys: dict[str, str] = {}
    results: dict[str, dict[str, Any]] = {}
    status: dict[str, str] = {}
    for k, name in enumerate(order, 1):
        item = ITEMS[name]
        keys[name] = item_key(item, options, code, keys)
        head = f"[{k}/{len(order)}] {name}"
        why = _unavailable(name)
        if why is not None or any(status.get(d, "").startswith("not") for d in item.needs):
            status[name] = f"not available in this build ({why or 'an item it reads is not'})"
            say(f"{head}: {status[name]}")
            continue
        rec, damaged = read_record(root, name, keys[name])
        if damaged:
            say(f"{head}: cache entry damaged: {damaged}; making it again")
        if rec is not None:
            results[name] = rec["result"]
            status[name] = "cached"
            say(f"{head}: cached ({rec.get('seconds', 0.0):.1f} s when made)")
            continue
        t0 = time.perf_counter()
        done = item.make(Context(out=root, options=options, results=results))
        dt = time.perf_counter() - t0
        results[name] = write_record(root, name, keys[name], done, dt)["result"]
        status[name] = "made"
        say(f"{head}: done in {dt:.1f} s")
    # the report covers every item: those outside --only from their cache, if it is current
    for name in ITEMS:
        if name in keys:
            continue
        keys[name] = item_key(ITEMS[name], options, code, keys)
        rec, _ = read_record(root, name, keys[name])
        if rec is not None:
            results[name] = rec["result"]
            status[name] = "cached (from an earlier run)"
        else:
            status[name] = "not made (outside --only, and not in the cache for these inputs)"
    report = write_report(root, list(ITEMS), results, status, options)
    say(f"report: {report}")
    return report


# ---------------------------------------------------------------------------------------------
# the report


def environment() -> dict[str, str]:
    """Machine, load and versions for the report."""
    import casadi
    import torch

    import hyperno

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = "/".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        load = "unknown"
    return {"machine": f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} "
                       f"{platform.release()}",
            "load average (1/5/15 min)": load,
            "versions": f"hyperno {hyperno.__version__}, Python {sys.version.split()[0]}, "
                        f"numpy {np.__version__}, torch {torch.__version__}, "
                        f"casadi {casadi.__version__}",
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


DIFFERENCES = {
    "table1": "The seed's rows are mislabelled (dx = 0.01 listed as cheaper than 0.05, ERRATA 8), "
              "so ours are not tuned to them. Our exact baseline is compiled C (CasADi), not "
              "an interpreted solver: against it the network gains little at small N; the "
              "seed's speed-ups are of the order of ours against our plain-numpy solver. Our "
              "error is a relative L2 error of the gains K(1, .), the seed's an average "
              "absolute error.",
    "table2": "The seed's MSE % (0.021 % / 0.011 %) is above what the open loop (U = 0) scores "
              "against the exact loop under the obvious definition (ERRATA 13), so its "
              "normalization is not the obvious one; we give both ours and the stricter one "
              "relative to the deviation from equilibrium. The seed's 35x speed-up matches a "
              "plain-numpy exact solver; against the compiled one the network is about 2x "
              "faster per call. The ARZ open loop is stable here (ERRATA 10): the controller "
              "buys convergence speed.",
    "fig3": "Our models are the gain-only preset (K(1, xi), what the control law needs), "
            "trained by relative L2; the curves are the models' own histories.",
    "fig4": "The shipped 2x2 model predicts the gains K(1, xi) only, so the network row shows "
            "the gains and their error, not the full triangle (the `paper` preset learns the "
            "triangle; docs/datasets.md). Kernels solve the corrected equations (ERRATA 1).",
    "fig5": "ERRATA 12: a model trained on direct draws of the family is out of distribution at "
            "every step of the adaptive loop; the loop-trained model is used when shipped.",
    "fig6": "The identifier uses the corrected boundary condition (ERRATA 2).",
    "fig7": "Untuned stable-baselines3 PPO blew up at omega_0 = 2 and 10; tuned (VecNormalize, "
            "the best of a search over 8 configurations, 0.6-0.7 M steps) one seed of two "
            "blew up and one held the norm near 0.07 at both frequencies without converging, "
            "so 'works at 2, fails at 10' is not reproduced (ERRATA 13; benchmarks/RESULTS.md, "
            "benchmarks/ppo_compare.py).",
    "fig8": "r0 uses V'(rho*) (ERRATA 3) and v* = 10 m/s from the fundamental diagram (ERRATA 4); "
            "the open loop decays (ERRATA 10).",
    "fig9": "As Table 2.",
    "fig10": "ERRATA 5: the ARZ kernel equations use c-hat(xi, t).",
    "certificate": "Theorem 3's epsilon_0 is 10^-3790 for the paper's example (ERRATA 11); a "
                   "usable certificate comes from the loop's robustness margin.",
}


def write_report(out: Path, order: list[str], results: dict, status: dict,
                 options: Options) -> Path:
    """``out/report.md`` (and ``report.html``, figures inline) from the items' records."""
    env = environment()
    lines = ["# hyperno reproduce: the paper's tables and figures", ""]
    lines += [f"- {k}: {v}" for k, v in env.items()]
    lines += [f"- options: quick = {options.quick}, retrain = {options.retrain}; seeds: "
              f"{options.seed} (models, runs), {options.seed + 1} (fresh test draws)",
              "- shipped models: " + ", ".join(
                  f"{n} ({'present' if have_model(n) else 'not available in this build'})"
                  for n in (GAIN_MODEL, ARZ_MODEL, LOOP_MODEL)),
              "- the ERRATA items named below: `docs/errata.md` of the repository (each printing "
              "error of the paper, its correction and the check that catches it)", ""]
    lines.append("Items (made now, or found in the cache under the same inputs):")
    lines.append("")
    for name in order:
        item = ITEMS[name]
        lines += [f"## {item.title} (`{name}`)", "", f"Status: {status.get(name, '-')}.", ""]
        res = results.get(name)
        if res is not None:
            lines += _item_body(out, name, res)
        diff = DIFFERENCES.get(name)
        if diff:
            lines += ["", f"Where we differ from the paper, and why: {diff}", ""]
    text = "\n".join(lines) + "\n"
    p = out / "report.md"
    _atomic_bytes(p, text.encode())
    _atomic_bytes(out / "report.html", _html(text).encode())
    return p


def _item_body(out: Path, name: str, res: dict) -> list[str]:
    lines: list[str] = []
    if "markdown" in res:
        lines += [res["markdown"], ""]
    if name == "certificate":
        if not res.get("available"):
            lines.append("The certificate: not available in this build.")
        else:
            lines += [f"At the paper's test point (N = {res['N']}) the loop's stability margin "
                      f"is delta_c = {res['delta_c_test_point']:.3g} "
                      f"({100 * res['relative_c_test_point']:.2f} % of the gain's norm) and the "
                      f"network's gain error {res['gain_error_test_point']:.3g}: "
                      f"{res['margin_over_error_test_point']:.0f}x inside it.", "",
                      f"Over the paper's box: {res['summary']}", "", "What is proved:", ""]
            lines += [f"- {st}" for st in res["statements"]]
            lines += ["", "The full report: [certificate/certificate.md]"
                      "(certificate/certificate.md)."]
    for f in sorted((out / name).glob("*.png")) if (out / name).is_dir() else []:
        lines.append(f"![{name}]({f.relative_to(out).as_posix()})")
    facts = {k: v for k, v in res.items() if k not in ("markdown", "rows")}
    if facts and name != "certificate":
        lines += ["", "Measured: " + "; ".join(f"{k} = {_fmt(v)}" for k, v in facts.items()),
                  ""]
    return lines


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _html(md: str) -> str:
    """A minimal HTML page of the report: headings, paragraphs, tables and inline images."""
    import html
    import re

    out = ["<!doctype html><meta charset='utf-8'><title>hyperno reproduce</title>",
           "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
           "table{border-collapse:collapse}td,th{border:1px solid #999;padding:2px 6px}"
           "img{max-width:100%}</style>"]
    table: list[str] = []

    def flush() -> None:
        if table:
            rows = [r for r in table if not re.fullmatch(r"\|[-|]+\|", r)]
            out.append("<table>" + "".join(
                "<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>"
                                 for c in r.strip("|").split("|")) + "</tr>" for r in rows)
                + "</table>")
            table.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        m = re.fullmatch(r"!\[(.*)\]\((.*)\)", line)
        if m:
            out.append(f"<p><img src='{html.escape(m.group(2))}' alt='{html.escape(m.group(1))}'>"
                       "</p>")
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    flush()
    return "\n".join(out) + "\n"
