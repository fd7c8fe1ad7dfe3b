"""PPO made fair: a small hyperparameter search, then the best configuration trained longer.

``python benchmarks/ppo_search.py --out DIR`` samples ``--configs`` configurations
(``hyperno.rl._search.SPACE``: VecNormalize, 8 environments, random learning rate, rollout,
minibatch, gamma, GAE lambda, entropy, width, initial log-std) after the untuned
stable-baselines3 defaults (configuration 0), trains each for ``--minutes`` of training time
(or ``--timesteps``, whichever first) with search seeds 1000 + k, scores each on noisy
validation episodes at omega0 = 2 (not the test episodes), and writes ``DIR/cfg<k>.json``
(one per configuration, atomically) and ``DIR/search.md`` (the table). Then the best
configuration is trained for ``--final-minutes`` per evaluation seed (``--final-seeds``) into
``DIR/final/seed<s>``. Run it again after a kill: finished configurations are not trained
again, an interrupted one or the final run resumes from its checkpoint.

``--smoke`` is the tiny CI configuration (two configurations of a few hundred steps on 0.5 s
episodes, in a temporary directory). Needs ``pip install -e '.[rl]'``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/ppo_search", help="search directory")
    p.add_argument("--configs", type=int, default=8, help="sampled configurations (>= 1)")
    p.add_argument("--space-seed", type=int, default=0, help="seed of the sampling")
    p.add_argument("--minutes", type=float, default=3.0, help="training minutes per config")
    p.add_argument("--timesteps", type=int, default=2_000_000, help="step cap per config")
    p.add_argument("--final-minutes", type=float, default=15.0,
                   help="training minutes of the best configuration per final seed")
    p.add_argument("--final-seeds", type=int, nargs="*", default=[0],
                   help="evaluation seeds of the final runs (none: search only)")
    p.add_argument("--no-untuned", action="store_true",
                   help="leave out configuration 0, the untuned defaults (sampled ones only)")
    p.add_argument("--smoke", action="store_true")
    args = p.parse_args(argv)
    from hyperno._bench import missing_extra_exit
    from hyperno.rl import require_rl

    # the check of `hyperno rl`: one line on stderr, exit 2
    rc = missing_extra_exit("ppo_search", require_rl, "benchmarks/ppo_search.py")
    if rc is not None:
        return rc
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")

    import torch

    from hyperno.rl._ppo import train_seed
    from hyperno.rl._search import best_config, run_search, sample_configs, search_table

    torch.set_num_threads(1)
    tmp = None
    if args.smoke:
        tmp = Path(tempfile.mkdtemp(prefix="hyperno-ppo-search-"))
        out = tmp
        configs = [dataclasses.replace(c, T=0.5, n_steps=32, batch_size=32, timesteps=256)
                   for c in sample_configs(1, seed=args.space_seed)]
        minutes, final_minutes, final_steps = 1.0, 0.2, 512
    else:
        out = Path(args.out)
        configs = [dataclasses.replace(c, timesteps=args.timesteps)
                   for c in sample_configs(args.configs, seed=args.space_seed,
                                           untuned=not args.no_untuned)]
        minutes, final_minutes, final_steps = args.minutes, args.final_minutes, 100_000_000
    try:
        print(f"load {os.getloadavg()[0]:.1f}; {len(configs)} configurations, "
              f"{minutes:g} min each")
        results = run_search(out, configs, max_seconds=60.0 * minutes)
        table = search_table(results)
        k, best = best_config(results)
        text = (table + f"\n\nBest: configuration {k} (score {results[k]['score']:.3f}).\n")
        (out / "search.md").write_text(text)
        print(text)
        best = dataclasses.replace(best, timesteps=final_steps)
        for s in args.final_seeds:
            d = out / "final"
            t0 = time.perf_counter()
            summary = train_seed(d, s, best, resume=(d / f"seed{s}" / "state.json").exists(),
                                 max_seconds=60.0 * final_minutes)
            print(f"final {summary} (this session {time.perf_counter() - t0:.0f} s wall, "
                  f"load {os.getloadavg()[0]:.1f})")
            (d / "best.json").write_text(json.dumps({"config": k, "fields":
                                                     dataclasses.asdict(best)}, indent=1))
        return 0
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
