"""The paper's RL comparison with its NO row (issue 18): the exact adaptive loop, the
network-based adaptive loop and PPO at omega0 = 2 and 10, one table and one figure.

``python benchmarks/ppo_compare.py --search DIR`` reads the search directory of
``benchmarks/ppo_search.py`` (the tuned PPO: ``DIR/final/seed<s>``, its configuration
``DIR/final/best.json``; ``hyperno rl train --config best.json --out DIR/final`` writes the
same layout); ``--untuned SEED_DIR`` adds the untuned stable-baselines3 defaults
(a search's configuration 0, e.g. ``DIR/cfg0/seed1000``). Every controller runs from
u0 = sin(omega0 pi x), m0 = x on paper-2x2 (N = 20, dt = 0.005 s, the same ``--T`` for all,
the environment's blow-up rule: norm above 1e3 (1 + norm at t = 0)); the table is printed
and written with the figure (norms and control inputs over time) into ``--figures``. The
budget column gives each PPO run's environment steps, training CPU minutes (process CPU time,
the budget that is fair on a shared machine) and wall minutes.
``--model`` is the network (a shipped name or a checkpoint file; default
``paper-2x2-loop``). ``--smoke``: a tiny PPO trained on 0.5 s episodes in a temporary
directory and T = 0.5 s (CI).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from pathlib import Path


def _entry(label: str, d: Path) -> tuple[str, Path, str]:
    from hyperno.rl._ppo import read_state

    return (label, d / "model.zip", budget_note(read_state(d / "state.json")))


def budget_note(state: dict) -> str:
    """The budget column of a PPO row: steps, training CPU minutes and wall minutes (a state
    written before CPU time was recorded says so and gives the wall minutes only)."""
    wall = f"{state['seconds'] / 60:.1f} min wall"
    if "cpu_seconds" not in state:
        return f"{state['timesteps']} steps, {wall} (CPU time not recorded)"
    return f"{state['timesteps']} steps, {state['cpu_seconds'] / 60:.1f} CPU-min ({wall})"


def _ppo_entries(search: Path, seeds: list[int], untuned: Path | None
                 ) -> list[tuple[str, Path, str]]:
    best = json.loads((search / "final" / "best.json").read_text())
    entries = [_entry(f"PPO tuned (cfg {best['config']}, seed {s})",
                      search / "final" / f"seed{s}") for s in seeds]
    if untuned is not None:
        entries.append(_entry("PPO untuned (SB3 defaults)", untuned))
    return entries


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--search", default="out/ppo_search", help="benchmarks/ppo_search.py's --out")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="final PPO seeds")
    p.add_argument("--untuned", default=None, metavar="SEED_DIR",
                   help="a training directory seed<k> of the untuned defaults (the search's "
                        "configuration 0) for the untuned PPO row")
    p.add_argument("--model", default="paper-2x2-loop",
                   help="network of the NO loop: shipped name or checkpoint file")
    p.add_argument("--T", type=float, default=20.0, help="horizon of every run (s)")
    p.add_argument("--figures", default="benchmarks/figures/ppo_compare",
                   help="folder of the table and the figure")
    p.add_argument("--smoke", action="store_true")
    args = p.parse_args(argv)
    from hyperno._bench import missing_extra_exit
    from hyperno.rl import require_rl

    # the check of `hyperno rl`: one line on stderr, exit 2
    rc = missing_extra_exit("ppo_compare", require_rl, "benchmarks/ppo_compare.py")
    if rc is not None:
        return rc

    from hyperno.rl._compare import compare, figure, table

    tmp = None
    try:
        if args.smoke:
            from hyperno.rl._ppo import PPOConfig, train_seed

            tmp = Path(tempfile.mkdtemp(prefix="hyperno-ppo-compare-"))
            cfg = PPOConfig(T=0.5, n_steps=32, batch_size=32, n_envs=4, timesteps=256,
                            normalize=True)
            s = train_seed(tmp / "ppo", 0, cfg)
            ppo = [_entry("PPO (smoke)", s.directory)]
            T, figures = 0.5, tmp / "figures"
        else:
            ppo = _ppo_entries(Path(args.search), args.seeds,
                               None if args.untuned is None else Path(args.untuned))
            T, figures = args.T, Path(args.figures)
        load0 = os.getloadavg()[0]
        rows = compare(model=args.model, ppo=ppo, T=T)
        text = table(rows)
        figures.mkdir(parents=True, exist_ok=True)
        (figures / "comparison.md").write_text(
            text + f"\n\nLoad {load0:.1f} -> {os.getloadavg()[0]:.1f}.\n")
        fig = figure(rows, figures / "ppo_compare.png",
                     title=f"paper-2x2, N = 20, T = {T:g} s: adaptive (exact, network "
                           f"{Path(args.model).name}) against PPO")
        print(text)
        print(f"load {load0:.1f} -> {os.getloadavg()[0]:.1f}; wrote {fig}")
        numbers = [{"omega0": r.run.omega0, "label": r.label, **r.numbers(), "ood": r.ood,
                    "calls": r.calls, "wall_s": r.wall_s, "cpu_s": r.cpu_s, "note": r.note}
                   for r in rows]
        (figures / "comparison.json").write_text(json.dumps(numbers, indent=1) + "\n")
        return 0
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
