"""The adaptive loop against gain error (issue 19, section 4): the empirical adaptive margin
and the run-time monitor's record and overhead.

``python benchmarks/margin_adaptive.py`` (paper-2x2 plant, N = 20, dt = 0.01, T = 20 s):

1. the largest constant gain error (added to the exact gains at every estimate) under which the
   adaptive loop still converges, by bisection on its norm, for the worst direction of the true
   plant's frozen margin and for random directions; "converges": the state norm at T is below
   1e-2 of its initial value and falls over the last quarter of the run (the exact loop: about
   1e-4). Printed beside delta_c of the true plant (frozen parameters).
2. the monitor's overhead: the adaptive run with a provider of exact gains + an error of norm
   1e-3 (a stand-in for a good network: one exact solve per call, the cost of a small network
   call), plain and wrapped in ``MonitoredKernels(every=10, margin_every=M)`` (CPU time, best of
   repetitions), for M = 1, 10, 50, and M = 50 with a refresh when the estimates moved by 5 %.
3. with ``--model CKPT`` (a gain network on N = 20): its adaptive run plain and monitored, and
   the monitor's record.

``--smoke``: T = 4 s, 3 bisection steps, one random direction, no network.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import hyperno
from hyperno.verify import MonitoredKernels, stability_margin

N, DT = 20, 0.01
SC = hyperno.SCENARIOS["paper-2x2"]()


class Offset:
    """Exact gains plus the fixed node error ``e`` (shape (2N+2,))."""

    def __init__(self, e: np.ndarray) -> None:
        self.N = N
        self.exact = hyperno.ExactKernels.for_grid(1.0, 1.0, N)
        self.e = e

    def gains(self, c, r):
        k = np.concatenate(self.exact.gains(c, r)) + self.e
        return k[:N + 1], k[N + 1:]


def run(provider, T: float) -> tuple[float, bool]:
    """``(norm(T) / norm(0), converged)``."""
    ctrl = hyperno.AdaptiveBackstepping(provider=provider, options=SC.adaptation)
    steps = int(round(T / DT))
    try:
        res = hyperno.simulate(SC.plant, ctrl, T=T, dt=DT, N=N, u0=SC.u0, m0=SC.m0,
                               record_every=steps // 4)
    except hyperno.SimulationBlowUp:
        return np.inf, False
    nrm = res.norm()
    ratio = float(nrm[-1] / nrm[0])
    return ratio, bool(ratio < 1e-2 and nrm[-1] < nrm[-2])


def largest_converging(direction: np.ndarray, T: float, steps: int, hi: float) -> float:
    unit = direction / np.sqrt(np.sum(direction ** 2) / N)
    lo = 0.0
    ok = lambda s: run(Offset(s * unit), T)[1]  # noqa: E731
    if ok(hi):
        return hi
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--steps", type=int, default=7)
    ap.add_argument("--random", type=int, default=3)
    ap.add_argument("--model", default=None)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--no-search", action="store_true", help="skip part 1 (the bisections)")
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args()
    if args.smoke:
        args.T, args.steps, args.random, args.model = 4.0, 3, 1, None
    m = stability_margin(SC.plant, N, discrete=False)
    print(f"true plant, frozen: {m}")
    ref = run(None, args.T)
    print(f"exact adaptive loop: norm(T)/norm(0) = {ref[0]:.3g}, converged {ref[1]} "
          f"(T = {args.T:g})")
    t = time.perf_counter()
    if args.no_search:
        args.random = -1
    worst = np.concatenate(m.worst)
    out = {} if args.no_search else {"worst": largest_converging(worst, args.T, args.steps, 4.0)}
    rng = np.random.default_rng(0)
    for k in range(max(args.random, 0)):
        out[f"random {k}"] = largest_converging(rng.normal(size=2 * N + 2), args.T,
                                                args.steps, 4.0)
    for k, v in out.items():
        print(f"largest converging error, {k} direction: ||e|| = {v:.4g} "
              f"({v / m.delta_c:.3g} x delta_c, {100 * v / m.gain_norm:.3g} % of ||k||)")
    print(f"({time.perf_counter() - t:.0f} s)")
    e = np.cos(np.arange(2 * N + 2) * 0.7)
    good = Offset(1e-3 * e / np.sqrt(np.sum(e ** 2) / N))
    times: dict = {}
    mons = {}
    for _ in range(args.reps):
        for key in ("plain", 1, 10, 50, "travel"):
            if key == "plain":
                prov = good
            elif key == "travel":
                prov = MonitoredKernels(good, every=10, fraction=0.5, margin_every=50,
                                        margin_travel=0.05)
            else:
                prov = MonitoredKernels(good, every=10, fraction=0.5, margin_every=key)
            c0 = time.process_time()
            run(prov, args.T)
            times[key] = min(times.get(key, np.inf), time.process_time() - c0)
            mons[key] = prov
    for key in (1, 10, 50, "travel"):
        over = 100 * (times[key] / times["plain"] - 1)
        what = "50, margin_travel=0.05" if key == "travel" else key
        print(f"monitor every=10, margin_every={what}: {times[key]:.2f} s CPU against "
              f"{times['plain']:.2f} s plain: overhead {over:.0f} %; {mons[key].summary()}")
    if args.model is None:
        return
    import torch

    from hyperno.learn._provider import NetworkKernels

    torch.set_num_threads(1)
    net = NetworkKernels.from_checkpoint(args.model, on_ood="count", backend="numpy")
    plain = run(net, args.T)
    mon = MonitoredKernels(net, every=10, fraction=0.5, margin_every=10)
    watched = run(mon, args.T)
    print(f"network {args.model}: norm(T)/norm(0) {plain[0]:.3g} (converged {plain[1]}); "
          f"monitored {watched[0]:.3g} (converged {watched[1]}); {mon.summary()}")


if __name__ == "__main__":
    main()
