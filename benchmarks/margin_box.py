"""The margin over the paper's (sigma, r) box and its figure over the (r, sigma_1) plane
(issue 19, section 2).

``python benchmarks/margin_box.py`` runs :func:`hyperno.verify.margin_over_box` (Latin-hypercube
sample plus local search; the result is an attained margin, an upper bound on the infimum) and
draws delta_c / ||k|| over (r, sigma_1) with sigma_2..4 at the box centre to
``benchmarks/figures/margin_r_sigma1.png``. ``--smoke``: N = 12, 6 samples, a 3 x 3 plane, no
file written.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hyperno import paper_2x2_plant
from hyperno.verify import PAPER_BOX, margin_grid, margin_over_box, stability_margin

FIGURE = Path(__file__).parent / "figures" / "margin_r_sigma1.png"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=40)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--starts", type=int, default=3)
    ap.add_argument("--plane", type=int, default=13, help="points per axis of the figure")
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args()
    if args.smoke:
        args.N, args.samples, args.starts, args.plane = 20, 6, 1, 3
    t = time.perf_counter()
    b = margin_over_box(N=args.N, samples=args.samples, starts=args.starts)
    tb = time.perf_counter() - t
    p = paper_2x2_plant(tuple(b.worst[:4]), float(b.worst[4]))
    m = stability_margin(p, args.N, discrete=False)
    print(b)
    print(f"{len(b.delta_c)} loops in {tb:.1f} s; worst point: delta_c = {m.delta_c:.4g} = "
          f"{100 * m.relative_c:.3g} % of ||k|| = {m.gain_norm:.4g}; sampled delta_c range "
          f"{b.delta_c.min():.4g} .. {b.delta_c.max():.4g}")
    r = np.linspace(*PAPER_BOX["r"], args.plane)
    s1 = np.linspace(*PAPER_BOX["sigma1"], args.plane)
    t = time.perf_counter()
    G = margin_grid(r, s1, N=args.N)
    rel = np.empty_like(G)
    for i, a in enumerate(s1):
        for j, rr in enumerate(r):
            rel[i, j] = G[i, j] / stability_margin(
                paper_2x2_plant((a, 0.9, 20.5, 10.5), rr), args.N, discrete=False).gain_norm \
                if G[i, j] > 0 else 0.0
    print(f"plane {args.plane} x {args.plane} in {time.perf_counter() - t:.1f} s: delta_c "
          f"{G.min():.4g} .. {G.max():.4g}, relative {100 * rel.min():.3g} .. "
          f"{100 * rel.max():.3g} %; along r at sigma_1 = {s1[len(s1) // 2]:.3g}: "
          + ", ".join(f"{x:.3g}" for x in G[len(s1) // 2]))
    if args.smoke:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    cs = ax.contourf(r, s1, 100 * rel, levels=14, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="delta_c / ||k||  (%)")
    ax.plot(b.worst[4], b.worst[0], "r*", ms=12, label="smallest found (box search)")
    ax.set_xlabel("r")
    ax.set_ylabel("sigma_1")
    ax.set_title(f"certified margin delta_c / ||k||, N = {args.N}, sigma_2..4 at the centre",
                 fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    FIGURE.parent.mkdir(exist_ok=True)
    fig.savefig(FIGURE, dpi=110, bbox_inches="tight")
    print(f"wrote {FIGURE}")


if __name__ == "__main__":
    main()
