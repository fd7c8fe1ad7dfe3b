"""The paper's Table 2 (ARZ traffic): exact-kernel against network-based adaptive control.

On ``paper-arz`` (L = 600 m, tau = 60 s, T = 300 s, MUSCL at dt = 0.1 s, 100 cells, the paper's
sinusoidal initial state) it runs, on the same plant, initial state and scheme:

- the exact-kernel adaptive controller with the compiled kernel solver (the reference row),
- the same with the plain-numpy kernel solver (an uncompiled exact solver, for scale),
- the network-based adaptive controller (a trained ``gain`` model; torch, batch 1, one thread),
- the same network on its numpy backend (the same float32 weights),
- the open loop (U = 0), the yardstick of the MSE column,

and prints the total time of the controller's kernel/gain calls over the run (the column
comparable to the paper's: it is the only part in which the two controllers differ) and of the
whole loop (plant, identifier, update laws, kernels), the MSE % of rho and v against the reference
loop (:func:`hyperno.discretize.loop_mse_percent`:
100 sum (q - q_ref)^2 / sum q_ref^2 over all
cells and steps, and the stricter variant relative to the reference loop's deviation from
equilibrium), the network's out-of-distribution count and its relative gain error against the
exact gains at its own estimates along the run (:func:`hyperno.discretize.gain_errors_along`).

    python benchmarks/table2.py --train                   # build the ARZ dataset (10 runs of
                                                          # tau ~ U[50, 70] s, 30,010 pairs),
                                                          # train, then the table
    python benchmarks/table2.py --model out/table2/arz_gain.pt   # the table for a checkpoint
    python benchmarks/table2.py --smoke                   # seconds: N = 20, T = 20 s, tiny model
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hyperno import SCENARIOS, AdaptiveBackstepping, ExactKernels, OpenLoop, simulate_arz
from hyperno.cli import main as hyperno_cli
from hyperno.discretize import gain_errors_along, loop_mse_percent
from hyperno.learn import (
    ArzSet,
    DatasetSpec,
    NetworkKernels,
    TrainOptions,
    generate_dataset,
    load_checkpoint,
    load_dataset,
    make_config,
    train,
)

SEED_TABLE = {"exact": (1.51, 0.0, 0.0), "network": (0.043, 0.021, 0.011)}
"""The seed's Table 2: average computation time (s), MSE % of rho and of v."""


def build_and_train(args: argparse.Namespace) -> tuple[Path, dict]:
    """The ARZ dataset the paper's way (resumed or reused if ``args.data`` holds it) and a
    ``gain`` model trained on it, split by trajectory; returns the checkpoint and facts."""
    spec = DatasetSpec(generator=ArzSet(T=args.data_T), n=args.draws, N=args.N, seed=args.seed)
    t0 = time.perf_counter()
    out = generate_dataset(args.data, spec, workers=1, progress=not args.smoke)
    t_data = time.perf_counter() - t0
    data = load_dataset(out)
    cfg = make_config("gain", N=args.N, **({"width": 16, "depth": 2, "n_basis": 8}
                                           if args.smoke else {}))
    opts = TrainOptions(epochs=args.epochs, lr=args.lr, seed=args.seed)
    t0 = time.perf_counter()
    tr = train(config=cfg, data=data, options=opts, out=args.ckpt, progress=not args.smoke,
               plot=None if args.smoke else Path(args.ckpt).with_suffix(".loss.png"))
    t_train = time.perf_counter() - t0
    e = tr.test_errors()
    facts = {"samples": len(data.r), "groups": int(np.unique(data.group).size),
             "hash": data.meta["content_hash"], "dataset_s": t_data, "train_s": t_train,
             "train/test": f"{len(tr.train_data)} / {len(tr.test_data)}",
             "held-out median": float(np.median(e)), "held-out max": float(e.max())}
    print(f"dataset {out}: {facts['samples']} pairs from {facts['groups']} runs, content hash "
          f"{facts['hash'][:16]}..., {t_data:.1f} s; trained {cfg.preset} (width {cfg.width}, "
          f"depth {cfg.depth}) for {opts.epochs} epochs in {t_train:.1f} s on "
          f"{facts['train/test']} pairs (split by run); held-out relative gain error median "
          f"{facts['held-out median']:.2e}, max {facts['held-out max']:.2e}", flush=True)
    return Path(args.ckpt), facts


def run(sc, controller, args: argparse.Namespace, T: float | None = None):
    """One closed loop of the benchmark's set-up (horizon ``T``, default ``args.T``); the run
    and its timings (s): the driver's (wall clock), ``wall`` and ``cpu`` (process time) of the
    whole call."""
    tm: dict = {}
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate_arz(sc.arz, controller, T=args.T if T is None else T, dt=sc.dt, N=args.N,
                       rho0=sc.rho0, v0=sc.v0, fv_scheme=sc.fv_scheme, timings=tm)
    tm["wall"], tm["cpu"] = time.perf_counter() - t0, time.process_time() - c0
    return res, tm


def replay_seconds(providers: dict, runs: dict, passes: dict) -> dict[str, float]:
    """For each named provider, the CPU time (``time.process_time``) of ``provider.gains`` on
    the estimates recorded along its own run (the calls its controller made), the minimum over
    ``passes[name]`` passes, the providers interleaved pass by pass: on a loaded machine this
    is the least disturbed figure, the in-loop total (wall clock) the one the run paid."""
    pairs = {name: [(c, float(r)) for c, r in zip(runs[name].loop.c_hat, runs[name].loop.r_hat,
                                                  strict=True)] for name in providers}
    best = dict.fromkeys(providers, np.inf)
    for k in range(max(passes.values())):
        for name, prov in providers.items():
            if k >= passes[name]:
                continue
            t0 = time.process_time()
            for c, r in pairs[name]:
                prov.gains(c, r)
            best[name] = min(best[name], time.process_time() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--model", help="a trained ARZ gain checkpoint (its grid must be --N)")
    how.add_argument("--train", action="store_true", help="build the dataset and train first")
    ap.add_argument("--smoke", action="store_true",
                    help="seconds: N = 20, T = 20 s, 2 runs of 20 s, a tiny model")
    ap.add_argument("--data", default="out/table2/arz_data", help="dataset directory (--train)")
    ap.add_argument("--ckpt", default="out/table2/arz_gain.pt", help="checkpoint to write")
    ap.add_argument("--draws", type=int, default=10, help="ARZ runs in the dataset")
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--N", type=int, default=100, help="cells (the scenario's 100)")
    ap.add_argument("--T", type=float, default=300.0, help="horizon (s)")
    ap.add_argument("--tau", type=float, default=60.0, help="the true relaxation time (s)")
    ap.add_argument("--no-numpy-solver", action="store_true",
                    help="leave out the plain-numpy exact solver's row (the slow one)")
    ap.add_argument("--figures", help="directory for the rho, v, c-hat comparison figures")
    args = ap.parse_args()
    torch.set_num_threads(1)
    args.data_T = 300.0
    tmp = None
    if args.smoke:
        tmp = tempfile.TemporaryDirectory()
        args.N, args.T, args.data_T, args.draws, args.epochs = 20, 20.0, 20.0, 2, 3
        args.data, args.ckpt, args.model, args.train = (f"{tmp.name}/data", f"{tmp.name}/m.pt",
                                                        None, True)
    if args.model is None and not args.train:
        ap.error("pass --model CKPT (a trained ARZ gain model) or --train (build the dataset "
                 "and train one), or --smoke")
    facts = {}
    ckpt = Path(args.model) if args.model else None
    if args.train:
        ckpt, facts = build_and_train(args)
    base = SCENARIOS["paper-arz"]()
    sc = dataclasses.replace(base, arz=dataclasses.replace(base.arz, tau=args.tau), T=args.T,
                             N=args.N)
    plant = sc.arz.to_plant2x2()
    # checks the grid and the speeds
    model = NetworkKernels.from_checkpoint(ckpt, N=args.N).model
    grid = load_checkpoint(ckpt).grid
    if not np.allclose([grid["lam"], grid["mu"]], [plant.lam, plant.mu], rtol=1e-9, atol=0):
        raise SystemExit(f"{ckpt} was trained for lam, mu = {grid['lam']}, {grid['mu']}; "
                         f"paper-arz has {plant.lam}, {plant.mu}")
    exact = ExactKernels.for_grid(plant.lam, plant.mu, args.N, backend="compiled")
    exact_np = ExactKernels.for_grid(plant.lam, plant.mu, args.N, backend="numpy")

    def network(backend: str) -> NetworkKernels:
        return NetworkKernels(model, on_ood="count", backend=backend, name=str(ckpt))

    def controller(prov):
        return (OpenLoop() if prov is None else
                AdaptiveBackstepping(provider=prov, options=sc.adaptation))

    # warm-up: the first loop of a process pays ~2x (first calls), whatever its provider
    for prov in (exact, exact_np, network("torch"), network("numpy"), None):
        run(sc, controller(prov), args, T=20 * sc.dt)
    net, net_np = network("torch"), network("numpy")  # counting from zero
    rows = [("exact kernels, compiled solver", exact), ("exact kernels, numpy solver", exact_np),
            ("network (torch, batch 1)", net), ("network (numpy backend)", net_np),
            ("open loop (U = 0)", None)]
    if args.no_numpy_solver:
        del rows[1]
    runs = {}
    for name, prov in rows:
        runs[name] = run(sc, controller(prov), args)
        print(f"ran {name}: {runs[name][1]['wall']:.2f} s", flush=True)
    ref = runs[rows[0][0]][0]
    n_calls = ref.t.size
    net_run = runs["network (torch, batch 1)"][0]
    err = gain_errors_along(net_run.loop, net, exact)
    ood = (net.ood_count, net.calls, net_np.ood_count)
    provs = {name: prov for name, prov in rows if prov is not None}
    replay = replay_seconds(provs, {name: runs[name][0] for name in provs},
                            {name: 1 if args.smoke or prov is exact_np else 5
                             for name, prov in provs.items()})
    print(f"\npaper-arz, tau = {args.tau:g} s, T = {args.T:g} s, dt = {sc.dt:g} s, "
          f"N = {args.N} cells, {sc.fv_scheme}; {n_calls} kernel/gain calls per adaptive run; "
          f"checkpoint {ckpt}\n")
    print("| controller | kernel/gain calls in the loop, wall, total (s) | the same calls "
          "replayed, CPU time, min of 5 passes (numpy solver: 1) (s) | per call, replayed "
          "(us) | whole loop, wall / CPU (s) | MSE % rho | MSE % v | MSE % of the deviation, "
          "rho / v | seed: time (s), MSE % rho, v |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, _ in rows:
        res, tm = runs[name]
        m = loop_mse_percent(res, ref, sc.arz)
        seed = (SEED_TABLE["exact"] if name.startswith("exact kernels, compiled") else
                SEED_TABLE["network"] if name.startswith("network (torch") else None)
        k = tm.get("kernel", 0.0)
        rp = replay.get(name)
        print(f"| {name} | {k:.3f} | "
              + (f"{rp:.3f} | {rp / n_calls * 1e6:.1f}" if rp is not None else "- | -")
              + f" | {tm['total']:.2f} / {tm['cpu']:.2f} | {m['rho']:.2e} | {m['v']:.2e} | "
              f"{m['rho_dev']:.2e} / {m['v_dev']:.2e} | "
              + (f"{seed[0]:g}, {seed[1]:g}, {seed[2]:g}" if seed else "-") + " |")
    k_ex, k_net = (runs[n][1]["kernel"] for n in ("exact kernels, compiled solver",
                                                  "network (torch, batch 1)"))
    print(f"\nnetwork: {ood[0]} of {ood[1]} gain calls out of distribution (numpy "
          f"backend: {ood[2]}); relative gain error against the exact gains at its "
          f"estimates along the run: median {np.median(err['rel']):.2e}, max "
          f"{err['rel'].max():.2e}; final deviation from equilibrium: exact "
          f"{ref.deviation(sc.arz)[-1]:.3e}, network {net_run.deviation(sc.arz)[-1]:.3e}, open "
          f"loop {runs['open loop (U = 0)'][0].deviation(sc.arz)[-1]:.3e}")
    r_ex, r_net, r_np = (replay[n] for n in ("exact kernels, compiled solver",
                                             "network (torch, batch 1)",
                                             "network (numpy backend)"))
    print(f"kernel/gain time, exact compiled / network torch: {k_ex / k_net:.2f}x in the loop, "
          f"{r_ex / r_net:.2f}x replayed; exact compiled / network numpy: {r_ex / r_np:.2f}x "
          f"replayed (the seed: {SEED_TABLE['exact'][0] / SEED_TABLE['network'][0]:.0f}x)")
    for key, val in facts.items():
        print(f"{key}: {val}")
    if args.figures:  # the same loops through the command line's comparison figures
        hyperno_cli(["simulate", "--scenario", "paper-arz", "--controller", "adaptive-no",
                     "--model", str(ckpt), "--T", f"{args.T:g}", "--N", str(args.N),
                     "--plot", args.figures])
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
