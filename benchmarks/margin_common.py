"""The common storage function over the paper's box (issue 19, section 4, second bullet).

``python benchmarks/margin_common.py`` prints three tables (cvxpy + Clarabel, the extra ``lmi``):

1. one loop (paper-2x2): ``common_margin`` against ``stability_margin``'s delta_c, the float64
   check of the returned P (largest LMI eigenvalue, lambda_min(P)) and the solve time;
2. the box: its 32 corners and centre, the hull scan of every pair's mixtures (an unstable
   mixture proves that no common P exists for any gamma), with that mixture's eigenvalue and
   rounding bound;
3. r-windows at the box's centre sigma: loops at r = 3.5 - w, 3.5, 3.5 + w, their common margin
   beside the smallest single-loop delta_c and the hull's upper bound;
4. sub-boxes r in [3.5 - w, 3.5 + w] with the full sigma box: the hull scan of their 32
   corners (where a common P is already impossible);
5. periodic switching (exact gains, no gain error) between two loops: the box's corners and
   centre, and the r-window ends at the centre sigma; growth > 0 means that no storage function
   of any form and no positive common margin exist for arbitrary variation there.

``--smoke``: N = 12, one window, no N = 40.
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from hyperno import paper_2x2_plant
from hyperno._bench import missing_extra_exit
from hyperno.verify import PAPER_BOX, stability_margin
from hyperno.verify.margin._common import (
    _require_lmi,
    bounded_real_lmi,
    common_margin,
    hull_obstruction,
    loop_set_matrices,
    switching_growth,
)


def corners() -> list[np.ndarray]:
    lo = np.array([v[0] for v in PAPER_BOX.values()])
    hi = np.array([v[1] for v in PAPER_BOX.values()])
    pts = [lo + (hi - lo) * np.array(c) for c in itertools.product((0, 1), repeat=lo.size)]
    return pts + [(lo + hi) / 2]


def plant(p: np.ndarray):  # noqa: ANN201
    return paper_2x2_plant(tuple(p[:4]), float(p[4]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40])
    ap.add_argument("--widths", type=float, nargs="+",
                    default=[0.125, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5])
    ap.add_argument("--window-N", type=int, default=20)
    ap.add_argument("--smoke", action="store_true", help="CI: N = 12, one window")
    args = ap.parse_args(argv)
    if args.smoke:
        args.sizes, args.widths, args.window_N = [12], [0.25], 12
    rc = missing_extra_exit("margin_common", _require_lmi, "CLARABEL")
    if rc is not None:  # before any table: one line, exit 2, no traceback
        return rc

    print("## one loop (paper-2x2)\n")
    print("| N | delta_c | delta_common | ratio | LMI max eig | lambda_min(P) | verified "
          "| time |")
    print("|---|---|---|---|---|---|---|---|")
    for N in args.sizes:
        d = stability_margin(paper_2x2_plant(), N, discrete=False).delta_c
        t = time.perf_counter()
        cm = common_margin([paper_2x2_plant()], N)
        t = time.perf_counter() - t
        print(f"| {N} | {d:.5f} | {cm.delta_common:.5f} | {cm.delta_common / d:.5f} "
              f"| {cm.max_eig:.2g} | {cm.min_eig_P:.2g} | {cm.verified} | {t:.2f} s |")

    print("\n## the box: 32 corners + centre, hull scan of the pairs' mixtures\n")
    print("| N | mixtures | worst mixture | eigenvalue | rounding bound | no common P | time |")
    print("|---|---|---|---|---|---|---|")
    pts = corners()
    for N in args.sizes:
        mats = loop_set_matrices([plant(p) for p in pts], N)
        t = time.perf_counter()
        h = hull_obstruction(mats, alphas=9, hinf=False)
        t = time.perf_counter() - t
        i, j = h.pair
        where = (f"{h.alpha:.2g} x {np.round(pts[i], 2).tolist()} + {1 - h.alpha:.2g} x "
                 f"{np.round(pts[j], 2).tolist()}")
        print(f"| {N} | {h.mixtures} | {where} | {h.eigenvalue.real:+.4g}"
              f"{h.eigenvalue.imag:+.4g}i | {h.rounding:.2g} | {h.proves_infeasible} "
              f"| {t:.2f} s |")

    N = args.window_N
    print(f"\n## r-windows at the centre sigma (N = {N}): r = 3.5 - w, 3.5, 3.5 + w\n")
    print("| w | min delta_c | hull bound | delta_common | ratio to min delta_c | status "
          "| LMI max eig | between the samples (21 r, sampled) | time |")
    print("|---|---|---|---|---|---|---|---|---|")
    c = np.array([(v[0] + v[1]) / 2 for v in PAPER_BOX.values()])
    for w in args.widths:
        pls = [paper_2x2_plant(tuple(c[:4]), r) for r in (3.5 - w, 3.5, 3.5 + w)]
        dmin = min(stability_margin(p, N, discrete=False).delta_c for p in pls)
        t = time.perf_counter()
        cm = common_margin(pls, N)
        t = time.perf_counter() - t
        bound = "-" if cm.hull.proves_infeasible else f"{cm.hull.delta_upper:.4f}"
        between = "-"
        if cm.verified:  # the same P at 21 r values of the window: sampled, not a proof
            fine = loop_set_matrices([paper_2x2_plant(tuple(c[:4]), r)
                                      for r in np.linspace(3.5 - w, 3.5 + w, 21)], N)
            worst = max(float(np.linalg.eigvalsh(bounded_real_lmi(
                cm.P, 1 / cm.delta_common, *m))[-1]) for m in fine)
            between = f"max eig {worst:.2g}"
        print(f"| {w:g} | {dmin:.4f} | {bound} | {cm.delta_common:.4f} "
              f"| {cm.delta_common / dmin:.3f} | {cm.status} | {cm.max_eig:.2g} | {between} "
              f"| {t:.1f} s |")

    print(f"\n## sub-boxes r in [3.5 - w, 3.5 + w] x the sigma box (N = {N}): hull scan of the "
          "32 corners\n")
    print("| w | worst mixture's eigenvalue (real part) | rounding bound | no common P | time |")
    print("|---|---|---|---|---|")
    for w in args.widths:
        sub = [np.append(p[:4], 3.5 - w if p[4] == pts[0][4] else 3.5 + w)
               for p in pts[:-1]]
        t = time.perf_counter()
        h = hull_obstruction(loop_set_matrices([plant(p) for p in sub], N), alphas=9,
                             hinf=False)
        t = time.perf_counter() - t
        print(f"| {w:g} | {h.eigenvalue.real:+.4g} | {h.rounding:.2g} | {h.proves_infeasible} "
              f"| {t:.2f} s |")

    print("\n## periodic switching between two loops (exact gains): the largest growth rate\n")
    print("| set | N | loops | pair | period | duty | rho(monodromy) | rate (1/s) | rounding "
          "| unstable | time |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    sets = [("box corners + centre", pts, args.sizes)]
    sets += [(f"r = 3.5 -/+ {w:g}, centre sigma",
              [np.append(c[:4], 3.5 - w), np.append(c[:4], 3.5 + w)], args.sizes)
             for w in args.widths]
    for name, ps, sizes in sets:
        for N in sizes:
            mats = loop_set_matrices([plant(p) for p in ps], N)
            t = time.perf_counter()
            sw = switching_growth(mats)
            t = time.perf_counter() - t
            i, j = sw.pair
            print(f"| {name} | {N} | {len(ps)} | {np.round(ps[i], 2).tolist()} / "
                  f"{np.round(ps[j], 2).tolist()} | {sw.period:g} s | {sw.duty:g} "
                  f"| {sw.rho:.4g} | {sw.rate:+.4g} | {sw.rounding:.2g} | {sw.unstable} "
                  f"| {t:.1f} s |")


    return 0


if __name__ == "__main__":
    raise SystemExit(main())
