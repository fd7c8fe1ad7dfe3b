"""ARZ finite-volume schemes side by side: accuracy on paper-arz and the cost of a step.

``python benchmarks/arz_schemes.py`` prints, for each scheme of ``ARZ_SCHEMES``:

* open loop on the ``paper-arz`` configuration: the relative deviation from (rho*, v*) at
  t = 30 s at 100, 400 and 1600 cells, and the error at 100 and 400 cells against the same
  scheme's 1600-cell run and against MUSCL's (in the deviation norm, as a fraction of the
  1600-cell deviation: issue 9 gives Rusanov's 0.30 and 0.08);
* the same under a simple feedback ``U = k (w(L) - w*)`` of the last cell's ``w`` (k = 0.25,
  which speeds the decay from -0.011 to about -0.019 1/s);
* the late decay rate, open loop and with the feedback (fit of log deviation over
  300 s <= t <= 600 s, 100 and 400 cells), beside the root of the open loop's characteristic
  equation (ERRATA item 10);
* the cost of one step at 100 and 400 cells (the two schemes alternating, best of 15 runs of
  50 steps, and the median of the paired ratios) and of the 30 s run.

Time steps: each scheme at a fixed CFL number on every grid, Rusanov at the scenario's
dt = 0.2 s per 100 cells (CFL 0.77, limit 1) and MUSCL at dt = 0.1 s per 100 cells (CFL 0.39,
limit 1/2). ``--smoke`` runs a small version (25/50 cells against 200, T = 10 s) in seconds.
The loop here calls ``arz_fv_step`` directly (no identifier, no measurement map).
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable
from datetime import date

import numpy as np

from hyperno import SCENARIOS
from hyperno.discretize import ARZ_SCHEMES, arz_fv_step, relative_deviation
from hyperno.symbolic import ARZ

DT_PER_100_CELLS = {"rusanov": 0.2, "muscl": 0.1}
GAIN = 0.25


def initial(sc, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell averages (6-point Gauss) of the scenario's rho0 and y0 = rho0 (v0 + p(rho0))."""
    a = sc.arz
    gx, gw = np.polynomial.legendre.leggauss(6)
    s = (np.arange(N)[:, None] + 0.5 * (gx + 1)[None, :]) / N

    def avg(f):
        return (f(s) * gw).sum(axis=1) / 2

    rho = avg(sc.rho0)
    y = avg(lambda z: sc.rho0(z) * (sc.v0(z) + a.p(sc.rho0(z))))
    return rho, y, y / rho - a.p(rho)


def march(a: ARZ, state, scheme: str, T: float, feedback: Callable | None,
          record_every: float = 0.0):
    """Run to T; returns the final (rho, y, v), the recorded (t, deviation) and CPU s per step."""
    rho, y, v = state
    N = rho.size
    dt = DT_PER_100_CELLS[scheme] * 100 / N
    n = round(T / dt)
    every = max(1, round(record_every / dt)) if record_every else n
    w_star = a.v_star + a.p_star
    rec = []
    t0 = time.process_time()  # CPU time: the host is shared
    for k in range(n):
        U = 0.0 if feedback is None else feedback(y[-1] / rho[-1] - w_star)
        rho, y, v = arz_fv_step(a, rho, y, v, U, dt, a.length / N, scheme=scheme, t=k * dt)
        if (k + 1) % every == 0:
            rec.append(((k + 1) * dt, relative_deviation(a, rho, v)))
    return (rho, y, v), np.array(rec), (time.process_time() - t0) / n


def error(a: ARZ, coarse, fine) -> float:
    """The deviation norm of coarse minus the fine run averaged onto the coarse cells."""
    f = fine[0].size // coarse[0].size
    return float(relative_deviation(a, a.rho_star + coarse[0] - fine[0].reshape(-1, f).mean(1),
                                    a.v_star + coarse[2] - fine[2].reshape(-1, f).mean(1)))


def accuracy_table(sc, grids: tuple[int, ...], T: float, feedback) -> None:
    a = sc.arz
    fine = {s: march(a, initial(sc, grids[-1]), s, T, feedback)[0] for s in ARZ_SCHEMES}
    d_ref = {s: relative_deviation(a, fine[s][0], fine[s][2]) for s in ARZ_SCHEMES}
    print(f"| scheme | cells | deviation at {T:g} s | error / deviation, own {grids[-1]} "
          f"| error / deviation, MUSCL {grids[-1]} |")
    print("|---|---|---|---|---|")
    for s in ARZ_SCHEMES:
        for N in grids:
            end = fine[s] if N == grids[-1] else march(a, initial(sc, N), s, T, feedback)[0]
            dev = relative_deviation(a, end[0], end[2])
            own = "-" if N == grids[-1] else f"{error(a, end, fine[s]) / d_ref[s]:.4f}"
            cross = ("-" if N == grids[-1] and s == "muscl"
                     else f"{error(a, end, fine['muscl']) / d_ref['muscl']:.4f}")
            print(f"| {s} | {N} | {dev:.5f} | {own} | {cross} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a small version that runs in seconds")
    args = ap.parse_args()
    sc = SCENARIOS["paper-arz"]()
    a = sc.arz
    grids, T, T_late = ((25, 50, 200), 10.0, 120.0) if args.smoke else ((100, 400, 1600), 30.0,
                                                                          600.0)
    print(f"# ARZ schemes, {date.today()}, {platform.processor() or platform.machine()}, "
          f"CPython {platform.python_version()}" + (" (smoke)" if args.smoke else ""))
    print("\n## open loop")
    accuracy_table(sc, grids, T, None)
    print(f"\n## feedback U = {GAIN:g} (w(L) - w*)")
    accuracy_table(sc, grids, T, lambda dw: GAIN * dw)

    print(f"\n## late decay rate, fit over {T_late / 2:g} s <= t <= {T_late:g} s "
          "(the open loop's characteristic root, ERRATA item 10, is -0.01111 1/s; "
          "tests/test_arz_schemes.py checks both schemes against it)")
    print("| scheme | loop | cells | rate 1/s |")
    print("|---|---|---|---|")
    for s in ARZ_SCHEMES:
        for name, fb in (("open", None), (f"U = {GAIN:g} (w(L) - w*)", lambda dw: GAIN * dw)):
            for N in grids[:2]:
                _, rec, _ = march(a, initial(sc, N), s, T_late, fb, record_every=5.0)
                late = rec[:, 0] >= T_late / 2
                rate = np.polyfit(rec[late, 0], np.log(rec[late, 1]), 1)[0]
                print(f"| {s} | {name} | {N} | {rate:.5f} |")

    print("\n## cost, CPU time (the schemes alternate, 15 pairs of 50-step runs)")
    print(f"| scheme | cells | dt s | us per step (best) | MUSCL / Rusanov (median of pairs) "
          f"| s per {T:g} s run (best) |")
    print("|---|---|---|---|---|---|")
    for N in grids[:2]:
        best = {s: np.inf for s in ARZ_SCHEMES}
        ratios = []
        for _ in range(15):
            per = {s: march(a, initial(sc, N), s, 50 * DT_PER_100_CELLS[s] * 100 / N, None)[2]
                   for s in ARZ_SCHEMES}
            ratios.append(per["muscl"] / per["rusanov"])
            best = {s: min(best[s], per[s]) for s in ARZ_SCHEMES}
        for s in ARZ_SCHEMES:
            dt = DT_PER_100_CELLS[s] * 100 / N
            ratio = f"{np.median(ratios):.2f}" if s == "muscl" else "1"
            print(f"| {s} | {N} | {dt:.4g} | {1e6 * best[s]:.1f} | {ratio} | "
                  f"{best[s] * round(T / dt):.3f} |")


if __name__ == "__main__":
    main()
