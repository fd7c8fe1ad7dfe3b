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
    t.add_argument("--batch-size", type=_int_at_least(1), default=None,
                   help="samples per step (default 256; with --resume: the checkpoint's)")
    t.add_argument("--lr", type=float, default=None,
                   help="initial learning rate (default 0.001; with --resume: the "
                        "checkpoint's)")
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
    t.add_argument("--seed", type=_int_at_least(0), default=None,
                   help="seed of the split, the initial weights and the batches (default 0; "
                        "with --resume: the checkpoint's)")
    t.add_argument("--device", choices=DEVICES, default="cpu", help="torch device")
    t.add_argument("--threads", type=_int_at_least(1), default=1,
                   help="torch CPU threads (shared cores spin with more)")
    t.add_argument("--resume", action="store_true",
                   help="continue from the checkpoint at --out (same dataset, and the "
                        "checkpoint's --preset, --batch-size, --lr, --lr-final, "
                        "--test-fraction, --seed and model size: a different value is "
                        "refused); with the same --epochs the result equals an uninterrupted "
                        "run; a larger --epochs stretches the learning-rate schedule, so it "
                        "differs from a run of that length from scratch")
    t.add_argument("--overwrite", action="store_true",
                   help="train a new model even if --out exists (without it, an existing "
                        "--out is refused unless --resume is given)")
    t.add_argument("--loss", choices=LOSSES, default=None,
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
    from hyperno._filelock import output_lock
    from hyperno.learn import make_config
    from hyperno.learn._data import DatasetError
    from hyperno.learn._train import Trainer, TrainOptions, load_checkpoint

    from ._outputs import check_output_file, image_path

    torch.set_num_threads(args.threads)
    out = check_output_file(args.out, what="--out")
    plot = image_path(args.plot, what="--plot") if args.plot else out.with_suffix(".loss.png")
    check_output_file(plot, what="the loss figure")
    data_dir = Path(args.data)
    if data_dir.is_file():
        raise DatasetError(f"--data {data_dir} is a file; give the dataset directory written "
                           "by 'hyperno dataset' (the folder that holds manifest.json).")
    if not data_dir.exists():
        raise DatasetError(f"--data {data_dir} does not exist.")
    load_dataset = getattr(learn, "load_dataset", None)
    if load_dataset is None:
        raise DatasetError("this hyperno has no dataset reader (hyperno.learn.load_dataset); "
                           "install a version with 'hyperno dataset'.")
    if args.resume and args.overwrite:
        raise CLIError("--resume and --overwrite exclude each other.")
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    # the checks of --out and the training run under one lock, so that two runs started at
    # once into the same --out cannot both pass the check and both write it
    with output_lock(out.absolute().parent / f".{out.name}.lock", what=f"--out {out}",
                     error=CLIError):
        if args.resume and not out.is_file():
            raise CLIError(f"--resume: --out {args.out} does not exist; there is nothing to "
                           "resume (leave out --resume to train a new model).")
        if not args.resume and not args.overwrite and out.exists():
            raise CLIError(f"--out {args.out} exists; pass --resume to continue training it, "
                           "or --overwrite to train a new model over it.")
        if args.resume:
            _check_resume_options(args, load_checkpoint(out, check_version=False))
        data = load_dataset(data_dir)
        held = None
        if args.holdout_omega is not None:
            parts = {k: learn.drop_zero_gains(v) for k, v in learn.holdout_split(
                data, omega_band=tuple(args.holdout_omega), test_fraction=0.1, seed=0).items()}
            data, held = parts["train"], parts
        if args.resume:
            trainer = Trainer.resume(out, data=data, epochs=args.epochs, device=args.device,
                                     progress=not args.no_progress)
            done, total = trainer.step, trainer.total_steps
            if done > total:
                raise CLIError(f"--epochs {args.epochs}: the checkpoint {out} has already "
                               f"trained {done // trainer.steps_per_epoch} epochs; give at "
                               "least that many.")
            if done == total:  # nothing written: the checkpoint and its figure stay as they are
                print(f"{out} has finished its {total // trainer.steps_per_epoch} epochs; "
                      "nothing to train (give a larger --epochs to extend the schedule)")
                return 0
            print(f"resuming {out} at step {done} of {total}")
        else:
            preset = args.preset or "gain"
            size = {k: v for k, v in (("width", args.width), ("depth", args.depth),
                                      ("n_basis", args.n_basis)) if v is not None}
            if size and preset == "paper":
                raise CLIError(f"--{next(iter(size)).replace('_', '-')} does not apply to "
                               "--preset paper (its size is the seed's).")
            if args.no_prior:
                if preset != "scaled":
                    raise CLIError("--no-prior applies to --preset scaled only.")
                size["coarse_N"] = None
            # the scaled preset's coarse prior solves the exact kernels at the data's speeds
            speeds = ({"lam": float(data.lam), "mu": float(data.mu)} if preset == "scaled"
                      else {})
            config = make_config(preset, N=data.N, **size, **speeds)
            extra = {k: v for k, v in (("lr_final", args.lr_final),
                                       ("test_fraction", args.test_fraction)) if v is not None}
            options = TrainOptions(epochs=args.epochs or 100,
                                   batch_size=args.batch_size or 256,
                                   lr=1e-3 if args.lr is None else args.lr,
                                   seed=args.seed or 0, loss=args.loss or "relative_l2",
                                   **extra)
            trainer = Trainer(config=config, data=data, options=options, device=args.device,
                              progress=not args.no_progress)
        # a checkpoint after every epoch: a killed run resumes with --resume
        try:
            trainer.fit(checkpoint=out, checkpoint_every=trainer.steps_per_epoch)
        except KeyboardInterrupt:
            _say_what_was_saved(trainer, out)
            raise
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


def _say_what_was_saved(trainer: object, out: Path) -> None:
    """After an interrupt: the step reached, and what the checkpoint ``out`` holds (the last
    finished epoch), so that the user knows what ``--resume`` continues from."""
    from hyperno.learn._train import load_checkpoint

    step, spe = trainer.step, trainer.steps_per_epoch  # type: ignore[attr-defined]
    total = trainer.total_steps  # type: ignore[attr-defined]
    if not out.is_file():
        log.info("interrupted at step %d of %d, before the first epoch ended: nothing was "
                 "saved", step, total)
        return
    saved = load_checkpoint(out, check_version=False).step
    log.info("interrupted at step %d of %d; %s holds step %d (epoch %d): run the same command "
             "with --resume to continue from there", step, total, out, saved, saved // spe)


def _check_resume_options(args: argparse.Namespace, ck: object) -> None:
    """Refuse, in one line, every option of ``train --resume`` that differs from the
    checkpoint ``ck`` (a :class:`hyperno.learn._train.Checkpoint`): resuming keeps the
    checkpoint's preset and optimization settings, so a different value would be ignored."""
    o, cfg = ck.options, ck.config  # type: ignore[attr-defined]
    given = [("--preset", args.preset, cfg.preset),
             ("--batch-size", args.batch_size, o.batch_size),
             ("--lr", args.lr, o.lr), ("--lr-final", args.lr_final, o.lr_final),
             ("--test-fraction", args.test_fraction, o.test_fraction),
             ("--seed", args.seed, o.seed), ("--loss", args.loss, o.loss)]
    given += [(f"--{k.replace('_', '-')}", getattr(args, k), getattr(cfg, k, None))
              for k in ("width", "depth", "n_basis")]
    if args.no_prior and getattr(cfg, "coarse_N", None) is not None:
        given.append(("--no-prior", True, False))
    differ = [(flag, mine, theirs) for flag, mine, theirs in given
              if mine is not None and mine != theirs]
    if differ:
        said = ", ".join(f"{flag} {mine}" for flag, mine, _ in differ)
        kept = ", ".join(f"{flag} {theirs}" for flag, _, theirs in differ)
        verb = "differs" if len(differ) == 1 else "differ"
        raise CLIError(f"--resume: {said} {verb} from the checkpoint {args.out} ({kept}); "
                       "resuming keeps the checkpoint's settings, so leave "
                       f"{'it' if len(differ) == 1 else 'them'} out (or give the checkpoint's "
                       "values), or train a new model with --overwrite.")
