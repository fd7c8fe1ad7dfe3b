"""ERRATA item 9, measured: growth rate of the exact-kernel closed loop.

Non-adaptive backstepping with the true parameters on the paper's 2x2 plant (lam = mu = 1,
sigma = (4, 0.9, 20.1, 10.1)) for r in {0.5, 1, 2, 3, 4}, against the grid (N = 20, 50, 100), an
actuation delay (0, 1e-3, 1e-2 s) and the plant scheme. The rate is the least-squares slope of
log ||(u, m)||_L2 over t in [3, 10] s (1/s; negative = decaying), using only norms above 1e-13.
``python benchmarks/errata9.py`` prints a markdown table (about two minutes); ``--smoke`` one row.
"""

from __future__ import annotations

import argparse
from datetime import date

import numpy as np

from hyperno import Backstepping, SimulationBlowUp, paper_2x2_plant, simulate

R_VALUES = (0.5, 1.0, 2.0, 3.0, 4.0)


def growth_rate(r: float, N: int, delay: float, scheme: str, T: float = 10.0,
                dt: float = 1e-3) -> float:
    plant = paper_2x2_plant(r=r)
    try:
        res = simulate(plant, Backstepping(), T=T, dt=dt, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                       m0=lambda x: x, scheme=scheme, delay=delay, record_every=20, blowup=1e12)
        t, nrm = res.t, res.norm()
    except SimulationBlowUp as exc:
        t, nrm = exc.result.t, exc.result.norm()
    sel = (t >= 3.0) & (nrm > 1e-13)
    if sel.sum() < 5:
        return float("nan")
    return float(np.polyfit(t[sel], np.log(nrm[sel]), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args()
    rows = [("upwind2", 20, 0.0)] if args.smoke else [
        (s, N, d) for s in ("upwind2", "upwind1") for N in (20, 50, 100) for d in (0.0, 1e-3, 1e-2)]
    print(f"# ERRATA 9 growth rates (1/s), {date.today()}")
    print("| scheme | N | delay s | " + " | ".join(f"r = {r:g}" for r in R_VALUES) + " |")
    print("|---|---|---|" + "---|" * len(R_VALUES))
    for scheme, N, delay in rows:
        rates = [growth_rate(r, N, delay, scheme) for r in R_VALUES]
        print(f"| {scheme} | {N} | {delay:g} | " + " | ".join(f"{v:+.2f}" for v in rates) + " |")


if __name__ == "__main__":
    main()
