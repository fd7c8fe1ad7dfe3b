"""The adaptive loop against gain error (issue 19, section 4): the empirical adaptive margin
and the run-time monitor's record and overhead.

``python benchmarks/margin_adaptive.py`` (paper-2x2 plant, N = 20, dt = 0.01, T = 20 s):

1. the largest constant gain error (added to the exact gains at every estimate) under which the
   adaptive loop still converges, by bisection on its norm, for the worst direction of the true
   plant's frozen margin and for random directions; "converges": the state norm at T, relative
   to its initial value, is at most 3 times that of the exact adaptive loop (and below 1).
   Printed beside delta_c of the true plant (frozen parameters).
2. with ``--model CKPT`` (a gain network on N = 20): the network's adaptive run with
   ``MonitoredKernels(every=10)`` against the plain network run (CPU time, interleaved, best of
   repetitions) and the monitor's record.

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


def run(provider, T: float) -> float:
    ctrl = hyperno.AdaptiveBackstepping(provider=provider, options=SC.adaptation)
    try:
        res = hyperno.simulate(SC.plant, ctrl, T=T, dt=DT, N=N, u0=SC.u0, m0=SC.m0,
                               record_every=int(round(T / DT)))
    except hyperno.SimulationBlowUp:
        return np.inf
    nrm = res.norm()
    return float(nrm[-1] / nrm[0])


def largest_converging(direction: np.ndarray, T: float, steps: int, hi: float,
                       ref: float) -> float:
    unit = direction / np.sqrt(np.sum(direction ** 2) / N)
    lo = 0.0
    ok = lambda s: run(Offset(s * unit), T) <= min(3 * ref, 1.0)  # noqa: E731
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
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args()
    if args.smoke:
        args.T, args.steps, args.random, args.model = 4.0, 3, 1, None
    m = stability_margin(SC.plant, N, discrete=False)
    print(f"true plant, frozen: {m}")
    ref = run(None, args.T)
    print(f"exact adaptive loop: norm(T)/norm(0) = {ref:.3g} (T = {args.T:g})")
    t = time.perf_counter()
    worst = np.concatenate(m.worst)
    out = {"worst": largest_converging(worst, args.T, args.steps, 4.0, ref)}
    rng = np.random.default_rng(0)
    for k in range(args.random):
        out[f"random {k}"] = largest_converging(rng.normal(size=2 * N + 2), args.T,
                                                args.steps, 4.0, ref)
    for k, v in out.items():
        print(f"largest converging error, {k} direction: ||e|| = {v:.4g} "
              f"({v / m.delta_c:.3g} x delta_c, {100 * v / m.gain_norm:.3g} % of ||k||)")
    print(f"({time.perf_counter() - t:.0f} s)")
    if args.model is None:
        return
    import torch

    from hyperno.learn._provider import NetworkKernels

    torch.set_num_threads(1)
    net = NetworkKernels.from_checkpoint(args.model, on_ood="count", backend="numpy")
    plain, mon_t = [], []
    for _ in range(args.reps):
        c0 = time.process_time()
        run(net, args.T)
        plain.append(time.process_time() - c0)
        mon = MonitoredKernels(net, every=10, fraction=0.5, margin_every=10)
        c0 = time.process_time()
        run(mon, args.T)
        mon_t.append(time.process_time() - c0)
    print(f"network run {min(plain):.2f} s CPU, monitored (every=10, margin_every=10) "
          f"{min(mon_t):.2f} s: overhead {100 * (min(mon_t) / min(plain) - 1):.0f} %")
    print(mon.summary())


if __name__ == "__main__":
    main()
