"""Accuracy targets of issue 10 on the paper's family: one command per run.

Error: per held-out sample, ||K_hat(1, .) - K(1, .)||_2 / ||K(1, .)||_2 over both kernels
together (plain Euclidean norm of the 2 x (N+1) grid values); reported as median and max, with
the training time, the epochs and the load average of the machine.

    python benchmarks/accuracy.py gain     # gain-only model on independent draws (item 1)
    python benchmarks/accuracy.py seta     # trained on adaptive-loop trajectories (item 2)
    python benchmarks/accuracy.py paper    # the seed's full-triangle network (item 3)
    python benchmarks/accuracy.py ablation # short runs of the gain model, one change at a time
    python benchmarks/accuracy.py gain --smoke   # seconds (every command takes --smoke)

``gain``: trains on ``--draws`` independent draws of the paper family drawn from the box widened
by ``--margin`` (a fraction of each range on both sides), and tests on ``--test-draws`` fresh
uniform draws of the box itself (another seed). ``seta``: generates the paper's set (a) with
:func:`hyperno.learn.generate_dataset` (``PaperSet``: one exact adaptive loop per trajectory,
T = 10 s, 1001 snapshots each), trains on ``--train-traj`` trajectories and tests on
``--test-traj`` others (held out by trajectory), then feeds the model set-(b) inputs
(``TheoremSet``, |c_i| <= 3, |r| <= 6) and counts what ``NetworkKernels`` flags as out of
distribution. ``paper``: the ``paper`` preset on ``--draws`` draws with full triangles, split
80/20 by draw.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hyperno.learn import (
    DatasetSpec,
    NetworkKernels,
    PaperSet,
    TheoremSet,
    Trainer,
    TrainOptions,
    gain_errors,
    generate_dataset,
    load_dataset,
    make_config,
    sample_paper_family,
)

log = logging.getLogger("accuracy")


def progress(args: argparse.Namespace) -> bool:
    """A progress bar on a terminal, none in a log file or a smoke run."""
    return not args.smoke and sys.stderr.isatty()


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def gain_config(args: argparse.Namespace):
    return make_config("gain", N=args.N, width=args.width, depth=args.depth,
                       activation="silu", n_basis=min(args.n_basis, args.N + 1))


def gain_options(args: argparse.Namespace, **kw) -> TrainOptions:
    base = dict(epochs=args.epochs, batch_size=256, lr=2e-3, lr_final=args.lr_final,
                seed=args.seed, loss=args.loss, loss_power=args.power, test_fraction=0.05)
    base.update(kw)
    return TrainOptions(**base)


def fit(cfg, data, opts, out: Path | None, progress: bool) -> tuple[Trainer, float, str]:
    l0 = load()
    t0 = time.perf_counter()
    tr = Trainer(config=cfg, data=data, options=opts, progress=progress)
    chunk = tr.steps_per_epoch * max(1, opts.epochs // 10)
    while tr.step < tr.total_steps:  # the same schedule as one fit(); a line every tenth
        h = tr.fit(steps=chunk, checkpoint=out)
        print(f"  epoch {h['epoch'][-1]}: train {h['train'][-1]:.2e}, test {h['test'][-1]:.2e}, "
              f"{h['seconds'][-1]:.0f} s, load {load()}", flush=True)
    if out is not None:
        tr.plot_losses(out.with_suffix(".loss.png"))
    return tr, time.perf_counter() - t0, f"{l0} -> {load()}"


def row(name: str, e: np.ndarray, tr: Trainer, secs: float, ld: str, n_train: int) -> str:
    return (f"| {name} | {n_train} | {tr.options.epochs} ({tr.total_steps} steps) | "
            f"{secs:.0f} s | {np.median(e):.2e} | {np.quantile(e, 0.99):.2e} | {e.max():.2e} | "
            f"{ld} |")


HEADER = ("| run | train samples | epochs (steps) | time | median | 99th pct | max | load |\n"
          "|---|---|---|---|---|---|---|---|")


def cmd_gain(args: argparse.Namespace) -> None:
    test = sample_paper_family(args.test_draws, args.N, rng=np.random.default_rng(args.seed + 1))
    data = sample_paper_family(args.draws, args.N, rng=np.random.default_rng(args.seed),
                               margin=args.margin)
    tr, secs, ld = fit(gain_config(args), data, gain_options(args),
                       Path(args.out) / "gain.pt", progress(args))
    e = gain_errors(tr.model, test)
    print(HEADER)
    print(row(f"gain w{args.width} margin {args.margin} {args.loss}"
              + (f" p={args.power:g}" if args.loss == "relative_lp" else ""),
              e, tr, secs, ld, len(tr.train_data)), flush=True)
    worst = np.argsort(e)[-5:][::-1]
    lo = np.array([3.5, 0.8, 20.0, 10.0, 2.0])
    hi = np.array([4.5, 1.0, 21.0, 11.0, 5.0])
    params = np.array(test.meta.get("draws", []))
    if params.size:
        print("worst draws (position in the box, 0..1 per coordinate):")
        for k in worst:
            print(f"  e = {e[k]:.2e} at {np.round((params[k] - lo) / (hi - lo), 2)}")


def cmd_ablation(args: argparse.Namespace) -> None:
    """Short runs, one change at a time against the baseline (same steps each)."""
    test = sample_paper_family(args.test_draws, args.N, rng=np.random.default_rng(args.seed + 1))
    variants = [("baseline (margin 0, relative_l2)", 0.0, "relative_l2", args.draws),
                ("margin 0.1", 0.1, "relative_l2", args.draws),
                ("relative_lp p=4", 0.0, "relative_lp", args.draws),
                ("margin 0.1 + relative_lp p=4", 0.1, "relative_lp", args.draws)]
    print(HEADER)
    for name, margin, loss, n in variants:
        data = sample_paper_family(n, args.N, rng=np.random.default_rng(args.seed), margin=margin)
        tr, secs, ld = fit(gain_config(args), data, gain_options(args, loss=loss, loss_power=4.0),
                           None, progress(args))
        print(row(name, gain_errors(tr.model, test), tr, secs, ld, len(tr.train_data)),
              flush=True)


def _dataset(path: Path, spec: DatasetSpec):
    generate_dataset(path, spec, workers=1, progress=False)
    return load_dataset(path)


def cmd_seta(args: argparse.Namespace) -> None:
    root = Path(args.out)
    n_traj = args.train_traj + args.test_traj
    gen = PaperSet(T=args.T) if args.T else PaperSet()
    t0 = time.perf_counter()
    data = _dataset(root / f"seta-{n_traj}-T{gen.T:g}-s{args.seed}",
                    DatasetSpec(generator=gen, n=n_traj, N=args.N, seed=args.seed))
    print(f"set (a): {n_traj} trajectories, {len(data)} snapshots in "
          f"{time.perf_counter() - t0:.0f} s (load {load()})")
    opts = gain_options(args, test_fraction=args.test_traj / n_traj)
    tr, secs, ld = fit(gain_config(args), data, opts, root / "seta.pt", progress(args))
    held = [int(g) for g in np.unique(tr.test_data.group)]
    e = gain_errors(tr.model, tr.test_data, floor=tr.floor)
    print(HEADER)
    print(row(f"set (a), held-out trajectories {held}", e, tr, secs, ld, len(tr.train_data)))
    print(f"(relative errors divide by max(||K||, {tr.floor:.2e}) = norm_floor x median ||K||: "
          "the first snapshots of each run have zero estimates and zero kernels)")
    tb = _dataset(root / f"setb-{args.theorem}-s{args.seed}",
                  DatasetSpec(generator=TheoremSet(), n=args.theorem, N=args.N, seed=args.seed))
    eb = gain_errors(tr.model, tb)
    prov = NetworkKernels(tr.model, on_ood="count")
    flags = np.array([prov.is_out_of_distribution(tb.c[k], tb.r[k]) for k in range(len(tb))])
    ok = ~flags
    print(f"set (b) inputs ({len(tb)} draws of TheoremSet(), |c_i| <= 3, |r| <= 6) fed to the "
          f"set-(a) model: median {np.median(eb):.2e}, max {eb.max():.2e}; "
          f"NetworkKernels flags {int(flags.sum())} of {len(tb)} as out of distribution"
          + (f"; on the {int(ok.sum())} it accepts: median {np.median(eb[ok]):.2e}, "
             f"max {eb[ok].max():.2e}" if ok.any() else ""))


def cmd_paper(args: argparse.Namespace) -> None:
    t0 = time.perf_counter()
    data = sample_paper_family(args.draws, args.N, rng=np.random.default_rng(args.seed),
                               full=True)
    print(f"dataset: {args.draws} draws with full triangles in {time.perf_counter() - t0:.1f} s")
    opts = TrainOptions(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                        lr_final=args.lr_final, seed=args.seed, test_fraction=0.2)
    tr, secs, ld = fit(make_config("paper", N=args.N), data, opts,
                       Path(args.out) / "paper.pt", progress(args))
    e = gain_errors(tr.model, tr.test_data)
    tri = tr.test_errors()
    h = tr.history
    k = max(1, len(h["test"]) // 5)
    slope = (np.log10(h["test"][-1]) - np.log10(h["test"][-k - 1])) / \
        (np.log10(h["epoch"][-1]) - np.log10(h["epoch"][-k - 1])) if len(h["test"]) > k else np.nan
    print(HEADER)
    print(row("paper (gains)", e, tr, secs, ld, len(tr.train_data)))
    print(row("paper (triangle)", tri, tr, secs, ld, len(tr.train_data)))
    print(f"triangle test error: mean {tri.mean():.2e}; {secs / args.epochs:.2f} s per epoch; "
          f"slope of log10(test) against log10(epoch) over the last {k} epochs: {slope:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=("gain", "seta", "paper", "ablation"))
    ap.add_argument("--smoke", action="store_true", help="tiny run, seconds")
    ap.add_argument("--N", type=int, default=20)
    ap.add_argument("--draws", type=int, default=None, help="training draws (gain, paper)")
    ap.add_argument("--test-draws", type=int, default=4000)
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--margin", type=float, default=0.1,
                    help="widening of the training box (gain), a fraction of each range")
    ap.add_argument("--loss", default="relative_l2", help="TrainOptions.loss (gain, seta)")
    ap.add_argument("--power", type=float, default=4.0)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--n-basis", type=int, default=21)
    ap.add_argument("--lr", type=float, default=1e-3, help="paper preset")
    ap.add_argument("--lr-final", type=float, default=1e-6)
    ap.add_argument("--batch-size", type=int, default=128, help="paper preset")
    ap.add_argument("--train-traj", type=int, default=10)
    ap.add_argument("--test-traj", type=int, default=5)
    ap.add_argument("--T", type=float, default=None, help="set (a) horizon (default 10 s)")
    ap.add_argument("--theorem", type=int, default=2000, help="set-(b) draws fed to the model")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="/tmp/hyperno-accuracy")
    args = ap.parse_args()
    defaults = {"gain": (20000, 500), "ablation": (8000, 150), "paper": (10000, 300),
                "seta": (None, 200)}
    d, e = defaults[args.command]
    args.draws = args.draws if args.draws is not None else d
    args.epochs = args.epochs if args.epochs is not None else e
    if args.smoke:
        args.draws, args.epochs, args.test_draws, args.width = 200, 2, 100, 32
        args.train_traj, args.test_traj, args.T, args.theorem = 2, 1, 0.5, 64
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.WARNING)
    print(f"torch {torch.__version__}, {args.threads} thread(s), load {load()}")
    {"gain": cmd_gain, "seta": cmd_seta, "paper": cmd_paper, "ablation": cmd_ablation}[
        args.command](args)


if __name__ == "__main__":
    main()
