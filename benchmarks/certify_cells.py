"""The sound cell certificate of ``hyperno certify`` on the shipped gain model: proved fraction
within a budget and cost per cell, on sub-boxes of the paper's box at its (3.5, 0.8, 20, 10, 2)
corner and on the whole box.

    OMP_NUM_THREADS=1 python benchmarks/certify_cells.py [--widths 5 10 100] [--budget 120]
    python benchmarks/certify_cells.py --smoke      # a 1 % box, 10 s budget (CI)

Each row: the box (a fraction of each side), the verdict, the proved volume fraction, cells
examined and proved, seconds of sound cells and per cell, and the adversarial lower bound on the
worst error/margin ratio.
"""

from __future__ import annotations

import argparse
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--widths", type=float, nargs="+", default=[5.0, 10.0, 100.0],
                    help="box sides, per cent of the paper box's sides (100: the whole box)")
    ap.add_argument("--budget", type=float, default=120.0, help="seconds per box")
    ap.add_argument("--model", default="paper-2x2-gain")
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args()
    import torch

    from hyperno.learn import pretrained
    from hyperno.verify import PAPER_BOX, certify_network

    torch.set_num_threads(1)
    if args.smoke:
        args.widths, args.budget = [1.0], 10.0
    net = pretrained(args.model, on_ood="count", backend="numpy")
    names = tuple(PAPER_BOX)
    print(f"model {args.model}, N = {net.N}, budget {args.budget:g} s per box, load "
          f"{os.getloadavg()[0]:.1f}")
    print("| box (% of each side) | verdict | proved fraction | cells examined | proved leaves "
          "| sound cells s | s per cell | adversarial ratio | wall s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for w in args.widths:
        f = w / 100.0
        box = {k: (PAPER_BOX[k][0], PAPER_BOX[k][0] + f * (PAPER_BOX[k][1] - PAPER_BOX[k][0]))
               for k in names}
        full = f >= 1.0
        t0 = time.perf_counter()
        c = certify_network(net, box=box, samples=16 if full else 8, starts=2,
                            cells=(4, 2) if full else (1, 1), budget=args.budget)
        wall = time.perf_counter() - t0
        s = c.sound
        n_p = sum(x.proved for x in s.certificates)
        print(f"| {w:g} | {c.verdict} | {c.proved_fraction:.3g} | {s.evaluated} | {n_p} | "
              f"{s.seconds:.1f} | {s.seconds / max(s.evaluated, 1):.3f} | "
              f"{c.adversarial['max_ratio']:.3g} | {wall:.0f} |")
    print(f"load after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
