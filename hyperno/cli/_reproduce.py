"""``hyperno reproduce``: the paper's tables and figures into one folder, with a report.

The work is :func:`hyperno._reproduce.reproduce`; this module parses the options and prints one
progress line per item. torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse


def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``reproduce`` on ``subparsers``; returns its parser."""
    from hyperno._reproduce import ITEMS

    r = subparsers.add_parser(
        "reproduce", help="the paper's Tables 1-2 and figures, ours beside the printed numbers",
        description="Regenerate the paper's Table 1, Table 2 and figures into --out, with "
                    "report.md (ours beside the printed numbers, machine, versions, seeds, and "
                    "where we differ and why) and report.html. Each item is cached under a "
                    "hash of its inputs: a killed run resumes, --only makes a part (the rest "
                    "of the report comes from the cache). Items: "
                    + ", ".join(ITEMS) + ".")
    r.add_argument("--out", required=True, metavar="DIR", help="output directory")
    r.add_argument("--quick", action="store_true",
                   help="shipped models and short horizons (<= 10 min on 2 cores)")
    r.add_argument("--only", metavar="NAMES", default=None,
                   help="comma-separated items to make (with the items they read), e.g. "
                        "table1,fig5")
    r.add_argument("--retrain", action="store_true",
                   help="also train what the quick run takes as given (PPO for fig7: the "
                        "tuned configuration, seed 0, for 30 min of training CPU time, not "
                        "wall time, so a loaded machine trains the same budget, slower; "
                        "needs hyperno[rl])")
    r.set_defaults(func=run_reproduce)
    return r


def run_reproduce(args: argparse.Namespace) -> int:
    """Run ``hyperno reproduce``; errors are reported by the CLI's entry point in one line."""
    from hyperno._reproduce import check_out, parse_only, reproduce

    only = parse_only(args.only) if args.only is not None else None
    check_out(args.out)

    def say(line: str) -> None:
        print(line, flush=True)

    report = reproduce(args.out, only=only, quick=args.quick, retrain=args.retrain,
                       progress=say)
    print(f"wrote {report} and {report.with_suffix('.html')}")
    return 0
