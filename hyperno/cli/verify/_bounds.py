"""``hyperno bounds``: K-bar, L-bar and Gamma-bar of a scenario's parameter set, both estimates.

Wired into the main CLI by ``add_subcommand(subparsers)``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from hyperno._validation import ParameterError
from hyperno.verify import (
    PARAMETER_SETS,
    LowerSearchOptions,
    RunOptions,
    kernel_bounds,
    parameter_set,
    sensitivity_bounds,
)

from .._common import CLIError, _int_at_least
from .._outputs import add_overwrite, check_output_file, refuse_existing, strict_json


def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``bounds`` on the ``hyperno`` argument parser's subparsers."""
    p = subparsers.add_parser(
        "bounds", help="K-bar, M_1..M_10, L-bar, Gamma-bar and epsilon_0 over a scenario's "
                       "parameter set (lower/upper)",
        description="Estimate the constants of the paper's Lemma 2 over the scenario's compact "
                    "parameter set from below (sampling, then IPOPT through the CasADi kernel "
                    "scheme) and above (Gronwall bound and majorant kernels for K-bar; weighted "
                    "majorant rate maps for M_1..M_10; the majorant of the inverse kernels' own "
                    "Goursat system for L-bar), with the gap and the time taken, and Theorem 3's "
                    "epsilon_0 from both.")
    p.add_argument("--scenario", choices=tuple(PARAMETER_SETS), default="paper-2x2",
                   help="the parameter set (hyperno.verify.PARAMETER_SETS)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="also write the report as JSON")
    add_overwrite(p, "the --json file")
    p.add_argument("--samples", type=_int_at_least(1), default=64,
                   help="random plants of the set")
    p.add_argument("--starts", type=_int_at_least(1), default=3, help="IPOPT multistart count")
    p.add_argument("--degree", type=_int_at_least(0), default=12,
                   help="Chebyshev degree of the search (<= 40)")
    p.add_argument("--seed", type=_int_at_least(0), default=0,
                   help="seed of the random samples")
    p.add_argument("--workers", type=_int_at_least(1), default=1,
                   help="local processes for the sampling and multistart runs; 1 runs them in "
                        "this process, which was faster than spawned processes for both presets "
                        "(measurements in docs/bounds.md); the numbers do not depend on it")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run them on this Dask distributed scheduler instead (needs "
                        "hyperno[cluster])")
    p.add_argument("--no-sensitivities", action="store_true",
                   help="skip M_1..M_10 (about 1.5 s per plant at N = 24)")
    p.set_defaults(func=run_bounds)
    return p


def run_bounds(args: argparse.Namespace) -> int:
    """Compute and print the report; return the exit status (0; a maximization that did not
    converge is said so in the report and in the JSON's ``converged``)."""
    if args.json is not None:
        check_output_file(args.json, what="--json")
        refuse_existing([args.json], what="--json", overwrite=args.overwrite)
    t0 = time.perf_counter()
    try:
        pset = parameter_set(args.scenario, args.degree)
    except ParameterError as exc:
        if exc.name != "degree":
            raise
        raise CLIError(f"--degree {args.degree} is out of range; allowed: {exc.allowed}."
                       ) from exc
    opts = LowerSearchOptions(samples=args.samples, starts=args.starts, seed=args.seed)
    run = RunOptions(workers=args.workers, scheduler=args.scheduler,
                     progress=not args.no_progress)
    rep = kernel_bounds(pset, opts, run=run)
    sens = [] if args.no_sensitivities else sensitivity_bounds(pset, rep, opts, run=run)
    total = time.perf_counter() - t0
    print(f"parameter set {pset.name}: lam = {pset.lam:g}, mu = {pset.mu:g}, "
          f"c-bar = {pset.c_bounds}, r-bar = {pset.r_bound:g}, |c'| <= {pset.slope_bounds}, "
          f"Chebyshev degree {pset.degree}")
    print(rep)
    for m in sens:
        print(f"{m.name}: {m.lower:.4g} <= {m.name} <= {m.upper:.4g} ({m.lower_method}; "
              f"upper: {m.upper_method}; {m.notes})")
    print(f"IPOPT: {', '.join(rep.nlp_status)}")
    eps = _epsilon0(pset, rep)
    for line in eps["lines"]:
        print(line)
    if not rep.K.converged:
        print("WARNING: no IPOPT start converged; the lower estimates are the best samples.")
    print(f"total {total:.1f} s")
    if args.json is not None:
        data = rep.to_dict()
        data["M"] = [m.to_dict() for m in sens]
        data["epsilon0"] = eps["json"]
        data["total_seconds"] = total
        args.json.write_text(strict_json(data))
    return 0


def bounds_cache_dir() -> Path:
    """``$HYPERNO_CACHE_DIR/bounds`` (default ``~/.cache/hyperno/bounds``)."""
    from hyperno.symbolic._codegen import default_cache_dir

    return default_cache_dir() / "bounds"


def epsilon0_report(scenario: str, *, samples: int = 8, starts: int = 1, degree: int = 12,
                    seed: int = 0, cache: bool = True) -> dict:
    """Theorem 3's epsilon_0 over ``scenario``'s parameter set as ``hyperno bounds --json``
    writes it under ``"epsilon0"`` (K-bar, L-bar, Gamma-bar from below and above, no
    M_1..M_10), cached in ``$HYPERNO_CACHE_DIR/bounds/`` under the options and the package's
    source hash (so a code change recomputes it). The certificate is the upper estimates'
    value, which does not depend on ``samples`` / ``starts`` (they move the lower estimates).

    Returns ``{"epsilon0": ..., "seconds": ..., "cached": bool, "options": ...}``.
    """
    import hashlib
    import os
    import tempfile

    from hyperno._reproduce import source_hash

    opts = {"scenario": scenario, "samples": samples, "starts": starts, "degree": degree,
            "seed": seed}
    key = hashlib.sha256((json.dumps(opts, sort_keys=True) + source_hash()).encode()
                         ).hexdigest()[:20]
    path = bounds_cache_dir() / f"epsilon0-{scenario}-{key}.json"
    if cache and path.is_file():
        try:
            data = json.loads(path.read_text())
            data["cached"] = True
            return data
        except (OSError, ValueError):
            pass  # a damaged record: recompute
    t0 = time.perf_counter()
    pset = parameter_set(scenario, degree)
    rep = kernel_bounds(pset, LowerSearchOptions(samples=samples, starts=starts, seed=seed),
                        run=RunOptions(workers=1, progress=False))
    data = {"epsilon0": _epsilon0(pset, rep)["json"], "seconds": time.perf_counter() - t0,
            "options": opts, "cached": False}
    if cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "w") as f:
                json.dump(data, f)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except OSError:
            pass  # an unwritable cache only costs the recomputation next time
    return data


YOUNG_WEIGHTS = (1.0, 1e-2, 1e-4)
"""The Young weights nu reported: smaller nu gives a larger epsilon_0 and larger theta_1, theta_2
(``docs/bounds.md``), so nu is a trade-off the report shows rather than optimizes."""


def _epsilon0(pset, rep) -> dict:
    """Theorem 3's epsilon_0 (maximized over the Lyapunov parameters) from the lower and from
    the upper estimates of L-bar and Gamma-bar.

    epsilon_0 depends on c-bar, r-bar, L-bar, Gamma-bar, lam and mu only (``docs/bounds.md``);
    the M_j enter theta_1, theta_2, which the printed proof does not determine, so they are passed
    as zeros here. Only the value from the upper estimates is a certificate; the one from the
    lower estimates is what the proof could give at best with these constants.
    """
    import math

    from hyperno.verify import ProofBounds, maximize_epsilon0

    lines, out = [], {}
    for side in ("lower", "upper"):
        L, G = getattr(rep.L, side), getattr(rep.Gamma, side)
        if not (math.isfinite(L) and math.isfinite(G)):
            lines.append(f"epsilon_0 from the {side} estimates: none (L-bar {side} = {L:g}): "
                         "the proof certifies no kernel accuracy over this set")
            out[side] = None
            continue
        bounds = ProofBounds(
            K_bar=float(getattr(rep.K, side)), M=(0.0,) * 10, L_bar=float(L),
            Gamma_bar=float(G), c_bar=tuple(float(c) for c in pset.c_bounds),
            r_bar=float(pset.r_bound), lam=float(pset.lam), mu=float(pset.mu))
        what = "a certificate" if side == "upper" else "not a certificate: the best the proof " \
            "could give"
        out[side] = []
        for nu in YOUNG_WEIGHTS:
            res = maximize_epsilon0(bounds, young_weight=nu)
            status = "" if res.converged else " (NOT converged)"
            lines.append(f"epsilon_0 from the {side} estimates ({what}), Young weight nu = "
                         f"{nu:g}: 10^{res.log10_value:.1f}{status}; active: "
                         f"{'; '.join(res.active)}")
            out[side].append({"young_weight": nu, "log10_epsilon0": res.log10_value,
                              "converged": res.converged, "maximizer": res.maximizer,
                              "active": list(res.active), "status": res.status,
                              "constants": res.constants.as_dict()})
    lines.append("epsilon_0 bounds the gain error max ||K_hat(1, .) - K(1, .)||_L2 only "
                 "(Gamma(t) of eq. target_NO_4)")
    return {"lines": lines, "json": out}
