"""``hyperno rl train`` and ``hyperno rl evaluate``: the paper's PPO comparison.

Registered by :func:`add_subcommand` on the ``hyperno`` parser's subparsers. gymnasium,
stable-baselines3 and torch are imported only when a command runs (``pip install -e '.[rl]'``).
"""

from __future__ import annotations

import argparse
import logging

from ._common import _finite_float, _HelpFormatter, _int_at_least, _positive_float

log = logging.getLogger(__name__)


def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``rl`` (with ``train`` and ``evaluate``) on ``subparsers``; returns its parser."""
    rl = subparsers.add_parser(
        "rl", help="train PPO on Hyperbolic2x2-v0 and compare it with adaptive control",
        description="The paper's RL comparison: PPO (stable-baselines3, pip install -e "
                    "'.[rl]') trained at omega0 = 2 on Hyperbolic2x2-v0, evaluated with the "
                    "exact-kernel adaptive controller at omega0 = 2 and 10.")
    sub = rl.add_subparsers(dest="rl_command", required=True, metavar="RL_COMMAND",
                            title="rl commands", help="train or evaluate")
    t = sub.add_parser("train", help="train PPO for one or more seeds (resumable)",
                       formatter_class=_HelpFormatter,
                       description="Train PPO on Hyperbolic2x2-v0 for each seed; writes "
                                   "OUT/seed<k>/model.zip (checkpoints), state.json and "
                                   "curve.csv (the training curve).")
    t.add_argument("--out", required=True, metavar="DIR", help="training directory")
    t.add_argument("--seeds", type=_int_at_least(0), nargs="+", default=[0, 1, 2],
                   help="seeds to train, one after the other")
    t.add_argument("--timesteps", type=_int_at_least(1), default=200_000,
                   help="environment steps per seed")
    t.add_argument("--omega0", type=_finite_float, default=2.0,
                   help="training frequency of u0 = sin(omega0 pi x)")
    t.add_argument("--N", type=_int_at_least(2), default=20, help="grid intervals of the env")
    t.add_argument("--T", type=_positive_float, default=10.0, help="episode length (s)")
    t.add_argument("--n-steps", type=_int_at_least(2), default=2048,
                   help="environment steps per PPO rollout")
    t.add_argument("--batch-size", type=_int_at_least(2), default=64, help="PPO minibatch")
    t.add_argument("--checkpoint-every", type=_int_at_least(1), default=20_480,
                   help="checkpoint after the rollout passing every this many steps")
    t.add_argument("--max-minutes", type=_positive_float, default=None,
                   help="stop a seed (with a checkpoint) after this much training time "
                        "(wall clock, over all sessions)")
    t.add_argument("--max-cpu-minutes", type=_positive_float, default=None,
                   help="stop a seed (with a checkpoint) after this much training CPU time "
                        "(the process's CPU time, over all sessions; the fair budget on a "
                        "shared machine, where wall time counts waiting); with --max-minutes "
                        "too, whichever comes first")
    t.add_argument("--config", metavar="JSON", default=None,
                   help="PPO settings from a file of benchmarks/ppo_search.py (cfg<k>.json or "
                        "final/best.json: VecNormalize, environments, learning rate, ...); "
                        "they replace --omega0, --N, --T, --n-steps and --batch-size, while "
                        "--timesteps and --checkpoint-every still apply")
    t.add_argument("--threads", type=_int_at_least(1), default=1, help="torch CPU threads")
    t.add_argument("--resume", action="store_true",
                   help="continue the seeds found in --out up to --timesteps (same settings)")
    t.set_defaults(func=run_train)
    e = sub.add_parser("evaluate", help="compare the trained PPO seeds with adaptive control",
                       formatter_class=_HelpFormatter,
                       description="Run each seed's PPO policy (deterministic), the exact-kernel "
                                   "adaptive controller and the open loop from u0 = sin(omega0 "
                                   "pi x), m0 = x at each --omega0; write runs.csv, "
                                   "comparison.md (mean +- std over seeds), comparison.png and "
                                   "training_curve.png into --figures.")
    e.add_argument("--out", required=True, metavar="DIR", help="training directory")
    e.add_argument("--seeds", type=_int_at_least(0), nargs="+", default=[0, 1, 2],
                   help="trained seeds to evaluate")
    e.add_argument("--omega0", type=_finite_float, nargs="+", default=[2.0, 10.0],
                   help="test frequencies of u0 = sin(omega0 pi x)")
    e.add_argument("--figures", metavar="DIR", default=None,
                   help="folder for the table, the CSV and the figures (default: --out)")
    e.add_argument("--record-every", type=_int_at_least(1), default=10,
                   help="record the states every this many steps")
    for sp in (t, e):
        sp.add_argument("-v", "--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show debug messages, and the full traceback of an error")
    e.set_defaults(func=run_evaluate)
    return rl


def _config(args: argparse.Namespace):  # noqa: ANN202  (PPOConfig; imported lazily)
    """The :class:`PPOConfig` of ``rl train``; a bad field is reported as its option."""
    import json
    from pathlib import Path

    from hyperno._validation import ParameterError
    from hyperno.rl._ppo import PPOConfig

    from ._common import CLIError

    try:
        if getattr(args, "config", None) is not None:
            path = Path(args.config)
            try:
                fields = json.loads(path.read_text())["fields"]
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise CLIError(f"--config {path}: not a PPO settings file of "
                               f"benchmarks/ppo_search.py (a JSON object with 'fields'): "
                               f"{exc}") from None
            return PPOConfig.from_fields(fields, timesteps=args.timesteps,
                                         checkpoint_every=args.checkpoint_every)
        return PPOConfig(timesteps=args.timesteps, omega0=args.omega0, N=args.N, T=args.T,
                         n_steps=args.n_steps, batch_size=args.batch_size,
                         checkpoint_every=args.checkpoint_every)
    except ParameterError as exc:
        if exc.name is None:
            raise
        flag = "--" + exc.name.replace("_", "-")
        raise type(exc)(f"{flag}: {exc}", name=flag, value=exc.value,
                        allowed=exc.allowed) from None


def run_train(args: argparse.Namespace) -> int:
    """Run ``hyperno rl train``."""
    from pathlib import Path

    from hyperno.rl import require_rl

    require_rl("hyperno rl train")  # one line naming the extra, before any work

    from ._common import CLIError
    from ._outputs import check_output_dir

    out = check_output_dir(args.out, what="--out")  # a file, or not writable: one line
    if (out / "manifest.json").is_file() or any(Path(out).glob("shard-*.npz")):
        raise CLIError(f"--out {out} holds a dataset (manifest.json, shard files); give PPO a "
                       "training directory of its own (a new or empty folder).")
    config = _config(args)
    from hyperno.rl._ppo import train_seed

    max_s = None if args.max_minutes is None else 60.0 * args.max_minutes
    max_cpu = None if args.max_cpu_minutes is None else 60.0 * args.max_cpu_minutes
    for seed in args.seeds:
        summary = train_seed(args.out, seed, config, resume=args.resume, max_seconds=max_s,
                             threads=args.threads, max_cpu_seconds=max_cpu)
        print(f"trained {summary}")
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    """Run ``hyperno rl evaluate``."""
    from pathlib import Path

    from hyperno.rl import require_rl

    require_rl("hyperno rl evaluate")  # one line naming the extra, before any work
    from hyperno.rl._ppo import (
        comparison_table,
        evaluate,
        plot_comparison,
        plot_training,
        read_state,
        write_runs_csv,
    )

    from ._outputs import check_output_dir

    figures = check_output_dir(args.figures or args.out, what="--figures")
    runs = evaluate(args.out, args.seeds, omegas=tuple(args.omega0),
                    record_every=args.record_every)
    figures.mkdir(parents=True, exist_ok=True)
    table = comparison_table(runs)
    lines = []
    for s in args.seeds:
        st = read_state(Path(args.out) / f"seed{s}" / "state.json")
        lines.append(f"seed {s}: {st['timesteps']} steps, {st['seconds']:.0f} s of training")
    text = table + "\n\nTraining: " + "; ".join(lines) + ".\n"
    (figures / "comparison.md").write_text(text)
    write_runs_csv(runs, figures / "runs.csv")
    plot_comparison(runs, figures / "comparison.png")
    plot_training(args.out, args.seeds, figures / "training_curve.png")
    print(text.rstrip())
    print(f"wrote comparison.md, runs.csv, comparison.png and training_curve.png into {figures}")
    return 0
