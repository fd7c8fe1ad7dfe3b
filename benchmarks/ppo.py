"""The paper's RL comparison end to end: PPO trained at omega0 = 2 (3 seeds), then PPO, the
exact-kernel adaptive controller and the open loop evaluated at omega0 = 2 and 10.

``python benchmarks/ppo.py --out DIR`` runs ``hyperno rl train`` and ``hyperno rl evaluate``
with the budget of the RESULTS.md entry (``--timesteps``, ``--max-minutes`` per seed; resumable
with ``--resume``) and writes the table and figures into ``--figures``. ``--smoke`` is the tiny
CI configuration (a few hundred steps, 0.5 s episodes) in a temporary directory.
Needs ``pip install -e '.[rl]'``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from hyperno.cli import main as hyperno


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="out/ppo", help="training directory")
    p.add_argument("--figures", default="benchmarks/figures/ppo", help="table and figures")
    p.add_argument("--timesteps", type=int, default=600_000)
    p.add_argument("--max-minutes", type=float, default=42.0)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--resume", action="store_true")
    p.add_argument("--smoke", action="store_true")
    args = p.parse_args()
    seeds = [str(s) for s in args.seeds]
    if args.smoke:
        tmp = Path(tempfile.mkdtemp(prefix="hyperno-ppo-"))
        try:
            rc = hyperno(["rl", "train", "--out", str(tmp), "--seeds", *seeds, "--timesteps",
                          "256", "--n-steps", "128", "--batch-size", "32", "--T", "0.5"])
            return rc or hyperno(["rl", "evaluate", "--out", str(tmp), "--seeds", *seeds,
                                  "--record-every", "5"])
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    train = ["rl", "train", "--out", args.out, "--seeds", *seeds, "--timesteps",
             str(args.timesteps), "--max-minutes", str(args.max_minutes)]
    rc = hyperno(train + (["--resume"] if args.resume else []))
    return rc or hyperno(["rl", "evaluate", "--out", args.out, "--seeds", *seeds,
                          "--figures", args.figures])


if __name__ == "__main__":
    raise SystemExit(main())
