"""The seed's Table 1, reproduced and extended: the cost of one kernel evaluation against dx.

At dx = 1/N for N in (20, 100, 200, 1000, 2000) (dx = 0.05, 0.01, 0.005, 0.001, 0.0005), on the
paper plant (sigma = (4, 0.9, 20.1, 10.1), r = 4, lam = mu = 1), in one run:

* the exact solver in plain numpy (``KernelSolver(..., backend="numpy").triangle``),
* the compiled exact solver, full triangle (``KernelSolver.triangle``) and gains only
  (``KernelSolver.gain``, what the adaptive controller needs per step),
* the network in torch on the CPU (one thread) through the loop's own path,
  ``hyperno.learn.NetworkKernels``: ``gains(c, r)`` at batch 1 (out-of-distribution check
  included) and ``gains_batch`` at batch 1,000 (per call and per sample), for the ``gain``
  preset and, where its 2-D input fits in memory, the ``paper`` conv preset,
* the gain network as C (``network_gain_function``, the path of ``hyperno codegen --model``),
  compiled with gcc -O3 -march=native and timed by a C harness: the trained model where it has
  at most 120k multiply-adds, else the widest narrower (untrained) model that has; only up to
  ``--c-max-N`` (200: gcc took 6 and 13 minutes at N = 1000 and 2000 on the loaded VM),
* the network on a GPU with ``--device cuda`` (synchronized); without a GPU the column reads
  "not measured".

The error column: per N a small ``gain`` model (width 64, depth 3, SiLU, POD trunk; its input,
the 4 (N+1) samples and r, projected on 16 principal directions, ``input_modes``, so that a few
hundred draws suffice at N = 2000) is trained here on independent draws of the
paper family (sigma1 ~ U(3.5, 4.5), sigma2 ~ U(0.8, 1), sigma3 ~ U(20, 21), sigma4 ~ U(10, 11),
r ~ U(2, 5)), split by draw 80/20, and its held-out error is reported as the relative L2 error
of the gains, ||K_hat(1, .) - K(1, .)||_2 / ||K(1, .)||_2 over both kernels (median, max), and as
the paper's average absolute error restricted to the gains, the mean over held-out draws of
int_0^1 |Ku_hat(1, xi) - Ku(1, xi)| + |Km_hat(1, xi) - Km(1, xi)| dxi (trapezoid). At N = 20 a
small ``paper`` model is trained too and its error is the paper's own, the double integral
int_0^1 int_0^x (|Ku_hat - Ku| + |Km_hat - Km|) dxi dx over the triangle. Time per call does not
depend on the weights: rows timed on an untrained model of the same shape say so.

All times are the best of many short blocks of calls (the block no other process preempted, on a
shared machine), torch and the C harness alike.

    python benchmarks/table1.py            # the full table (15-20 min, loaded 2-core VM)
    python benchmarks/table1.py --smoke    # seconds: N = 20 only, tiny training
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from dataclasses import dataclass, field
from datetime import date

import numpy as np
import torch

# the sibling benchmark scripts (benchmarks/ is on sys.path when this file runs)
from deeponet_c import c_time_us
from kernels import cpu_name

from hyperno import KernelSolver, paper_2x2_plant
from hyperno._bench import best_block_seconds
from hyperno.discretize import trapezoid
from hyperno.learn import (
    NetworkKernels,
    TrainOptions,
    build_model,
    fit_statistics,
    gain_errors,
    make_config,
    multiply_adds,
    network_gain_function,
    resolve_device,
    sample_paper_family,
    train,
    triangle_index,
)

SIZES = (20, 100, 200, 1000, 2000)
PLANT_R = 4.0

SEED_TABLE1 = (  # the seed's Table 1, rows in the printed order (see ERRATA item 8)
    # dx, numerical solver (s), NO (s), speedup as printed, error as printed
    (0.01, 8.221e-3, 4.38e-3, "2x", 0.024),
    (0.05, 2.432e-2, 4.42e-3, "58x", 0.031),
    (0.001, 8.701e-1, 4.513e-3, "192x", 0.037),
    (0.0005, 3.191, 4.631e-3, "689x", 0.045),
)

# the budget of the gain model trained per N: (draws, epochs); the cost of a step grows with N
BUDGET = {20: (2000, 300), 100: (2000, 300), 200: (2000, 300), 1000: (2000, 300),
          2000: (1000, 300)}
C_MAX_MULTIPLY_ADDS = 120_000
"""Largest C export compiled here: gcc's time grows with the constant-weight source (78 s at
106k multiply-adds on the loaded VM, ``benchmarks/deeponet_c.py``), and at 264k the C was
already slower than torch."""
PAPER_MAX_BYTES = 2**30
"""The ``paper`` preset is timed only where its weights plus one batch's input image and first
convolution fit in 1 GiB (this VM is shared by six sessions)."""


def timed_us(f, budget_s: float = 0.6) -> float:
    """One call of ``f`` in microseconds: the best block of calls (about 2 ms each, at least 3
    and at most 201 blocks in ``budget_s`` seconds), :func:`hyperno._bench.best_block_seconds`
    as :func:`deeponet_c.best_call_us` measures."""
    return 1e6 * best_block_seconds(f, budget=budget_s, max_blocks=201)


def fmt_s(us: float | None) -> str:
    """Microseconds as seconds in the seed's notation (``8.22e-03``); ``-`` for None."""
    return "-" if us is None or not math.isfinite(us) else f"{us * 1e-6:.3g}"


def paper_bytes(N: int, batch: int) -> int:
    """float32 bytes of the ``paper`` preset's weights and of one batch's input image (5
    channels on the (N+1)^2 grid) and first convolution (16 channels, stride 2)."""
    n1 = N + 1
    s1 = (n1 - 5) // 2 + 1
    side = (s1 - 5) // 2 + 1
    weights = 32 * side * side * 512 + 5 * 16 * 25 + 16 * 32 * 25 + 2 * 512 * 256
    return 4 * (weights + batch * (5 * n1 * n1 + 16 * s1 * s1))


def avg_abs_gain_error(pred: tuple[np.ndarray, np.ndarray], data) -> float:
    """The paper's average absolute error on the gains: mean over draws of
    int_0^1 |Ku_hat(1, xi) - Ku(1, xi)| + |Km_hat(1, xi) - Km(1, xi)| dxi."""
    dx = 1.0 / data.N
    err = np.abs(pred[0] - data.Ku1) + np.abs(pred[1] - data.Km1)
    return float(np.mean([trapezoid(e, dx) for e in err]))


def avg_abs_triangle_error(model, data) -> float:
    """The paper's average absolute error over the triangle: the mean over draws of
    int_0^1 int_0^x (|Ku_hat - Ku| + |Km_hat - Km|) dxi dx (trapezoid in xi on each row, then
    in x), for a full-kernel (``paper``) model."""
    N = data.N
    i, j = triangle_index(N)
    with torch.no_grad():
        pred = model(torch.as_tensor(data.c, dtype=torch.float32),
                     torch.as_tensor(data.r, dtype=torch.float32)).double().numpy()
    out = []
    for k in range(len(data.r)):
        e = np.zeros((N + 1, N + 1))
        e[i, j] = np.abs(pred[k, 0] - data.Ku[k, i, j]) + np.abs(pred[k, 1] - data.Km[k, i, j])
        rows = np.array([trapezoid(e[n, :n + 1], 1.0 / N) if n else 0.0 for n in range(N + 1)])
        out.append(trapezoid(rows, 1.0 / N))
    return float(np.mean(out))


@dataclass
class Row:
    """One N of the table (times in microseconds)."""

    N: int
    numpy_tri: float = math.nan
    comp_tri: float = math.nan
    comp_gain: float = math.nan
    net_b1: float = math.nan
    net_b1000: float = math.nan
    paper_b1: float | None = None
    paper_b1000: float | None = None
    c_us: float | None = None
    c_note: str = ""
    gpu_b1: float | None = None
    gpu_b1000: float | None = None
    err_median: float = math.nan
    err_max: float = math.nan
    err_abs: float = math.nan
    gain_scale: float = math.nan
    train_s: float = math.nan
    data_s: float = math.nan
    notes: list[str] = field(default_factory=list)


def gpu_times(model, c: np.ndarray, r: np.ndarray, device: torch.device) -> tuple[float, float]:
    """(batch 1, batch 1,000) us per ``model.gains`` call on ``device``, synchronized."""
    m = model.to(device).eval()
    ct = torch.as_tensor(c, dtype=torch.float32, device=device)
    rt = torch.as_tensor(r, dtype=torch.float32, device=device)

    def call(b: int):
        def f() -> None:
            with torch.no_grad():
                m.gains(ct[:b], rt[:b])
            torch.cuda.synchronize(device)
        return f

    out = timed_us(call(1)), timed_us(call(len(r)))
    model.cpu()
    return out


def run_size(N: int, args: argparse.Namespace) -> Row:
    row = Row(N=N)
    draws, epochs = (200, 3) if args.smoke else BUDGET[N]
    draws = int(draws * args.budget_scale) if not args.smoke else draws
    epochs = max(1, int(epochs * args.budget_scale)) if not args.smoke else epochs
    budget = 0.2 if args.smoke else args.time_budget
    solver = KernelSolver(1.0, 1.0, N)
    slow = KernelSolver(1.0, 1.0, N, backend="numpy")
    c = paper_2x2_plant().sample(solver.x)
    # -- the dataset (compiles the exact solver for this N once, or loads it from the cache)
    t0 = time.perf_counter()
    data = sample_paper_family(draws, N, rng=np.random.default_rng(args.seed + N))
    row.data_s = time.perf_counter() - t0
    # -- the exact solvers
    row.numpy_tri = timed_us(lambda: slow.triangle(c, PLANT_R), budget)
    row.comp_tri = timed_us(lambda: solver.triangle(c, PLANT_R), budget)
    row.comp_gain = timed_us(lambda: solver.gain(c, PLANT_R), budget)
    # -- the gain model, trained here
    modes = args.input_modes or None
    cfg = make_config("gain", N=N, width=args.width, depth=3, activation="silu",
                      input_modes=modes)
    n_train = int(round(0.8 * draws))
    opts = TrainOptions(epochs=epochs, batch_size=min(256, max(16, n_train // 8)), lr=2e-3,
                        lr_final=1e-6, seed=args.seed)
    t0 = time.perf_counter()
    tr = train(config=cfg, data=data, options=opts, progress=False)
    row.train_s = time.perf_counter() - t0
    test = tr.test_data
    e = gain_errors(tr.model, test)
    row.err_median, row.err_max = float(np.median(e)), float(e.max())
    net = NetworkKernels(tr.model, on_ood="count")
    row.err_abs = avg_abs_gain_error(net.gains_batch(test.c, test.r), test)
    row.gain_scale = float(np.mean([trapezoid(np.abs(a) + np.abs(b), 1.0 / N)
                                    for a, b in zip(test.Ku1, test.Km1, strict=True)]))
    # -- torch, the loop's path
    row.net_b1 = timed_us(lambda: net.gains(c, PLANT_R), budget)
    idx = np.arange(args.batch) % len(data.r)
    cb, rb = data.c[idx], data.r[idx]
    row.net_b1000 = timed_us(lambda: net.gains_batch(cb, rb), budget)
    if net.ood_count:
        row.notes.append(f"{net.ood_count} of {net.calls} batch-1 calls out of distribution")
    # -- the paper preset (untrained, same shape: timing only)
    for batch in (1, args.batch):
        need = paper_bytes(N, batch)
        if need > PAPER_MAX_BYTES:
            row.notes.append(f"paper preset at batch {batch}: not run, needs about "
                             f"{need / 2**30:.1f} GiB (weights {paper_bytes(N, 0) / 2**30:.2f} "
                             "GiB: its FC layer takes the flattened 2-D conv output)")
            continue
        pcfg = make_config("paper", N=N)
        small = sample_paper_family(8, N, rng=np.random.default_rng(1), full=True)
        pnet = NetworkKernels(build_model(pcfg, fit_statistics(pcfg, small)), on_ood="count")
        if batch == 1:
            row.paper_b1 = timed_us(lambda p=pnet: p.gains(c, PLANT_R), budget)
        else:
            row.paper_b1000 = timed_us(lambda p=pnet: p.gains_batch(cb, rb), budget)
        del pnet
    # -- the gain network as C: the trained model, or a narrower untrained one for timing
    model, width = tr.model, args.width
    while N <= args.c_max_N and multiply_adds(model) > C_MAX_MULTIPLY_ADDS and width > 4:
        width //= 2
        ncfg = make_config("gain", N=N, width=width, depth=3, activation="silu",
                           input_modes=modes)
        model = build_model(ncfg, fit_statistics(ncfg, data))
    if N > args.c_max_N:
        row.c_note = (f"not built: N > --c-max-N {args.c_max_N} (gcc time: 348 s at N = 1000, "
                      "784 s at N = 2000 with ~96k multiply-adds in the 2026-12-14 run)")
    elif multiply_adds(model) > C_MAX_MULTIPLY_ADDS:
        row.c_note = (f"not built: {multiply_adds(model)} multiply-adds even at width {width} "
                      f"(> {C_MAX_MULTIPLY_ADDS}; gcc time)")
    else:
        us, t_cc, size = c_time_us(network_gain_function(model, name="net"), 5 if args.smoke
                                   else 20)
        row.c_us = us
        row.c_note = (f"width {width}{'' if model is tr.model else ' (untrained, same shape)'}, "
                      f"{multiply_adds(model)} multiply-adds, gcc {t_cc:.0f} s, "
                      f"{size // 1000} kB")
    # -- GPU
    if args.device != "cpu":
        row.gpu_b1, row.gpu_b1000 = gpu_times(tr.model, cb, rb, resolve_device(args.device))
    return row


def paper_preset_error(args: argparse.Namespace) -> str:
    """Train a small ``paper`` model at N = 20 and report the paper's own error (triangle)."""
    N = 20
    draws, epochs = (100, 1) if args.smoke else (1000, 40)
    data = sample_paper_family(draws, N, rng=np.random.default_rng(args.seed), full=True)
    t0 = time.perf_counter()
    tr = train(config=make_config("paper", N=N), data=data,
               options=TrainOptions(epochs=epochs, batch_size=64, lr=1e-3, lr_final=1e-6,
                                    seed=args.seed), progress=False)
    t_train = time.perf_counter() - t0
    e = gain_errors(tr.model, tr.test_data)
    tri = avg_abs_triangle_error(tr.model, tr.test_data)
    rel = float(np.median(tr.test_errors()))
    return (f"paper preset at N = 20 ({draws} draws, {epochs} epochs, {t_train:.0f} s of "
            f"training): the paper's average absolute error over the triangle {tri:.3g}; "
            f"relative L2 over the triangle, median {rel:.2e}; gains (its last row) median "
            f"{np.median(e):.2e}, max {e.max():.2e}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="N = 20 only, tiny training, seconds")
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), choices=SIZES)
    ap.add_argument("--width", type=int, default=64, help="gain model width (depth 3)")
    ap.add_argument("--batch", type=int, default=1000, help="the large batch")
    ap.add_argument("--budget-scale", type=float, default=1.0,
                    help="scale the draws and epochs of the per-N training")
    ap.add_argument("--time-budget", type=float, default=0.6,
                    help="seconds of timing per measured call")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="also time the network on this torch "
                    "device (for example cuda), synchronized")
    ap.add_argument("--input-modes", type=int, default=16,
                    help="input_modes of the gain model (a PCA projection of its input; 0: "
                    "the raw samples)")
    ap.add_argument("--c-max-N", type=int, default=200,
                    help="build the C export only up to this N (gcc's time grows with N)")
    ap.add_argument("--skip-paper-training", action="store_true")
    args = ap.parse_args()
    if args.smoke:
        args.sizes, args.batch = [20], 100
    if args.device != "cpu":
        resolve_device(args.device)  # a clear error before any work when there is no GPU
    torch.set_num_threads(1)
    print(f"# Table 1, {date.today()}, {cpu_name()}, {platform.python_implementation()} "
          f"{platform.python_version()}, torch {torch.__version__} on 1 thread")
    rows = []
    for N in args.sizes:
        rows.append(run_size(N, args))
        r = rows[-1]
        print(f"(N = {N}: {len(r.notes)} notes; data {r.data_s:.0f} s, training "
              f"{r.train_s:.0f} s)", flush=True)
    gpu = "not measured (no GPU lent)" if args.device == "cpu" else args.device
    print(f"\nTimes in seconds per call (batch 1 unless said); GPU: {gpu}.")
    print("| dx | N | numpy triangle | compiled triangle | compiled gains | gain net torch b1 | "
          f"gain net torch b{args.batch} (per sample) | paper net torch b1 | paper net b"
          f"{args.batch} | gain net C | GPU b1 / b{args.batch} | numpy / net b1 | "
          "compiled gains / net b1 | compiled gains / C |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        gpu_cell = ("not measured" if r.gpu_b1 is None else
                    f"{fmt_s(r.gpu_b1)} / {fmt_s(r.gpu_b1000)}")
        c_ratio = "-" if r.c_us is None else f"{r.comp_gain / r.c_us:.1f}x"
        print(f"| {1 / r.N:g} | {r.N} | {fmt_s(r.numpy_tri)} | {fmt_s(r.comp_tri)} | "
              f"{fmt_s(r.comp_gain)} | {fmt_s(r.net_b1)} | {fmt_s(r.net_b1000)} "
              f"({fmt_s(r.net_b1000 / args.batch)}) | {fmt_s(r.paper_b1)} | "
              f"{fmt_s(r.paper_b1000)} | {fmt_s(r.c_us)} | {gpu_cell} | "
              f"{r.numpy_tri / r.net_b1:.0f}x | {r.comp_gain / r.net_b1:.2f}x | {c_ratio} |")
    print("\nError of the gain model trained here (held out by draw; relative L2 of K(1, .) "
          "over both kernels; the paper's average absolute error over xi at x = 1 only):")
    print("| N | draws | epochs | training s | rel. L2 median | rel. L2 max | "
          "avg abs error (x = 1) | int |Ku|+|Km| at x = 1 (scale) | C export |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        d, ep = (200, 3) if args.smoke else BUDGET[r.N]
        if not args.smoke:
            d, ep = int(d * args.budget_scale), max(1, int(ep * args.budget_scale))
        print(f"| {r.N} | {d} | {ep} | {r.train_s:.0f} | {r.err_median:.2e} | "
              f"{r.err_max:.2e} | {r.err_abs:.3g} | {r.gain_scale:.3g} | {r.c_note} |")
    for r in rows:
        for note in r.notes:
            print(f"N = {r.N}: {note}")
    if not args.skip_paper_training:
        print(paper_preset_error(args))
    print("\nThe seed's Table 1 (rows in its printed order; it has no dx = 0.005 row):")
    print("| dx | numerical solver (s) | NO (s) | speedup (as printed) | error |")
    print("|---|---|---|---|---|")
    for dx, s_num, s_no, speed, err in SEED_TABLE1:
        print(f"| {dx:g} | {s_num:.4g} | {s_no:.4g} | {speed} (ratio {s_num / s_no:.1f}x) | "
              f"{err:g} |")
    wins = [r.N for r in rows if r.comp_gain < r.net_b1]
    loses = [r.N for r in rows if r.comp_gain >= r.net_b1]
    c_wins = [r.N for r in rows if r.c_us is not None and r.comp_gain < r.c_us]
    def at(ns: list) -> str:
        return f"at N = {', '.join(map(str, ns))}" if ns else "at none of the grids measured"

    print(f"\nIn words: the compiled exact gains beat the torch network at batch 1 {at(wins)}; "
          f"the network is faster {at(loses)}. Against the network as C the compiled exact "
          f"gains win {at(c_wins)}.")


if __name__ == "__main__":
    main()
