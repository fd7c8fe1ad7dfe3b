"""``hyperno certify``: a verdict for a trained gain network against the loop's stability margin
over the scenario's parameter box (:func:`hyperno.verify.margin._certify.certify_network`).

Exit status: 0 certified, :data:`EXIT_REFUTED` refuted (a point where the network's gain error
exceeds the margin; the counterexample is written), :data:`EXIT_UNDECIDED` undecided within
``--budget``; 2 for bad input (one line). torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

log = logging.getLogger(__name__)

EXIT_REFUTED, EXIT_UNDECIDED = 4, 5
CERTIFY_SCENARIOS = ("paper-2x2",)


def add_subcommand(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``certify`` on ``subparsers``; returns its parser."""
    from .._common import _int_at_least, _positive_float
    from .._outputs import add_overwrite

    c = subparsers.add_parser(
        "certify", help="certify a trained gain network against the loop's stability margin",
        description="Compare a 'gain'-preset network's gain error with the backstepping loop's "
                    "stability margin delta_c over the scenario's (sigma, r) box: sampled on "
                    "held-out points (proved at each point), adversarial search (Nelder-Mead "
                    "and projected gradient ascent: a lower bound on the worst ratio), and over "
                    "cells by branch and bound: a sound small-gain certificate per cell (every "
                    "frozen loop of a proved cell is stable; the network's range by interval "
                    "and affine arithmetic), with the sampled (estimated) cell verdict beside "
                    "it; Theorem 3's epsilon_0 beside the margin. Exit 0 certified (every cell "
                    "proved), 4 refuted (counterexample written), 5 undecided (the proved "
                    "fraction is reported).")
    c.add_argument("--model", required=True, metavar="CKPT",
                   help="checkpoint ('gain' preset), or the name of a shipped model "
                        "(hyperno.learn.pretrained())")
    c.add_argument("--scenario", required=True, metavar="S",
                   help=f"the parameter box: one of {', '.join(CERTIFY_SCENARIOS)}")
    c.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="write every number as JSON")
    c.add_argument("--report", type=Path, default=None, metavar="FILE.md",
                   help="write a markdown report")
    c.add_argument("--counterexample", type=Path, default=None, metavar="FILE",
                   help="where a refutation's point is written (default CKPT with "
                        ".counterexample.json)")
    c.add_argument("--budget", type=_positive_float, default=240.0,
                   help="seconds for the cell refinements (3/4 the sound cells, 1/4 the "
                        "estimated ones); cells left are undecided")
    c.add_argument("--samples", type=_int_at_least(2), default=32,
                   help="held-out points")
    c.add_argument("--starts", type=_int_at_least(0), default=4,
                   help="adversarial searches")
    c.add_argument("--cells", type=_int_at_least(1), nargs=2, default=[4, 2],
                   metavar=("N_R", "N_SIGMA1"), help="initial cells along r and sigma_1")
    c.add_argument("--bounds-json", type=Path, default=None, metavar="FILE",
                   help="read Theorem 3's epsilon_0 from the JSON of 'hyperno bounds --scenario "
                        "S --json FILE' instead of computing it")
    c.add_argument("--no-epsilon0", action="store_true",
                   help="skip Theorem 3's epsilon_0 (computed by default with the 'hyperno "
                        "bounds' code, cached in $HYPERNO_CACHE_DIR/bounds)")
    c.add_argument("--gradient-steps", type=_int_at_least(0), default=8,
                   help="projected gradient ascent steps per adversarial start (0: "
                        "Nelder-Mead only)")
    c.add_argument("--seed", type=_int_at_least(0), default=0,
                   help="seed of the held-out sample and the cells' random points")
    add_overwrite(c, "--json, --report and --counterexample")
    c.set_defaults(func=run_certify)
    return c


def run_certify(args: argparse.Namespace) -> int:
    """Run ``hyperno certify``; errors are reported in one line by ``hyperno.cli._main.main``."""
    import numpy as np
    import torch

    from hyperno.learn._pretrained import resolve_model
    from hyperno.learn._provider import NetworkKernels
    from hyperno.learn._train import load_checkpoint
    from hyperno.verify import PAPER_BOX, UnstableLoopError, stability_margin
    from hyperno.verify.margin._certify import CertifyError, certify_network

    from .._common import CLIError, progress
    from .._outputs import check_output_file, refuse_existing, strict_json

    torch.set_num_threads(1)
    if args.scenario not in CERTIFY_SCENARIOS:
        raise CLIError(f"--scenario {args.scenario}: certify knows the (sigma, r) box of "
                       f"{', '.join(CERTIFY_SCENARIOS)} only.")
    for what in ("json", "report", "counterexample"):
        if getattr(args, what) is not None:
            check_output_file(getattr(args, what), what=f"--{what}")
            # before any work: an existing file is refused (the one overwrite policy)
            refuse_existing([getattr(args, what)], what=f"--{what}", overwrite=args.overwrite)
    ck = load_checkpoint(resolve_model(args.model))
    if ck.config.preset != "gain":
        raise CertifyError(f"--model {args.model} is a {ck.config.preset!r} model; certify "
                           "bounds the 'gain' preset (MLP branch) only.")
    net = NetworkKernels(ck.model, on_ood="count", backend="numpy", name=str(args.model))
    from hyperno import SCENARIOS

    plant = SCENARIOS[args.scenario]().plant
    lam, mu = ck.grid.get("lam", plant.lam), ck.grid.get("mu", plant.mu)
    if not (np.isclose(lam, plant.lam) and np.isclose(mu, plant.mu)):
        raise CertifyError(f"--model {args.model} was trained with lam = {lam:g}, mu = {mu:g}; "
                           f"{args.scenario} has lam = {plant.lam:g}, mu = {plant.mu:g}.")
    note = _family_note(net, args)
    N = net.N
    try:
        stability_margin(plant, N, discrete=False)
    except UnstableLoopError as exc:
        raise CLIError(f"{args.scenario} on the model's grid N = {N}: {exc}") from exc
    eps, eps_src = _epsilon0(args)
    with progress(f"certifying {args.model} over the {args.scenario} box (cells: "
                  f"{args.budget:g} s budget)"):
        cert = certify_network(net, box=dict(PAPER_BOX), samples=args.samples,
                               starts=args.starts, cells=tuple(args.cells),
                               budget=args.budget, seed=args.seed, epsilon0_log10=eps,
                               epsilon0=eps_src, gradient_steps=args.gradient_steps)
    if note is not None:
        cert.notes.append(note)
        print(f"note: {note}")
    print(cert.summary())
    for s in cert.statements():
        print(f"  - {s}")
    for n in cert.notes:
        if n != note:  # printed above
            print(f"note: {n}")
    if cert.counterexample is not None:
        path = args.counterexample or Path(args.model).with_suffix(".counterexample.json")
        check_output_file(path, what="the counterexample")
        _write(path, strict_json(cert.counterexample))
        ce = cert.counterexample
        print(f"counterexample at {ce['point']}: ||e|| = {ce['error_norm']:.4g} >= delta_c = "
              f"{ce['delta_c']:.4g}; the loop with the network's gains there is "
              + ("stable (the small-gain certificate fails, not the loop)"
                 if ce["network_loop_stable"] else "UNSTABLE") + f"; wrote {path}")
    if args.json is not None:
        _write(args.json, strict_json(cert.to_dict()))
    if args.report is not None:
        _write(args.report, cert.report())
    return {"certified": 0, "refuted": EXIT_REFUTED, "undecided": EXIT_UNDECIDED}[cert.verdict]


def _epsilon0(args: argparse.Namespace) -> tuple[float | None, dict]:
    """Theorem 3's epsilon_0 (log10) and where it came from: ``--bounds-json``, skipped with
    ``--no-epsilon0``, else computed by ``hyperno bounds``' code (cached)."""

    from hyperno.verify.margin._certify import CertifyError, best_epsilon0

    from ._bounds import epsilon0_report

    if args.bounds_json is not None:
        try:
            data = json.loads(args.bounds_json.read_text())
        except (OSError, ValueError) as exc:
            raise CertifyError(f"--bounds-json {args.bounds_json}: cannot be read as the JSON "
                               f"of 'hyperno bounds --json' ({exc}).") from exc
        best = best_epsilon0(data.get("epsilon0"))
        src = {"source": f"--bounds-json {args.bounds_json}"}
    elif args.no_epsilon0:
        return None, {"source": "skipped (--no-epsilon0)"}
    else:
        rep = epsilon0_report(args.scenario)
        best = best_epsilon0(rep["epsilon0"])
        src = {"source": "hyperno bounds' code, upper estimates" + (" (cached)" if rep["cached"]
                                                                   else ""),
               "seconds": rep["seconds"]}
    if best is None:
        src["source"] += ": no epsilon_0 (the upper estimates certify none)"
        return None, src
    src["young_weight"] = best[1]
    return best[0], src


def _family_note(net, args: argparse.Namespace) -> str | None:
    """Refuse a model whose training ranges miss the box's coefficient ranges entirely (another
    family); a note when the box leaves them in part (the gains there are extrapolated)."""
    import numpy as np

    from hyperno.verify import PAPER_BOX
    from hyperno.verify.margin._certify import CertifyError, paper_coefficient_ranges

    names = tuple(PAPER_BOX)
    lo = np.array([PAPER_BOX[k][0] for k in names])
    hi = np.array([PAPER_BOX[k][1] for k in names])
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, np.arange(net.N + 1) / net.N)
    overlap = np.minimum(c_hi, net._hi) - np.maximum(c_lo, net._lo)  # (4, N+1)
    width = np.maximum(c_hi - c_lo, 1e-12)
    frac = np.clip(overlap / width, 0, 1)
    r_over = (min(hi[4], net._r_hi) - max(lo[4], net._r_lo)) / (hi[4] - lo[4])
    if frac.mean() < 0.5 or r_over <= 0:
        raise CertifyError(f"--model {args.model} was not trained on the {args.scenario} family:"
                           f" its training ranges cover {100 * frac.mean():.0f} % of the box's "
                           f"coefficient ranges and r in [{net._r_lo:.3g}, {net._r_hi:.3g}] "
                           f"(the box: r in [{lo[4]:g}, {hi[4]:g}]).")
    if frac.min() < 1 or r_over < 1:
        return (f"the box leaves the model's training ranges in part (coefficient coverage "
                f"{100 * frac.mean():.0f} % on average, r coverage {100 * min(r_over, 1):.0f} "
                "%): its gains there are extrapolated")
    return None


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically, creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
