"""Set (b), the theorem's set: held-out gain error of the ``scaled`` preset against the plain
``gain`` preset trained on the same draws, what it cost, and one gain evaluation in the loop.

Draws independent samples of set (b) at N = 20 (``TheoremSet``: smooth Chebyshev coefficients
of degree 12 with |c_i| <= 3 and r ~ U(-5, 5); the gain norm spans about eight orders of
magnitude), trains

- ``scaled`` (log-norm and unit shape of the gains, corrected from the exact gains on a coarse
  grid of ``--coarse-N`` intervals),
- ``scaled`` without the coarse prior (``--no-prior`` run, the factorization alone),
- ``gain`` (the plain preset: MLP branch, POD trunk, targets normalized over the set),

on the same training draws, and reports the relative L2 gain error
||K_hat(1, .) - K(1, .)|| / ||K(1, .)|| (both kernels, Euclidean norm of the grid values) on
independent test draws (another seed): median, 90th percentile and max, beside the error of the
coarse prior alone. Then times one gain evaluation as the loop calls it (``NetworkKernels.gains``,
batch 1, torch CPU) beside the compiled exact gains and the coarse solve alone.

    python benchmarks/setb.py            # the full run (about 20 min at load 6 on the 2-core VM)
    python benchmarks/setb.py --smoke    # about a minute: tiny data, 2 epochs
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from deeponet import per_call_us  # benchmarks/ is on the path when run as a script

from hyperno import KernelSolver
from hyperno.learn import (
    CoarsePrior,
    NetworkKernels,
    Trainer,
    TrainOptions,
    gain_errors,
    make_config,
    sample_theorem_set,
)

N = 20


def errors_row(name: str, e: np.ndarray, extra: str) -> str:
    return (f"| {name} | {extra} | {np.median(e):.2e} | {np.quantile(e, 0.9):.2e} | "
            f"{e.max():.2e} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny run")
    ap.add_argument("--train", type=int, default=16000, help="training draws")
    ap.add_argument("--test", type=int, default=2000, help="independent test draws")
    ap.add_argument("--epochs", type=int, default=100, help="epochs of the scaled preset")
    ap.add_argument("--gain-epochs", type=int, default=100, help="epochs of the gain preset")
    ap.add_argument("--no-prior-epochs", type=int, default=100,
                    help="epochs of the scaled preset without prior (0: skip it)")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--depth", type=int, default=4)
    ap.add_argument("--coarse-N", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="/tmp/hyperno-setb-bench")
    args = ap.parse_args()
    if args.smoke:
        args.train, args.test, args.epochs, args.gain_epochs = 200, 100, 2, 2
        args.no_prior_epochs, args.width, args.depth = 2, 32, 2
    torch.set_num_threads(1)
    os.makedirs(args.out, exist_ok=True)
    print(f"torch {torch.__version__}, 1 thread; load average at start {os.getloadavg()}")

    t0 = time.perf_counter()
    data = sample_theorem_set(args.train, N, rng=np.random.default_rng([args.seed, 1]))
    test = sample_theorem_set(args.test, N, rng=np.random.default_rng([args.seed, 2]))
    norms = np.hypot(np.linalg.norm(test.Ku1, axis=1), np.linalg.norm(test.Km1, axis=1))
    print(f"{args.train} + {args.test} draws in {time.perf_counter() - t0:.0f} s; test gain "
          f"norms from {norms.min():.2e} to {norms.max():.2e} (median {np.median(norms):.2e})")

    print("| model | training: draws, epochs, time (load) | gain error median | p90 | max |")
    print("|---|---|---|---|---|")
    prior = CoarsePrior(N=N, coarse_N=args.coarse_N, lam=1.0, mu=1.0)
    ell0, u0 = prior(test.c, test.r)
    y = np.stack([test.Ku1, test.Km1], axis=1)
    e_prior = np.linalg.norm((np.exp(ell0)[:, None, None] * u0 - y).reshape(len(y), -1), axis=1)
    print(errors_row(f"exact gains at N = {args.coarse_N}, interpolated (the prior alone)",
                     e_prior / norms, "none"), flush=True)
    runs = [("scaled", dict(width=args.width, depth=args.depth, coarse_N=args.coarse_N),
             args.epochs),
            ("scaled", dict(width=args.width, depth=args.depth, coarse_N=None),
             args.no_prior_epochs),
            ("gain", dict(width=args.width, depth=3), args.gain_epochs)]
    models = {}
    for preset, kw, epochs in runs:
        if epochs <= 0:
            continue
        cfg = make_config(preset, N=N, **kw)
        opts = TrainOptions(epochs=epochs, batch_size=256, lr=2e-3, lr_final=1e-6,
                            test_fraction=0.05, seed=args.seed)
        load0 = os.getloadavg()[0]
        t = Trainer(config=cfg, data=data, options=opts, progress=not args.smoke)
        t.fit()
        e = gain_errors(t.model, test)
        name = f"{preset} ({', '.join(f'{k}={v}' for k, v in kw.items())})"
        secs = t.history["seconds"][-1]
        load1 = os.getloadavg()[0]
        print(errors_row(name, e, f"{len(t.train_data)}, {epochs}, {secs:.0f} s "
                         f"(load {load0:.1f}-{load1:.1f})"), flush=True)
        t.save(os.path.join(args.out, f"{preset}_{kw.get('coarse_N', 'gain')}.pt"))
        models[name] = t.model

    print("| one gain evaluation, N = 20, batch 1 | us |")
    print("|---|---|")
    reps = 50 if args.smoke else 2000
    solver = KernelSolver(1.0, 1.0, N)
    c, r = test.c[0], float(test.r[0])
    t_exact = per_call_us(lambda: solver.gain(c, r), reps)
    print(f"| exact compiled gains (N = {N}) | {t_exact:.1f} |")
    print(f"| the prior alone (N = {args.coarse_N} solve + interpolation) | "
          f"{per_call_us(lambda: prior(c[None], np.array([r])), reps):.1f} |")
    for name, model in models.items():
        p = NetworkKernels(model, on_ood="count")
        print(f"| {name}, NetworkKernels (torch) | "
              f"{per_call_us(lambda p=p: p.gains(c, r), reps):.1f} |")
    print(f"load average at end {os.getloadavg()}")


if __name__ == "__main__":
    main()
