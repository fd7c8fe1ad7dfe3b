"""The gain network as C (``hyperno codegen --model``): per-call time of the generated C against
torch at batch 1, for several ways of writing the products, and accuracy against width.

Part 1 (forms): one ``gain`` model shape at N = 100 written four ways as a CasADi graph --
column sums with the weights as constants (what ``hyperno.learn.network_gain_function``
does), the same with the weights as dense inputs, and ``mtimes`` with constant or input
weights (CasADi's ``casadi_mtimes_dense``) -- each generated, compiled with gcc -O3
-march=native and timed by a C harness (the best of 201 short blocks of calls: on a shared
machine the minimum is the block that no other process preempted). The time does not depend
on the weights' values.

Part 2 (width): ``gain`` models of several widths (and one with a compressed input, the
``input_modes`` projection) trained on independent draws of the paper family at N = 100, split
by draw; held-out relative L2 gain error (median, max), multiply-adds, the C's time per call, and
torch's (``NetworkKernels.gains``, batch 1, one thread, OOD check included) in the same run,
timed the same way (the best of 201 blocks of 20 calls).

    python benchmarks/deeponet_c.py            # about 10-20 min on the 2-core VM
    python benchmarks/deeponet_c.py --smoke    # a minute: tiny data, 2 epochs, few repetitions
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
import torch

from hyperno._bench import best_block_seconds
from hyperno.learn import (
    INPUT_NAMES,
    NetworkKernels,
    TrainOptions,
    affine_maps,
    build_model,
    casadi_activation,
    fit_statistics,
    gain_errors,
    make_config,
    multiply_adds,
    network_gain_function,
    sample_paper_family,
    train,
)
from hyperno.symbolic import DEFAULT_FLAGS, find_compiler, generate_c


def _f64(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().double().numpy()

HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{name}.h"
static double now(void) {{ struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec; }}
int main(int argc, char **argv) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  {fn}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real **arg = malloc((sz_arg + 1) * sizeof(*arg));
  casadi_real **res = malloc((sz_res + 1) * sizeof(*res));
  casadi_int *iw = malloc((sz_iw + 1) * sizeof(*iw));
  casadi_real *w = malloc((sz_w + 1) * sizeof(*w));
  for (int i = 0; i < {fn}_n_in(); ++i) {{
    const casadi_int *sp = {fn}_sparsity_in(i);
    casadi_int n = sp[0] * sp[1];
    double *a = malloc((n + 1) * sizeof(double));
    for (casadi_int j = 0; j < n; ++j) a[j] = 0.01 * ((j * 7919) % 13 - 6);
    arg[i] = a;
  }}
  for (int i = 0; i < {fn}_n_out(); ++i) {{
    const casadi_int *sp = {fn}_sparsity_out(i);
    res[i] = malloc((sp[0] * sp[1] + 1) * sizeof(double));
  }}
  int reps = atoi(argv[1]);
  double best = 1e30;
  for (int b = 0; b < 201; ++b) {{  /* many short blocks: their minimum skips preemptions */
    double t0 = now();
    for (int r = 0; r < reps; ++r) {fn}(arg, res, iw, w, 0);
    double t = (now() - t0) / reps;
    if (t < best) best = t;
  }}
  printf("%.4f\n", 1e6 * best);
  return 0;
}}
"""


def c_time_us(f: ca.Function, reps: int) -> tuple[float, float, int]:
    """(us per call of the generated C, gcc seconds, C source bytes) of Function ``f``."""
    cc = find_compiler()
    with tempfile.TemporaryDirectory(prefix="hyperno-netc-") as tmp:
        d = Path(tmp)
        src = generate_c([f], "netlib", d, with_header=True)
        (d / "harness.c").write_text(HARNESS.format(name="netlib", fn=f.name()))
        t0 = time.perf_counter()
        subprocess.run([cc, *DEFAULT_FLAGS, str(src), str(d / "harness.c"), "-o",
                        str(d / "bench"), "-lm"], check=True, capture_output=True)
        t_cc = time.perf_counter() - t0
        out = subprocess.run([str(d / "bench"), str(reps)], check=True, capture_output=True,
                             text=True).stdout
        return float(out), t_cc, os.path.getsize(src)


def variant(model, form: str) -> ca.Function:
    """The model's gain map with the products written as ``form`` (see the module doc)."""
    if form == "columns, constant weights":
        return network_gain_function(model, name="net")
    maps, act = affine_maps(model)
    n1 = model.config.N + 1
    ins = [ca.MX.sym(s, n1) for s in INPUT_NAMES[:4]] + [ca.MX.sym("r")]
    mean = np.concatenate([_f64(model.c_mean).ravel(), _f64(model.r_stats)[:1]])
    std = np.concatenate([_f64(model.c_std).ravel(), _f64(model.r_stats)[1:2]])
    h = (ca.vertcat(*ins) - ca.DM(mean)) / ca.DM(std)
    extra = []
    for k, ((A, b), a) in enumerate(zip(maps, act, strict=True)):
        if form == "mtimes, constant weights":
            h = ca.mtimes(ca.DM(A), h) + ca.DM(b)
        else:
            Am, bm = ca.MX.sym(f"A{k}", *A.shape), ca.MX.sym(f"b{k}", len(b))
            extra += [Am, bm]
            if form == "mtimes, weights as inputs":
                h = ca.mtimes(Am, h) + bm
            else:  # columns, weights as inputs
                acc = bm
                for j, hj in enumerate(ca.vertsplit(h)):
                    acc = acc + Am[:, j] * hj
                h = acc
        if a:
            h = casadi_activation(h, model.config.activation)
    return ca.Function("net", ins + extra, [h[:n1], h[n1:]])


FORMS = ("columns, constant weights", "columns, weights as inputs", "mtimes, constant weights",
         "mtimes, weights as inputs")


def best_call_us(f, reps: int, blocks: int = 201) -> float:
    """Time of one call of ``f`` (us): the best of ``blocks`` blocks of ``reps`` calls, as the C
    harness measures (on a shared machine the median of long blocks measures the neighbours;
    :func:`hyperno._bench.best_block_seconds`)."""
    return 1e6 * best_block_seconds(f, reps=reps, blocks=blocks)


def torch_us(model, c, r, reps: int) -> float:
    """``NetworkKernels.gains`` (torch, batch 1, OOD check included), see :func:`best_call_us`."""
    p = NetworkKernels(model, on_ood="count")
    return best_call_us(lambda: p.gains(c, r), reps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--draws", type=int, default=3000)
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--widths", type=int, nargs="+", default=[16, 32, 64, 128])
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--modes", type=int, default=16, help="input_modes of the compressed row")
    ap.add_argument("--form-width", type=int, default=64)
    ap.add_argument("--skip-forms", action="store_true")
    ap.add_argument("--skip-width", action="store_true")
    args = ap.parse_args()
    if args.smoke:
        args.draws, args.epochs, args.widths = 120, 2, [16]
    reps = 5 if args.smoke else 20  # calls per block; the best of 201 blocks (C and torch)
    torch.set_num_threads(1)
    N = args.N
    print(f"torch {torch.__version__}, 1 thread; casadi {ca.__version__}; N = {N}")
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    data = sample_paper_family(args.draws, N, rng=rng)
    print(f"(dataset: {args.draws} draws in {time.perf_counter() - t0:.1f} s)")
    c0, r0 = data.c[0], float(data.r[0])
    if not args.skip_forms:
        w = 16 if args.smoke else args.form_width
        cfg = make_config("gain", N=N, width=w, depth=args.depth)
        model = build_model(cfg, fit_statistics(cfg, data))
        print(f"\nforms, width {w}, depth {args.depth}, silu, {multiply_adds(model)} "
              "multiply-adds; torch batch 1 (us): "
              f"{torch_us(model, c0, r0, reps):.1f}")
        print("| form | C us/call | gcc s | C source kB |")
        print("|---|---|---|---|")
        for form in FORMS:
            us, t_cc, size = c_time_us(variant(model, form), reps)
            print(f"| {form} | {us:.2f} | {t_cc:.1f} | {size // 1000} |", flush=True)
    if not args.skip_width:
        print("\n| width | depth | input | parameters | multiply-adds | training s | gain error "
              "median | gain error max | C us/call | torch us/call |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        runs = [(w, None) for w in args.widths] + [(args.widths[min(1, len(args.widths) - 1)],
                                                    args.modes)]
        for width, modes in runs:
            cfg = make_config("gain", N=N, width=width, depth=args.depth, input_modes=modes)
            opts = TrainOptions(epochs=args.epochs, batch_size=256, lr=2e-3, lr_final=1e-6)
            t0 = time.perf_counter()
            tr = train(config=cfg, data=data, options=opts, progress=False)
            t_train = time.perf_counter() - t0
            e = gain_errors(tr.model, tr.test_data)
            us, _, _ = c_time_us(network_gain_function(tr.model, name="net"), reps)
            n_par = sum(p.numel() for p in tr.model.parameters())
            print(f"| {width} | {args.depth} | {'samples' if modes is None else f'{modes} modes'}"
                  f" | {n_par} | {multiply_adds(tr.model)} | {t_train:.0f} | "
                  f"{np.median(e):.2e} | {e.max():.2e} | {us:.2f} | "
                  f"{torch_us(tr.model, c0, r0, reps):.1f} |", flush=True)


if __name__ == "__main__":
    main()
