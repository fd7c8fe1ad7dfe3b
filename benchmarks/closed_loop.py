"""Closed-loop benchmark: the cost of an adaptive run and of each part of a time step.

``python benchmarks/closed_loop.py`` runs the three cases of issue 3 (kernels recomputed by the
compiled solver at every step); ``--smoke`` runs short versions for CI. ``--reference DIR``
compares this tree with the package installed in ``DIR`` (``pip install --no-deps --target DIR
<old checkout>``): each case runs in fresh interpreters, old and new alternately ``--repeat``
times, and the best totals and their ratio are printed. The split into plant,
identifier, update, kernel and control is measured inside the real loop. Each case is run once to
warm the compiled-kernel cache, then timed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from datetime import date

from hyperno import SCENARIOS, AdaptiveBackstepping, simulate, simulate_arz

PARTS = ("plant", "identifier", "update", "kernel", "control")


def run_2x2(N: int, T: float) -> dict:
    sc = SCENARIOS["paper-2x2"]()
    ctrl = AdaptiveBackstepping(options=sc.adaptation)
    kw = dict(T=T, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, record_every=100)
    simulate(sc.plant, ctrl, **{**kw, "T": 10 * sc.dt})  # compile / load kernels
    tm: dict = {}
    simulate(sc.plant, ctrl, **kw, timings=tm)
    tm["steps"] = round(T / sc.dt)
    return tm


def run_arz(N: int, T: float) -> dict:
    sc = SCENARIOS["paper-arz"]()
    ctrl = AdaptiveBackstepping(options=sc.adaptation)
    kw = dict(dt=sc.dt, N=N, rho0=sc.rho0, v0=sc.v0, record_every=100)
    simulate_arz(sc.arz, ctrl, T=10 * sc.dt, **kw)
    tm: dict = {}
    simulate_arz(sc.arz, ctrl, T=T, **kw, timings=tm)
    tm["steps"] = round(T / sc.dt)
    return tm


def _cases(smoke: bool) -> list:
    T2, Ta = (0.5, 10.0) if smoke else (10.0, 300.0)
    return [
        ("paper-2x2 adaptive, dx = 0.05", lambda: run_2x2(20, T2), 1.0),
        ("paper-2x2 adaptive, dx = 0.01", lambda: run_2x2(100, T2), 10.0),
        ("paper-arz adaptive, 100 cells", lambda: run_arz(100, Ta), 10.0),
    ]


def compare(reference: str, smoke: bool, repeat: int) -> None:
    """Old (``reference``) against new, alternately in fresh interpreters; best totals."""
    names = [c[0] for c in _cases(smoke)]
    best: dict = {(side, i): float("inf") for side in ("old", "new") for i in range(len(names))}
    for _ in range(repeat):
        for i in range(len(names)):
            for side in ("old", "new"):
                env = dict(os.environ)
                if side == "old":
                    env["PYTHONPATH"] = reference
                cmd = [sys.executable, __file__, "--case", str(i)] + (["--smoke"] if smoke else [])
                out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True,
                                     cwd=os.path.dirname(reference) or None).stdout
                best[side, i] = min(best[side, i], json.loads(out.splitlines()[-1])["total"])
    print(f"# closed-loop benchmark, old ({reference}) vs new, best of {repeat} alternating runs, "
          f"{date.today()}" + (" (smoke)" if smoke else ""))
    print("| case | old total s | new total s | new / old |")
    print("|---|---|---|---|")
    for i, name in enumerate(names):
        o, n = best["old", i], best["new", i]
        print(f"| {name} | {o:.3f} | {n:.3f} | {n / o:.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--reference", metavar="DIR",
                    help="site directory of the installation to compare with")
    ap.add_argument("--repeat", type=int, default=3, help="alternating runs with --reference")
    ap.add_argument("--case", type=int, help=argparse.SUPPRESS)  # one case, JSON (internal)
    args = ap.parse_args()
    if args.reference:
        compare(os.path.abspath(args.reference), args.smoke, args.repeat)
        return
    cases = _cases(args.smoke)
    if args.case is not None:
        print(json.dumps(cases[args.case][1]()))
        return
    print(f"# closed-loop benchmark, {date.today()}, {platform.processor() or platform.machine()}"
          f", CPython {platform.python_version()}" + (" (smoke)" if args.smoke else ""))
    print("| case | steps | total s | target s | " + " | ".join(f"{p} us/step" for p in PARTS)
          + " | other us/step |")
    print("|---|---|---|---|" + "---|" * (len(PARTS) + 1))
    for name, fn, target in cases:
        tm = fn()
        steps = tm["steps"]
        parts = [1e6 * tm.get(p, 0.0) / steps for p in PARTS]
        other = 1e6 * (tm["total"] - sum(tm.get(p, 0.0) for p in PARTS)) / steps
        verdict = "" if args.smoke else (" (met)" if tm["total"] <= target else " (MISSED)")
        print(f"| {name} | {steps} | {tm['total']:.3f}{verdict} | {target:g} | "
              + " | ".join(f"{p:.1f}" for p in parts) + f" | {other:.1f} |")


if __name__ == "__main__":
    main()
