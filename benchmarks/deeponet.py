"""DeepONet kernel operators: held-out gain error, training time, one gain evaluation in the loop.

Trains the ``gain`` preset (MLP branch, POD trunk) and the ``paper`` preset on independent draws of
the paper family at N = 20 (sigma1 ~ U(3.5, 4.5), sigma2 ~ U(0.8, 1), sigma3 ~ U(20, 21),
sigma4 ~ U(10, 11), r ~ U(2, 5)), split by draw, and reports the relative L2 gain error
||K_hat(1, .) - K(1, .)|| / ||K(1, .)|| (both kernels, Euclidean norm of the grid values) on the
held-out draws: median and max. Then times one gain evaluation as the loop calls it
(``NetworkKernels.gains``, batch 1, CPU, torch and numpy backends) at N = 20 and N = 100 beside
the compiled exact gains (``KernelSolver.gain``) in the same run.

    python benchmarks/deeponet.py            # the full run (about 10 min on the quiet 2-core VM)
    python benchmarks/deeponet.py --smoke    # seconds: tiny data, 2 epochs, few repetitions
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from hyperno import KernelSolver, paper_2x2_plant
from hyperno.learn import (
    NetworkKernels,
    TrainOptions,
    build_model,
    fit_statistics,
    gain_errors,
    make_config,
    sample_paper_family,
    train,
)


def per_call_us(f, reps: int, blocks: int = 7) -> float:
    """Median over ``blocks`` of the mean time of ``reps`` calls (microseconds)."""
    f()
    out = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(reps):
            f()
        out.append((time.perf_counter() - t0) / reps * 1e6)
    return float(np.median(out))


def accuracy(args: argparse.Namespace) -> tuple[list[str], dict]:
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    data = sample_paper_family(args.draws, 20, rng=rng, full=True)
    t_data = time.perf_counter() - t0
    rows, models = [], {}
    runs = [("gain", dict(width=args.width, depth=3, activation="silu", n_basis=args.n_basis),
             TrainOptions(epochs=args.gain_epochs, batch_size=256, lr=2e-3, lr_final=1e-6,
                          seed=args.seed)),
            ("paper", {}, TrainOptions(epochs=args.paper_epochs, batch_size=128, lr=1e-3,
                                       lr_final=1e-6, seed=args.seed))]
    if args.skip_paper:
        runs = runs[:1]
    if args.skip_gain:
        runs = runs[1:]
    for preset, kw, opts in runs:
        cfg = make_config(preset, N=20, **kw)
        out = Path(args.out) / f"{preset}_N20_w{args.width}_p{args.n_basis}.pt"
        t0 = time.perf_counter()
        tr = train(config=cfg, data=data, options=opts, out=out, progress=not args.smoke,
                   plot=out.with_suffix(".loss.png"))
        t_train = time.perf_counter() - t0
        e = gain_errors(tr.model, tr.test_data)
        tri = float(np.median(tr.test_errors())) if preset == "paper" else float("nan")
        models[preset] = tr.model
        n_par = sum(p.numel() for p in tr.model.parameters())
        rows.append(f"| {preset} | {n_par} | {len(tr.train_data)} / {len(tr.test_data)} | "
                    f"{opts.epochs} ({tr.total_steps} steps) | {t_train:.0f} s | "
                    f"{np.median(e):.2e} | {e.max():.2e} | "
                    + (f"{tri:.2e} |" if preset == "paper" else "- |"))
        print(rows[-1], flush=True)
    print(f"(dataset: {args.draws} draws with full triangles in {t_data:.1f} s)")
    return rows, models


def timing(args: argparse.Namespace, models: dict) -> list[str]:
    rows = []
    reps = 50 if args.smoke else 2000
    for N, width in [(20, w) for w in args.time_widths] + [(100, w) for w in args.time_widths]:
        solver = KernelSolver(1.0, 1.0, N)
        x = solver.x
        c = paper_2x2_plant().sample(x)
        t_exact = per_call_us(lambda s=solver, c=c: s.gain(c, 4.0), reps)
        if N == 20 and "gain" in models and width == args.width:
            model, note = models["gain"], "trained"
        else:  # same architecture; the time does not depend on the weights
            data = sample_paper_family(64, N, rng=np.random.default_rng(0))
            cfg = make_config("gain", N=N, width=width, depth=3, activation="silu",
                              n_basis=min(args.n_basis, N + 1))
            model, note = build_model(cfg, fit_statistics(cfg, data)), "untrained, same shape"
        res = {}
        for backend in ("torch", "numpy"):
            p = NetworkKernels(model, backend=backend, on_ood="count")
            res[backend] = per_call_us(lambda p=p, c=c: p.gains(c, 4.0), reps)
        rows.append(f"| {N} | {width} | {t_exact:.1f} | {res['torch']:.1f} | "
                    f"{res['numpy']:.1f} | {note} |")
        print(rows[-1], flush=True)
    # the paper preset in the loop: conv branch on the 2-D grid, then the cached last-row readout
    data = sample_paper_family(64, 20, rng=np.random.default_rng(0), full=True)
    cfg = make_config("paper", N=20)
    model = models.get("paper") or build_model(cfg, fit_statistics(cfg, data))
    p = NetworkKernels(model, on_ood="count")
    c = data.c[0]
    t_paper = per_call_us(lambda: p.gains(c, 4.0), max(10, reps // 10))
    print(f"paper preset at N = 20, torch, batch 1: {t_paper:.1f} us per gain evaluation")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny run, seconds")
    ap.add_argument("--draws", type=int, default=10000)
    ap.add_argument("--gain-epochs", type=int, default=1000)
    ap.add_argument("--paper-epochs", type=int, default=100)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--n-basis", type=int, default=21, help="POD modes per kernel (<= 21)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="/tmp/hyperno-deeponet-bench")
    ap.add_argument("--skip-training", action="store_true", help="timing only")
    ap.add_argument("--skip-paper", action="store_true", help="train the gain preset only")
    ap.add_argument("--skip-gain", action="store_true", help="train the paper preset only")
    ap.add_argument("--time-widths", type=int, nargs="+", default=[256, 128, 64],
                    help="gain-model widths to time (depth 3)")
    args = ap.parse_args()
    if args.smoke:
        args.draws, args.gain_epochs, args.paper_epochs, args.width = 200, 2, 1, 64
        args.n_basis = min(args.n_basis, 16)
        args.time_widths = [64]
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    models: dict = {}
    if not args.skip_training:
        print("| preset | parameters | train / test draws | epochs | training time | "
              "gain error median | gain error max | triangle error median |")
        print("|---|---|---|---|---|---|---|---|")
        _, models = accuracy(args)
    print("| N | width | exact compiled gains (us) | network, torch (us) | "
          "network, numpy (us) | model |")
    print("|---|---|---|---|---|---|")
    timing(args, models)


if __name__ == "__main__":
    main()
