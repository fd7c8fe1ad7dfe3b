"""``hyperno train``: train a kernel operator on a dataset directory and write a checkpoint.

Registered by :func:`add_subcommand` on the ``hyperno`` parser's subparsers. torch is imported
only when the command runs.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from hyperno.learn._data import DEVICES, LOSSES, MODEL_PRESETS

from ._common import CLIError, _int_at_least

log = logging.getLogger(__name__)


def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``train`` on ``subparsers``; returns its parser."""
    t = subparsers.add_parser(
        "train", help="train a DeepONet kernel operator on a dataset directory",
        description="Train the 'gain' or 'scaled' (K(1, xi) only) or 'paper' (full triangle) "
                    "DeepONet on a dataset written by 'hyperno dataset', split by "
                    "trajectory/draw, and write a checkpoint (JSON config, dataset hash, "
                    "version, normalization statistics) and its loss curves.")
    t.add_argument("--data", required=True, metavar="DIR", help="dataset directory")
    t.add_argument("--preset", choices=MODEL_PRESETS, default=None,
                   help="gain: MLP branch on the samples, gains only; paper: the paper's conv "
                        "DeepONet on the full triangle; scaled: log-norm and shape of the gains "
                        "over a coarse exact solve, for the theorem's set (--set theorem)")
    t.add_argument("--out", required=True, metavar="CKPT", help="checkpoint file to write")
    t.add_argument("--epochs", type=_int_at_least(1), default=None,
                   help="passes over the training set (default 100; with --resume: the "
                        "checkpoint's)")
    t.add_argument("--batch-size", type=_int_at_least(1), default=256, help="samples per step")
    t.add_argument("--lr", type=float, default=1e-3, help="initial learning rate")
    t.add_argument("--lr-final", type=float, default=None,
                   help="learning rate at the last step of the cosine schedule (default 1e-5)")
    t.add_argument("--test-fraction", type=float, default=None,
                   help="fraction of the draws/trajectories held out for the test curve "
                        "(default 0.2)")
    m = t.add_argument_group("model size (presets gain and scaled)")
    m.add_argument("--width", type=_int_at_least(1), default=None,
                   help="hidden width of the branch MLP (default: gain 128, scaled 256)")
    m.add_argument("--depth", type=_int_at_least(1), default=None,
                   help="hidden layers of the branch MLP (default: gain 3, scaled 4)")
    m.add_argument("--n-basis", type=_int_at_least(1), default=None,
                   help="trunk functions per kernel, at most N + 1 (default min(32, N + 1))")
    m.add_argument("--no-prior", action="store_true",
                   help="scaled preset: no coarse exact prior (log-norm and shape from the "
                        "network alone; in the loop it costs what the gain preset costs)")
    t.add_argument("--seed", type=_int_at_least(0), default=0,
                   help="seed of the split, the initial weights and the batches")
    t.add_argument("--device", choices=DEVICES, default="cpu", help="torch device")
    t.add_argument("--threads", type=_int_at_least(1), default=1,
                   help="torch CPU threads (shared cores spin with more)")
    t.add_argument("--resume", action="store_true",
                   help="continue from the checkpoint at --out (same dataset); with the same "
                        "--epochs the result equals an uninterrupted run; a larger --epochs "
                        "stretches the learning-rate schedule, so it differs from a run of "
                        "that length from scratch")
    t.add_argument("--overwrite", action="store_true",
                   help="train a new model even if --out exists (without it, an existing "
                        "--out is refused unless --resume is given)")
    t.add_argument("--loss", choices=LOSSES, default="relative_l2",
                   help="batch loss: the mean relative L2 error (default), its square, or the "
                        "L^4 mean of the batch's errors (relative_lp: weights the worst samples)")
    t.add_argument("--holdout-omega", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                   help="loop sets (--set loop): train on the trajectories outside the held-out "
                        "parts of hyperno.learn.holdout_split (the sine family with omega0 in "
                        "[LO, HI], and 10 %% of the other runs), without the zero-gain first "
                        "sample of each run, and print the held-out errors")
    t.add_argument("--plot", metavar="PNG", help="loss figure (default: CKPT with .loss.png)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=run_train)
    return t


def run_train(args: argparse.Namespace) -> int:
    """Run ``hyperno train``. Errors (a missing or malformed dataset, a bad option value, a
    checkpoint that does not fit) are reported by :func:`hyperno.cli._main.main` in one line."""
    import torch

    import hyperno.learn as learn
    from hyperno.learn import make_config
    from hyperno.learn._data import DatasetError
    from hyperno.learn._train import Trainer, TrainOptions

    from ._outputs import check_output_file, image_path

    torch.set_num_threads(args.threads)
    out = check_output_file(args.out, what="--out")
    plot = image_path(args.plot, what="--plot") if args.plot else out.with_suffix(".loss.png")
    check_output_file(plot, what="the loss figure")
    data_dir = Path(args.data)
    if not data_dir.exists():
        raise DatasetError(f"--data {data_dir} does not exist.")
    load_dataset = getattr(learn, "load_dataset", None)
    if load_dataset is None:
        raise DatasetError("this hyperno has no dataset reader (hyperno.learn.load_dataset); "
                           "install a version with 'hyperno dataset'.")
    if args.resume and any(v is not None for v in (args.width, args.depth, args.n_basis,
                                                    args.lr_final, args.test_fraction)):
        raise CLIError("--resume keeps the checkpoint's model and schedule; leave out --width, "
                       "--depth, --n-basis, --lr-final and --test-fraction.")
    if args.resume and args.overwrite:
        raise CLIError("--resume and --overwrite exclude each other.")
    if args.resume and not Path(args.out).is_file():
        raise CLIError(f"--resume: --out {args.out} does not exist; there is nothing to resume "
                       "(leave out --resume to train a new model).")
    if not args.resume and not args.overwrite and Path(args.out).exists():
        raise CLIError(f"--out {args.out} exists; pass --resume to continue training it, or "
                       "--overwrite to train a new model over it.")
    data = load_dataset(data_dir)
    held = None
    if args.holdout_omega is not None:
        parts = {k: learn.drop_zero_gains(v) for k, v in learn.holdout_split(
            data, omega_band=tuple(args.holdout_omega), test_fraction=0.1, seed=0).items()}
        data, held = parts["train"], parts
    if args.resume:
        trainer = Trainer.resume(out, data=data, epochs=args.epochs, device=args.device,
                                 progress=not args.no_progress)
        if args.preset is not None and args.preset != trainer.config.preset:
            raise CLIError(f"--preset {args.preset}: the checkpoint {out} is a "
                           f"{trainer.config.preset!r} model; leave out --preset to resume it, "
                           "or train a new one with --overwrite.")
        done, total = trainer.step, trainer.total_steps
        if done > total:
            raise CLIError(f"--epochs {args.epochs}: the checkpoint {out} has already trained "
                           f"{done // trainer.steps_per_epoch} epochs; give at least that many.")
        print(f"resuming {out} at step {done} of {total}" if done < total else
              f"{out} has finished its {total // trainer.steps_per_epoch} epochs; nothing to "
              "train (give a larger --epochs to extend the schedule)")
    else:
        size = {k: v for k, v in (("width", args.width), ("depth", args.depth),
                                  ("n_basis", args.n_basis)) if v is not None}
        if size and (args.preset or "gain") == "paper":
            raise CLIError(f"--{next(iter(size)).replace('_', '-')} does not apply to --preset "
                           "paper (its size is the seed's).")
        if args.no_prior:
            if args.preset != "scaled":
                raise CLIError("--no-prior applies to --preset scaled only.")
            size["coarse_N"] = None
        config = make_config(args.preset or "gain", N=data.N, **size)
        extra = {k: v for k, v in (("lr_final", args.lr_final),
                                   ("test_fraction", args.test_fraction)) if v is not None}
        options = TrainOptions(epochs=args.epochs or 100, batch_size=args.batch_size,
                               lr=args.lr, seed=args.seed, loss=args.loss, **extra)
        trainer = Trainer(config=config, data=data, options=options, device=args.device,
                          progress=not args.no_progress)
    # a checkpoint after every epoch: a killed run resumes with --resume
    trainer.fit(checkpoint=out, checkpoint_every=trainer.steps_per_epoch)
    trainer.plot_losses(plot)
    h = trainer.history
    print(f"trained {trainer.config.preset!r} on N = {data.N}: {trainer.step} steps, "
          f"{h['seconds'][-1] if h['seconds'] else 0.0:.1f} s; test relative L2 "
          f"{h['test'][-1] if h['test'] else float('nan'):.3e}; wrote {out} and {plot}")
    if held is not None:
        import numpy as np

        from hyperno.learn._train import gain_errors

        for name in ("test_trajectories", "test_family"):
            e = gain_errors(trainer.model, held[name], floor=trainer.floor)
            print(f"held-out {name.replace('_', ' ')} ({np.unique(held[name].group).size} "
                  f"runs): relative gain error median {np.median(e):.3e}, max {e.max():.3e}")
    return 0
