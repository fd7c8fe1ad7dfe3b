"""Cost and values of ``hyperno.verify.stability_margin`` (issue 19, section 1).

``python benchmarks/margin.py`` prints, for the paper's 2x2 plant, per grid: the semi-discrete
margin's wall time (best of repetitions, the exact gains' compile excluded: it is cached on disk
and loaded once before timing), the time with the simulated one-step map's margin added, the
margins delta_c / delta_r, their fractions of ||k||, the simulated map's delta_c and its gap, and
whether the Hamiltonian certificates passed. Targets: <= 50 ms at N = 20, <= 0.5 s at N = 100
(semi-discrete). ``--smoke``: N = 10, 20, one repetition.
"""

from __future__ import annotations

import argparse
import time

from hyperno import paper_2x2_plant
from hyperno.verify import stability_margin


def best(fn, reps: int) -> float:
    out = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 80, 100, 160])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--smoke", action="store_true", help="CI: N = 10, 20, one repetition")
    args = ap.parse_args()
    if args.smoke:
        args.sizes, args.reps = [10, 20], 1
    plant = paper_2x2_plant()
    print("| N | semi-discrete | + simulated map | ratio | delta_c | delta_r | delta_c/||k|| "
          "| delta_r/||k|| | omega_peak | simulated delta_c (gap) | certified |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for N in args.sizes:
        stability_margin(plant, N, discrete=False)  # compile / load the kernel solver
        t0 = best(lambda N=N: stability_margin(plant, N, discrete=False), args.reps)
        t1 = best(lambda N=N: stability_margin(plant, N), max(1, args.reps // 2))
        m = stability_margin(plant, N)
        d = m.discrete
        print(f"| {N} | {t0 * 1e3:.1f} ms | {t1 * 1e3:.1f} ms | {t1 / t0:.1f}x "
              f"| {m.delta_c:.4f} | {m.delta_r:.4f} | {100 * m.relative_c:.2f} % "
              f"| {100 * m.relative_r:.2f} % | {m.omega_peak:.3g} "
              f"| {d.delta_c:.4f} ({100 * m.discrete_gap:+.1f} %, dt = {d.dt:g}) "
              f"| {m.certified} / {d.certified} |")


if __name__ == "__main__":
    main()
