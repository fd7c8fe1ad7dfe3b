"""One gain evaluation as the loop calls it, new path against old (issue 18, section 3).

``NetworkKernels.gains(c, r)`` at batch 1 (torch, one thread, the out-of-distribution check on,
as in the loop) for the shipped loop model ``paper-2x2-loop`` (with the paper-2x2 projection
box), the shipped ``paper-2x2-gain`` and untrained models of every preset (the timing does not
depend on the weights' values), beside

* the same models through ``learn/_provider.py`` of a baseline revision of this repository
  (``--baseline``, default ``ab5e460``, the code before the cached inference state), loaded
  into the same process: the ratio new / old is measured in one run, interleaved;
* the exact compiled gains (``KernelSolver.gain``) on the same inputs.

Inputs: for the loop model the estimates of an exact adaptive run of paper-2x2 from
``u0 = sin(6 pi x)`` (the held-out initial-state band of the model's training, omega0 in
[5, 7]), T = 2 s, every 0.05 s; for the family models draws of the paper family. The calls
cycle through the inputs. Per call: CPU time of the thread (``time.thread_time``, which leaves
out the time the process waits for a core on a shared machine) and wall time, each the median
over blocks of ``--reps`` calls; across ``--rounds`` rounds the median, and the median of the
per-round ratios. For the loop model a breakdown of the call (cache check, OOD check,
evaluation, the MLP alone) of both paths.

    python benchmarks/provider_cost.py                 # about 2 min
    python benchmarks/provider_cost.py --smoke         # seconds (CI)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

N = 20
REPO = Path(__file__).resolve().parent.parent
BASELINE = "ab5e460"


def load_baseline(rev: str) -> object | None:
    """``learn/_provider.py`` of git revision ``rev`` as a module of ``hyperno.learn`` (its
    relative imports resolve there), or None where git or the revision is not available."""
    try:
        src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:learn/_provider.py"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"baseline {rev}: not available ({e}); new path only")
        return None
    path = Path(tempfile.mkdtemp()) / "_provider_baseline.py"
    path.write_text(src)
    name = "hyperno.learn._provider_baseline"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules[name] = mod
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def loop_inputs(T: float) -> list[tuple[np.ndarray, float]]:
    """Estimates of an exact adaptive run of paper-2x2 (t > 0), u0 = sin(6 pi x), m0 = x."""
    from hyperno import SCENARIOS, AdaptiveBackstepping, paper_2x2_plant, simulate

    sc = SCENARIOS["paper-2x2"]()
    x = np.arange(N + 1) / N
    res = simulate(paper_2x2_plant(), AdaptiveBackstepping(options=sc.adaptation), T=T,
                   dt=0.005, N=N, u0=np.sin(6 * np.pi * x), m0=x, record_every=10)
    return [(np.ascontiguousarray(c), float(r))
            for c, r in zip(res.c_hat[1:], res.r_hat[1:], strict=True)]


def family_inputs(n: int) -> tuple[object, list[tuple[np.ndarray, float]]]:
    from hyperno.learn._train import sample_paper_family

    d = sample_paper_family(n, N, rng=np.random.default_rng(3))
    return d, [(np.ascontiguousarray(d.c[k]), float(d.r[k])) for k in range(len(d))]


def time_calls(f, inputs, reps: int, blocks: int) -> tuple[float, float]:
    """(CPU us, wall us) per call: medians over ``blocks`` blocks of ``reps`` calls cycling
    through ``inputs``."""
    k = len(inputs)
    for i in range(min(k, 20)):
        f(*inputs[i])
    cpu, wall = [], []
    for _ in range(blocks):
        w0, c0 = time.perf_counter(), time.thread_time()
        for i in range(reps):
            f(*inputs[i % k])
        cpu.append((time.thread_time() - c0) / reps * 1e6)
        wall.append((time.perf_counter() - w0) / reps * 1e6)
    return float(np.median(cpu)), float(np.median(wall))


def build_models(smoke: bool) -> dict[str, tuple[object, str, dict]]:
    """name -> (model, input kind, NetworkKernels keywords)."""
    from hyperno import SCENARIOS
    from hyperno.learn._presets import build_model, fit_statistics, make_config
    from hyperno.learn._pretrained import pretrained_path
    from hyperno.learn._train import load_checkpoint

    a = SCENARIOS["paper-2x2"]().adaptation
    out: dict[str, tuple[object, str, dict]] = {}
    ship = ("paper-2x2-loop",) if smoke else ("paper-2x2-loop", "paper-2x2-gain")
    for name in ship:
        m = load_checkpoint(pretrained_path(name), check_version=False).model
        kw = {"box": (a.c_bounds, a.r_bound)} if name == "paper-2x2-loop" else {}
        out[name] = (m, "loop" if name == "paper-2x2-loop" else "family", kw)
    from hyperno.learn._train import sample_paper_family

    data = sample_paper_family(40, N, rng=np.random.default_rng(3), full=True)
    presets = [("gain 128x3 (untrained)", "gain", {"width": 128, "depth": 3})]
    if not smoke:
        presets += [("scaled 128x3, no prior (untrained)", "scaled",
                     {"width": 128, "depth": 3, "coarse_N": None}),
                    ("paper CNN (untrained)", "paper", {}),
                    ("scaled 32x2, coarse prior N=10 (untrained)", "scaled",
                     {"width": 32, "depth": 2, "coarse_N": 10})]
    for label, preset, kw in presets:
        cfg = make_config(preset, N=N, **kw)
        out[label] = (build_model(cfg, fit_statistics(cfg, data)).eval(), "family", {})
    return out


def breakdown(new, old, inputs, reps: int, blocks: int) -> dict[str, dict[str, float]]:
    """The parts of one call of the loop model, CPU us, new and old path."""
    import torch

    from hyperno.learn._provider import _mlp_torch

    c, r = inputs[len(inputs) // 2]
    st = new._live()
    p = st.parts
    x, mlp = _mlp_torch(p["layers"], p["act"], (p["M"], p["m0"]), p["mean"].size + 1)
    x[:] = 0.1
    parts = {"new": {"gains": lambda: new.gains(c, r),
                     "cache check (_live)": new._live,
                     "OOD check (is_out_of_distribution)":
                         lambda: new.is_out_of_distribution(c, r),
                     "evaluation (_evaluate)": lambda: new._evaluate(c, r, st),
                     "  the MLP alone (4 addmv, 3 SiLU)": mlp}}
    if old is not None:
        mean, std, layers, act, (M, m0, out), linear = old._scaled
        h0 = old._xt
        h0[:] = 0.1

        def mlp_old():
            h = h0
            for w, b, buf in layers:
                h = act(torch.addmm(b, h, w, out=buf))
            return torch.addmm(m0, h, M, out=out)[0].numpy()

        parts["old"] = {"gains": lambda: old.gains(c, r),
                        "OOD check (is_out_of_distribution)":
                            lambda: old.is_out_of_distribution(c, r),
                        "evaluation (_evaluate_scaled)": lambda: old._evaluate_scaled(c, r),
                        "  the MLP alone (4 addmm, 3 SiLU, [0].numpy())": mlp_old}
    return {side: {k: time_calls(lambda f=f: f(), [()], reps, blocks)[0]
                   for k, f in fs.items()} for side, fs in parts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny: one round, few calls")
    ap.add_argument("--baseline", default=BASELINE,
                    help=f"git revision of the old path (default {BASELINE})")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--reps", type=int, default=400)
    ap.add_argument("--blocks", type=int, default=5)
    ap.add_argument("--out", default=None, help="JSON file for the numbers")
    args = ap.parse_args()
    if args.smoke:
        args.rounds, args.reps, args.blocks = 1, 30, 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    from hyperno import KernelSolver
    from hyperno.learn import NetworkKernels

    torch.set_num_threads(1)
    old_mod = load_baseline(args.baseline)
    inputs = {"loop": loop_inputs(0.5 if args.smoke else 2.0),
              "family": family_inputs(4 if args.smoke else 16)[1]}
    solver = KernelSolver(1.0, 1.0, N)
    rows: dict[str, dict] = {}
    nets = {}
    for name, (model, kind, kw) in build_models(args.smoke).items():
        new = NetworkKernels(model, on_ood="count", **kw)
        old = old_mod.NetworkKernels(model, on_ood="count", **kw) if old_mod else None
        nets[name] = (new, old, kind)
        # the same answers first: largest difference relative to the largest gain
        d = max(float(np.abs(np.concatenate(new.gains(c, r)) - np.concatenate(old.gains(c, r))
                             ).max() / max(np.abs(np.concatenate(old.gains(c, r))).max(), 1e-300))
                for c, r in inputs[kind]) if old else math.nan
        rows[name] = {"kind": kind, "rel_diff": d, "new": [], "old": [], "exact": []}
    for _ in range(args.rounds):
        for name, (new, old, kind) in nets.items():
            row = rows[name]
            row["new"].append(time_calls(new.gains, inputs[kind], args.reps, args.blocks))
            if old is not None:
                row["old"].append(time_calls(old.gains, inputs[kind], args.reps, args.blocks))
            row["exact"].append(time_calls(solver.gain, inputs[kind], args.reps, args.blocks))
    base = args.baseline if old_mod else "-"
    print(f"load: {os.getloadavg()[0]:.2f} (1-min average); baseline {base}")
    print("| model | new CPU / wall us | old CPU / wall us | new / old (CPU) | exact CPU us | "
          "new / exact | OOD (new) | max rel. difference new - old |")
    print("|---|---|---|---|---|---|---|---|")
    summary: dict[str, dict] = {}
    for name, row in rows.items():
        new, old, _ = nets[name]
        med = {k: tuple(float(v) for v in np.median(row[k], axis=0)) if row[k]
               else (math.nan, math.nan) for k in ("new", "old", "exact")}
        ratio = (float(np.median([a[0] / b[0] for a, b in zip(row["new"], row["old"],
                                                              strict=True)]))
                 if row["old"] else math.nan)
        ratio_ex = float(np.median([a[0] / b[0] for a, b in zip(row["new"], row["exact"],
                                                               strict=True)]))
        summary[name] = {"new_us": med["new"], "old_us": med["old"], "exact_us": med["exact"],
                         "new_over_old": ratio, "new_over_exact": ratio_ex,
                         "rel_diff": row["rel_diff"], "ood": new.ood_count,
                         "calls": new.calls}
        print(f"| {name} | {med['new'][0]:.1f} / {med['new'][1]:.1f} | "
              f"{med['old'][0]:.1f} / {med['old'][1]:.1f} | {ratio:.2f} | "
              f"{med['exact'][0]:.1f} | {ratio_ex:.2f} | {new.ood_count} of {new.calls} | "
              f"{row['rel_diff']:.1e} |")
    new, old, kind = nets["paper-2x2-loop"]
    parts = breakdown(new, old, inputs[kind], args.reps, args.blocks)
    print("\nbreakdown of one call of paper-2x2-loop, CPU us:")
    for side, d in parts.items():
        for k, v in d.items():
            print(f"  {side}: {k:50s} {v:7.2f}")
    summary["breakdown"] = parts
    summary["load"] = os.getloadavg()[0]
    if args.out:
        tmp = Path(args.out).with_suffix(".tmp")
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
        tmp.replace(args.out)


if __name__ == "__main__":
    main()
