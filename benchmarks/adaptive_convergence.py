"""Self-convergence of the adaptive 2x2 loop in dt and in N (issue 8).

``python benchmarks/adaptive_convergence.py`` runs the ``paper-2x2`` scenario (its gains, bounds
and initial state) with adaptive backstepping and exact kernels, halving ``dt`` at fixed ``N`` and
doubling ``N`` at fixed ``dt``, and prints one markdown table: the state norm at t = 10 s and at
t = T, the peak norm, the final estimates (r-hat and the L2 norms of c-hat_1..4), the change
against the next finer run (max over the final c-hat_i of the L2 difference, and the relative
change of the final norm), and the observed order log2(change / next change). ``--smoke`` runs a
short horizon with three runs per sweep in a few seconds, for CI. A run that blows up is printed as
such (it would be a failure of the scheme).
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import date

import numpy as np

from hyperno import SCENARIOS, AdaptiveBackstepping, SimulationBlowUp, simulate


def run(dt: float, N: int, T: float, t_mid: float) -> dict:
    sc = SCENARIOS["paper-2x2"]()
    every = max(1, int(round(min(t_mid, 1.0) / dt)))
    t0 = time.perf_counter()
    try:
        res = simulate(sc.plant, AdaptiveBackstepping(options=sc.adaptation), T=T, dt=dt, N=N,
                       u0=sc.u0, m0=sc.m0, record_every=every)
    except SimulationBlowUp as exc:
        return {"dt": dt, "N": N, "blowup": str(exc)}
    nrm = res.norm()
    x = res.x
    c_end = res.c_hat[-1]
    return {"dt": dt, "N": N, "x": x, "c": c_end, "r": float(res.r_hat[-1]),
            "mid": float(np.interp(t_mid, res.t, nrm)), "end": float(nrm[-1]),
            "peak": float(nrm.max()), "n0": float(nrm[0]), "clips": res.clips,
            "seconds": time.perf_counter() - t0}


def c_change(a: dict, b: dict) -> float:
    """max_i ||c_hat_i(a) - c_hat_i(b)||_L2, b interpolated to a's grid."""
    diffs = []
    for i in range(4):
        cb = np.interp(a["x"], b["x"], b["c"][i])
        diffs.append(np.sqrt(np.trapezoid((a["c"][i] - cb) ** 2, a["x"])))
    return float(max(diffs))


def table(runs: list[dict], label: str) -> list[str]:
    lines = []
    for k, a in enumerate(runs):
        if "blowup" in a:
            lines.append(f"| {label} | {a['dt']:g} | {a['N']} | blew up: {a['blowup']} |"
                         + " |" * 10)
            continue
        b = runs[k + 1] if k + 1 < len(runs) and "blowup" not in runs[k + 1] else None
        dc = c_change(a, b) if b else float("nan")
        dn = abs(a["end"] - b["end"]) / b["end"] if b else float("nan")
        c2 = runs[k + 2] if k + 2 < len(runs) and b and "blowup" not in runs[k + 2] else None
        order = np.log2(dc / c_change(b, c2)) if c2 else float("nan")
        cl2 = " / ".join(f"{np.sqrt(np.trapezoid(a['c'][i] ** 2, a['x'])):.4f}"
                         for i in range(4))
        lines.append(
            f"| {label} | {a['dt']:g} | {a['N']} | {a['mid']:.4g} | {a['end']:.4g} | "
            f"{a['peak']:.3g} | {a['r']:.5f} | {cl2} | "
            + ("-" if b is None else f"{dc:.2e}") + " | "
            + ("-" if b is None else f"{dn:.1%}") + " | "
            + ("-" if not np.isfinite(order) else f"{order:.2f}") + " | "
            f"{a['clips'].crossings} / {a['clips'].violations} | {a['seconds']:.1f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args()
    sc = SCENARIOS["paper-2x2"]()
    if args.smoke:
        T, t_mid = 1.0, 0.5
        sweeps = [("dt", (0.02, 0.01, 0.005), (20,)), ("N", (0.01,), (10, 20, 40))]
    else:
        T, t_mid = sc.T, 10.0
        sweeps = [("dt", (0.02, 0.01, 0.005, 0.0025, 0.00125), (20,)),
                  ("dt", (0.005, 0.0025, 0.00125, 0.000625), (sc.N,)),
                  ("N", (0.0025,), (20, 40, 80, 160))]
    print(f"# adaptive convergence, {date.today()}, "
          f"{platform.processor() or platform.machine()}, CPython {platform.python_version()}"
          + (" (smoke)" if args.smoke else ""))
    print(f"paper-2x2, adaptive, scheme upwind2, T = {T:g} s; scenario default dt = {sc.dt:g}, "
          f"N = {sc.N}")
    print()
    print(f"| sweep | dt | N | norm(t = {t_mid:g}) | norm(T) | peak | r-hat(T) | "
          "||c-hat_i(T)|| (i = 1..4) | c-hat change to next | norm(T) change to next | "
          "order | clips crossings / violations | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    everything = []
    for label, dts, Ns in sweeps:
        runs = [run(dt, N, T, t_mid) for dt in dts for N in Ns]
        everything += runs
        for line in table(runs, label):
            print(line, flush=True)
    bad = [r for r in everything if "blowup" in r or r["clips"].violations]
    if bad:
        raise SystemExit(f"{len(bad)} run(s) blew up or needed the clip to project")


if __name__ == "__main__":
    main()
