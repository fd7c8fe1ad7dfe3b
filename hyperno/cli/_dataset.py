"""``hyperno dataset``: generate (or resume) a kernel dataset; see ``docs/datasets.md``."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from hyperno.learn._sampling import GENERATORS
from hyperno.symbolic import KERNEL_FORMS

from ._common import CLIError, _int_at_least, _positive_float
from ._outputs import check_output_dir


def add_subcommand(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dataset`` on an ``argparse`` subparsers object; return its parser."""
    d = subparsers.add_parser(
        "dataset", help="generate or resume a dataset of exact kernels (NPZ shards + manifest)",
        description="Generate a dataset of (c, r) -> (Ku(1, .), Km(1, .)[, Ku, Km]) samples "
                    "with the exact compiled solver. Running it again with the same arguments "
                    "resumes an interrupted run; the result is the same whatever the workers.")
    d.add_argument("--set", choices=GENERATORS, required=True,
                   dest="set_name",
                   help="paper: adaptive-loop trajectories of random (sigma, r) (set (a)); "
                        "theorem: smooth random functions in the theorem's bounds (set (b)); "
                        "arz: adaptive ARZ loops of random tau ~ U(50, 70) s; family: direct "
                        "draws of the paper's (sigma, r) box widened by --margin (the set of "
                        "the best gain model); loop: exact adaptive runs (compiled) of random "
                        "family plants from random initial states (sin(omega0 pi x) and smooth "
                        "series) with random update gains, for a network used in the adaptive "
                        "loop")
    d.add_argument("--n", type=_int_at_least(1), required=True,
                   help="number of draws: adaptive-loop trajectories (paper), functions "
                        "(theorem), draws of the paper's box (family), ARZ adaptive runs, one "
                        "per random tau (arz), or adaptive runs of random plants and initial "
                        "states (loop)")
    d.add_argument("--N", type=_int_at_least(2), required=True, help="grid intervals")
    d.add_argument("--out", required=True, metavar="DIR", help="dataset directory")
    d.add_argument("--seed", type=_int_at_least(0), default=0, help="root seed (default 0)")
    d.add_argument("--full", action="store_true",
                   help="store the full kernel triangles besides the gains")
    d.add_argument("--workers", type=_int_at_least(1), default=None,
                   help="local processes (default: the CPU count; 1: in this process)")
    d.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="Dask distributed scheduler address (needs hyperno[cluster])")
    d.add_argument("--shard-size", type=_int_at_least(1), default=None,
                   help="draws per shard (default: 1 trajectory for --set paper and arz, 16 "
                        "runs for loop, 256 functions for theorem and family)")
    d.add_argument("--lam", type=_positive_float, default=None,
                   help="transport speed (default 1; the ARZ set fixes its own)")
    d.add_argument("--mu", type=_positive_float, default=None,
                   help="transport speed of m (default 1; the ARZ set fixes its own)")
    d.add_argument("--kernel-form", choices=list(KERNEL_FORMS), default="corrected",
                   help="the kernel equations: corrected (ERRATA item 1) or as printed")
    g = d.add_argument_group("sets paper, loop and arz")
    g.add_argument("--T", type=_positive_float, default=None,
                   help="horizon (s), default 10 (paper), 20 (loop), 300 (arz)")
    g.add_argument("--dt", type=_positive_float, default=None,
                   help="time step (s), default 0.005 (paper), 0.1 (arz)")
    g.add_argument("--record-every", type=_int_at_least(1), default=None,
                   help="record every this many steps (default 2 (paper): 1001 samples per "
                        "run; 40 (loop): 101; 1 (arz): 3001)")
    lp = d.add_argument_group("set loop")
    lp.add_argument("--omega-range", type=_positive_float, nargs=2, metavar=("LO", "HI"),
                    default=None, help="omega0 of u0 = a sin(omega0 pi x) (default 1 12)")
    lp.add_argument("--amp-range", type=_positive_float, nargs=2, metavar=("LO", "HI"),
                    default=None, help="amplitudes of u0 and m0, log-uniform (default 0.3 3)")
    lp.add_argument("--gain-range", type=_positive_float, nargs=2, metavar=("LO", "HI"),
                    default=None, help="common update gain, log-uniform (default 10 40)")
    lp.add_argument("--sine-fraction", type=float, default=None,
                    help="probability of the sine initial-state family (default 0.6; the "
                         "rest are random smooth series)")
    h = d.add_argument_group("set theorem")
    h.add_argument("--c-bound", type=_positive_float, default=None,
                   help="bound on |c_i| for all four (default 3)")
    h.add_argument("--r-bound", type=_positive_float, default=None,
                   help="bound on |r| (default 6)")
    h.add_argument("--degree", type=_int_at_least(0), default=None,
                   help="Chebyshev degree (default 12)")
    f = d.add_argument_group("set family")
    f.add_argument("--margin", type=float, default=None,
                   help="widen each interval of the paper's box by this fraction of its width "
                        "on both sides, in [0, 1] (default 0.1; 0: the box itself)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.set_defaults(func=run_dataset)
    return d


def _generator(args: argparse.Namespace) -> Any:
    from hyperno.learn import ArzSet, FamilySet, LoopSet, PaperSet, TheoremSet

    groups = {
        "paper": {"T": args.T, "dt": args.dt, "record_every": args.record_every},
        "theorem": {"r_bound": args.r_bound, "degree": args.degree,
                    "c_bounds": None if args.c_bound is None else (args.c_bound,) * 4},
        "family": {"margin": args.margin},
        "loop": {k: tuple(v) if isinstance(v, list) else v for k, v in (
            ("omega_range", args.omega_range), ("amp_range", args.amp_range),
            ("gain_range", args.gain_range), ("sine_fraction", args.sine_fraction))},
    }
    own = {"arz": ("paper",), "loop": ("paper", "loop")}.get(args.set_name, (args.set_name,))
    kw = {k: v for g in own for k, v in groups[g].items() if v is not None}
    wrong = [k for g, opts in groups.items() if g not in own for k, v in opts.items()
             if v is not None]
    if args.set_name == "arz":  # the ARZ model fixes its own speeds
        wrong += [k for k in ("lam", "mu") if getattr(args, k) is not None]
    if wrong:
        raise CLIError(f"--{wrong[0].replace('_', '-').replace('c-bounds', 'c-bound')} does "
                       f"not apply to --set {args.set_name}.")
    cls = {"paper": PaperSet, "arz": ArzSet, "theorem": TheoremSet, "family": FamilySet,
           "loop": LoopSet}
    return cls[args.set_name](**kw)


def run_dataset(args: argparse.Namespace) -> int:
    """Run ``hyperno dataset``; print a summary. Errors (a bad option value, an unusable
    --out, a malformed dataset) are reported by :func:`hyperno.cli._main.main` in one line."""
    from hyperno.learn import DatasetSpec, generate_dataset, read_manifest
    from hyperno.learn._dataset import shards_present

    t0 = time.perf_counter()
    spec = DatasetSpec(generator=_generator(args), n=args.n, N=args.N, lam=args.lam,
                       mu=args.mu, kernel_form=args.kernel_form, full=args.full,
                       seed=args.seed, shard_size=args.shard_size)
    check_output_dir(args.out, what="--out")
    before = shards_present(args.out, spec.n_shards)
    try:
        out = generate_dataset(args.out, spec, workers=args.workers, scheduler=args.scheduler,
                               progress=not args.no_progress)
    except ImportError as exc:  # --scheduler without dask[distributed]
        raise CLIError(str(exc)) from exc
    except KeyboardInterrupt:
        done = shards_present(args.out, spec.n_shards)
        print(f"hyperno: interrupted: {done} of {spec.n_shards} shards are written in "
              f"{args.out}; run the same command to resume (finished shards are kept, not "
              "redone).", file=sys.stderr)
        return 130
    manifest = read_manifest(out)
    took = f"{time.perf_counter() - t0:.1f} s"
    if before:
        took += f" for the {spec.n_shards - before} shards this run wrote; {before} were there"
    print(f"{out}: {manifest['n_samples']} samples of set {args.set_name} in {spec.n_shards} "
          f"shards, N = {spec.N}, {'full triangles and ' if spec.full else ''}gains "
          f"({took})")
    print(f"content hash {manifest['content_hash']}")
    return 0
