"""A gain network valid where the adaptive loop uses it (issue 18): trained on the loop set,
measured on held-out trajectories of a new initial-state family and new plants, then run in the
adaptive loop.

The data is a loop set (``hyperno dataset --set loop``: exact compiled adaptive runs of random
plants of the paper's family from random initial states with random update gains, the estimates
recorded along each run), split by :func:`hyperno.learn.holdout_split` into

- ``train``: what the model sees (whole trajectories);
- ``test_trajectories``: other runs (each of a new random plant) of the training's families;
- ``test_family``: every run of the sine family with omega0 in the held-out band (default
  [5, 7]): an initial-state family the training never sees, from new plants too.

The error is the relative L2 gain error ||K_hat(1, .) - K(1, .)|| / max(||K(1, .)||, f)
(both kernels, Euclidean norm of the grid values) with f = 1e-2 times the median gain norm of the
training split (the Trainer's floor). The first sample of every run (t = 0: zero estimates,
whose gains are exactly zero) is left out of the errors (its relative error is undefined;
``evaluate`` reports its largest absolute error) and of the training, except for models with the
exact linear prior (the ``lin*`` variants), which are exact there.

    # one variant of the ablation (each change alone, same epochs), results to OUT/NAME.json
    python benchmarks/loop_model.py train --data DIR --variant base --epochs 30 --out OUT
    python benchmarks/loop_model.py report --out OUT          # the ablation table
    # the network in the adaptive loop of paper-2x2 at omega0 = 2 and 10, and the figure
    python benchmarks/loop_model.py loop --model OUT/final.pt --out OUT
    python benchmarks/loop_model.py --smoke                   # tiny end-to-end run (~1 min)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

N = 20
VARIANTS: dict[str, dict] = {
    # the baseline: the gain preset as documented (MLP 128 x 3, SiLU, POD trunk), mean loss
    "base": {"preset": "gain", "config": {"width": 128, "depth": 3}, "options": {}},
    # each change alone
    "wide": {"preset": "gain", "config": {"width": 256, "depth": 4}, "options": {}},
    "lp": {"preset": "gain", "config": {"width": 128, "depth": 3},
           "options": {"loss": "relative_lp", "loss_power": 4.0}},
    "pca": {"preset": "gain", "config": {"width": 128, "depth": 3, "input_modes": 40},
            "options": {}},
    "split": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": None},
              "options": {}},
    "scaled": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": 10},
               "options": {}},
    # on top of the split (the best single change): the worst-sample loss, a wider branch
    "split-lp": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": None},
                 "options": {"loss": "relative_lp", "loss_power": 4.0}},
    "split-wide": {"preset": "scaled", "config": {"width": 256, "depth": 4, "coarse_N": None},
                   "options": {}},
    # the exact linear prior J x (the residual in log-norm/shape form; the t = 0 samples kept)
    "lin": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": None,
                                           "linear_prior": True}, "options": {}},
    # lin with the plain log-relative residual loss (no weight |R| / |K|)
    "lin-unw": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": None,
                                               "linear_prior": True, "residual_weight": False},
                "options": {}},
    # lin, each training sample of the first 2 s of its run taken 4 times (early transient)
    "lin-early": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": None,
                                                 "linear_prior": True}, "options": {},
                  "early": (2.0, 4)},
    # lin, trained with --extra-data too (a second recording of the same runs: T = 2 s,
    # every 8 steps, the early transient densely); the name keeps its results apart
    "lin-dense": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": None,
                                                 "linear_prior": True}, "options": {}},
    # lin with a wider branch
    "lin-wide": {"preset": "scaled", "config": {"width": 256, "depth": 3, "coarse_N": None,
                                                "linear_prior": True}, "options": {}},
    # with --extra-data (the names keep the results apart): lin-wide on the dense data, and
    # the coarse exact prior (coarse_N = 10, no linear prior) on the dense data
    "lin-wide-dense": {"preset": "scaled", "config": {"width": 256, "depth": 3,
                                                      "coarse_N": None, "linear_prior": True},
                       "options": {}},
    "scaled-dense": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": 10},
                     "options": {}},
    # levers aimed at the early transient, on top of lin-dense (with --extra-data): the
    # samples of the first 1 s (of both recordings) taken 3 times; the batch mean of the
    # squared relative error (each sample weighted by its own error: the transient's)
    "lin-dense-early": {"preset": "scaled", "config": {"width": 128, "depth": 3,
                                                       "coarse_N": None, "linear_prior": True},
                        "options": {}, "early": (1.0, 3)},
    "lin-dense-sq": {"preset": "scaled", "config": {"width": 128, "depth": 3, "coarse_N": None,
                                                    "linear_prior": True},
                     "options": {"loss": "relative_l2_squared"}},
}


def _sample_times(part, step: float, first: float) -> np.ndarray:
    """The time of each sample of ``part`` in its run, (n,): ``first + step * (place in run)``
    (``first = step`` when the t = 0 sample was dropped, 0 when kept)."""
    t = np.zeros(len(part))
    for g in np.unique(part.group):
        idx = np.flatnonzero(part.group == g)
        t[idx] = first + step * np.arange(idx.size)
    return t


def _same_runs(data, extra) -> None:
    """Raise unless loop sets ``data`` and ``extra`` hold the same draws (plants, initial
    states, update gains): the same split then holds out the same runs of both."""
    keys = ("sigma", "r", "family", "omega0", "amp_u", "amp_m", "gain_scale")
    a, b = data.meta["truth"], extra.meta["truth"]
    if set(a) != set(b) or any(a[g][k] != b[g][k] for g in a for k in keys):
        raise SystemExit("--extra-data must be a loop set of the same --n and --seed as --data "
                         "(the same runs, recorded otherwise).")


def _concat(a, b):
    """The samples of ``a`` then those of ``b`` (same grid), ``a``'s meta."""
    from hyperno.learn import KernelData

    cat = {k: np.concatenate([getattr(a, k), getattr(b, k)])
           for k in ("c", "r", "Ku1", "Km1", "group")}
    return KernelData(x=a.x, lam=a.lam, mu=a.mu, meta=dict(a.meta), **cat)


def _parts(data, omega_band, keep_zero_train: bool) -> dict:
    """The held-out split; zero-gain (t = 0) samples dropped from the test parts (their
    relative error is undefined) and from the training unless ``keep_zero_train``."""
    from hyperno.learn import drop_zero_gains, holdout_split

    parts = holdout_split(data, omega_band=tuple(omega_band), test_fraction=0.1, seed=0)
    return {k: p if (k == "train" and keep_zero_train) else drop_zero_gains(p)
            for k, p in parts.items()}


def _gain_errors(model, part, floor: float) -> np.ndarray:
    """Per-sample relative gain errors of ``part`` (``gain_errors``; empty for an empty part,
    e.g. no sample after t = 5 s in short runs)."""
    from hyperno.learn._train import gain_errors

    return gain_errors(model, part, floor=floor) if len(part) else np.zeros(0)


def _stats(e: np.ndarray, group: np.ndarray) -> dict:
    """Median, p99, max of the per-sample errors ``e`` of samples of trajectories ``group``,
    and how many samples and trajectories (None statistics for no sample)."""
    if not e.size:
        return {"median": None, "p99": None, "max": None, "samples": 0, "trajectories": 0}
    return {"median": float(np.median(e)), "p99": float(np.quantile(e, 0.99)),
            "max": float(e.max()), "samples": int(e.size),
            "trajectories": int(np.unique(group).size)}


def _errors(model, part, floor: float) -> dict:
    return _stats(_gain_errors(model, part, floor), part.group)


def call_cost_us(model) -> float:
    """Median time of one ``NetworkKernels.gains`` call (torch, batch 1, one thread)."""
    from deeponet import per_call_us  # benchmarks/ is on the path when run as a script

    from hyperno.learn import NetworkKernels

    net = NetworkKernels(model, on_ood="count")
    c = np.zeros((4, N + 1))
    c[2] = 1.0
    return per_call_us(lambda: net.gains(c, 2.0), reps=500)


def cmd_train(args: argparse.Namespace) -> dict:
    import torch

    from hyperno.learn import load_dataset, make_config
    from hyperno.learn._train import Trainer, TrainOptions

    torch.set_num_threads(1)
    v = VARIANTS[args.variant]
    data = load_dataset(args.data)
    linear = bool(v["config"].get("linear_prior"))
    parts = _parts(data, args.omega_band, keep_zero_train=linear)
    step = data.meta["generator"]["dt"] * data.meta["generator"]["record_every"]
    t_train = _sample_times(parts["train"], step, 0.0 if linear else step)
    if args.stride > 1:  # every stride-th sample of the training runs
        keep = np.arange(0, len(parts["train"]), args.stride)
        parts["train"], t_train = parts["train"].subset(keep), t_train[keep]
    if args.extra_data:  # the training runs of a second recording of the same runs
        extra = load_dataset(args.extra_data)
        _same_runs(data, extra)
        more = _parts(extra, args.omega_band, keep_zero_train=linear)["train"]
        g = extra.meta["generator"]
        xstep = g["dt"] * g["record_every"]
        t_more = _sample_times(more, xstep, 0.0 if linear else xstep)
        if args.stride > 1:
            keep = np.arange(0, len(more), args.stride)
            more, t_more = more.subset(keep), t_more[keep]
        parts["train"] = _concat(parts["train"], more)
        t_train = np.concatenate([t_train, t_more])
    if "early" in v:  # the samples of the first t_early seconds taken `times` times
        t_early, times = v["early"]
        idx = np.concatenate([np.arange(len(t_train))]
                             + [np.flatnonzero(t_train < t_early)] * (times - 1))
        parts["train"] = parts["train"].subset(np.sort(idx))
    config = make_config(v["preset"], N=data.N, **v["config"])
    opts = {"epochs": args.epochs, "batch_size": 512, "lr": 2e-3, "lr_final": 1e-6,
            "test_fraction": 0.02, "seed": 0, **v["options"]}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / f"{args.variant}.pt"
    t0 = time.perf_counter()
    if ckpt.exists() and args.resume:
        trainer = Trainer.resume(ckpt, data=parts["train"], epochs=args.epochs, progress=False)
    else:
        trainer = Trainer(config=config, data=parts["train"], options=TrainOptions(**opts),
                          progress=False)
    every = max(1, trainer.steps_per_epoch)
    while trainer.step < trainer.total_steps:  # checkpoint every epoch: resumable
        trainer.fit(every, checkpoint=ckpt)
        h = trainer.history
        print(f"{args.variant} epoch {h['epoch'][-1]}: train {h['train'][-1]:.3e} test "
              f"{h['test'][-1]:.3e} ({h['seconds'][-1]:.0f} s)", flush=True)
    wall = time.perf_counter() - t0
    model = trainer.model.eval()
    floor = trainer.floor
    blew = {g for g, v in data.meta["truth"].items() if v["blew_up"]}
    conv = {k: parts[k].subset(~np.isin(parts[k].group, list(blew)))
            for k in ("test_trajectories", "test_family")}
    res = {"variant": args.variant, "preset": v["preset"], "config": v["config"],
           "options": opts, "epochs": args.epochs, "stride": args.stride,
           "extra_data": args.extra_data,
           "train_seconds": trainer._seconds,
           "wall_seconds": wall, "floor": floor, "omega_band": list(args.omega_band),
           "train_samples": len(parts["train"]),
           "dataset": data.meta["content_hash"],
           "test_trajectories": _errors(model, parts["test_trajectories"], floor),
           "test_family": _errors(model, parts["test_family"], floor),
           "test_trajectories_converging": _errors(model, conv["test_trajectories"], floor),
           "test_family_converging": _errors(model, conv["test_family"], floor),
           "train": _errors(model, parts["train"].subset(np.arange(0, len(parts["train"]), 7)),
                            floor),
           "params": int(sum(p.numel() for p in model.parameters())),
           "checkpoint_bytes": ckpt.stat().st_size}
    res["call_us"] = call_cost_us(model)
    (out / f"{args.variant}.json").write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))
    return res


def cmd_report(args: argparse.Namespace) -> None:
    rows = ["| variant | change | epochs | train min | family median | family max | "
            "trajectories median | trajectories max | call (us) |", "|" + "---|" * 9]
    for name in VARIANTS:
        p = Path(args.out) / f"{name}.json"
        if not p.exists():
            continue
        r = json.loads(p.read_text())
        change = ", ".join(f"{k}={v}" for k, v in {**r["config"], **{
            k: r["options"][k] for k in ("loss", "loss_power") if k in r["options"]}}.items())
        f, t = r["test_family"], r["test_trajectories"]
        rows.append(f"| {name} | {r['preset']}: {change} | {r['epochs']} | "
                    f"{r['train_seconds'] / 60:.1f} | {f['median']:.2e} | {f['max']:.2e} | "
                    f"{t['median']:.2e} | {t['max']:.2e} | {r['call_us']:.0f} |")
    print("\n".join(rows))


def run_loops(model_path: str, omegas: tuple[float, ...], T: float, on_ood: str) -> dict:
    """Exact and network adaptive loops on paper-2x2 (N = 20) from u0 = sin(omega0 pi x),
    m0 = x; returns the runs and their numbers."""
    import torch

    from hyperno import SCENARIOS, AdaptiveBackstepping, ExactKernels, SimulationBlowUp
    from hyperno import simulate as run
    from hyperno.discretize import KernelSolver
    from hyperno.learn import NetworkKernels

    torch.set_num_threads(1)
    sc = SCENARIOS["paper-2x2"]()
    solver = KernelSolver(1.0, 1.0, N, "corrected")
    box = (sc.adaptation.c_bounds, sc.adaptation.r_bound)
    out: dict = {}
    for omega in omegas:
        def u0(x, w=omega):
            return np.sin(w * np.pi * x)

        kw = dict(T=T, dt=sc.dt, N=N, u0=u0, m0=lambda x: x, record_every=10)
        runs, nums = {}, {}
        for name in ("exact", "network"):
            net = None
            if name == "exact":
                ctrl = AdaptiveBackstepping(provider=ExactKernels(solver), options=sc.adaptation)
                backend = "compiled"
            else:
                net = NetworkKernels.from_checkpoint(model_path, N=N, on_ood=on_ood, box=box)
                ctrl = AdaptiveBackstepping(provider=net, options=sc.adaptation,
                                            name="adaptive-no")
                backend = "compiled"
            t0 = time.perf_counter()
            try:
                res = run(sc.plant, ctrl, backend=backend, **kw)
                blew = None
            except SimulationBlowUp as exc:
                res, blew = exc.result, float(exc.result.t[-1])
            wall = time.perf_counter() - t0
            nrm = res.norm()
            half = int(np.argmin(np.abs(res.t - 0.5 * T)))
            nums[name] = {"final_norm": float(nrm[-1]), "peak_norm": float(nrm.max()),
                          "norm_at_half_T": float(nrm[half]),
                          "t_end": float(res.t[-1]), "blew_up_at": blew, "seconds": wall}
            if net is not None:
                rel = []
                for c, r, ku, km in zip(res.c_hat, res.r_hat, res.Ku1, res.Km1, strict=True):
                    eu, em = solver.gain(c, float(r))
                    ref = np.concatenate([eu, em])
                    rel.append(np.linalg.norm(np.concatenate([ku, km]) - ref)
                               / max(np.linalg.norm(ref), 1e-12))
                rel = np.array(rel[1:])  # t = 0: zero estimates, zero exact gains
                nums[name].update(calls=net.calls, ood=net.ood_count,
                                  fallback=net.fallback_count,
                                  gain_err_median=float(np.median(rel)),
                                  gain_err_max=float(rel.max()))
            runs[name] = res
        nums["ratio"] = nums["network"]["final_norm"] / nums["exact"]["final_norm"]
        nums["ratio_at_half_T"] = (nums["network"]["norm_at_half_T"]
                                   / nums["exact"]["norm_at_half_T"])
        out[omega] = {"runs": runs, "numbers": nums}
    return out


def loop_figure(results: dict, path: Path) -> Path:
    from hyperno._plots import _plt, _save

    plt = _plt()
    fig, axs = plt.subplots(1, len(results), figsize=(6.2 * len(results), 4.2), squeeze=False)
    for ax, (omega, r) in zip(axs[0], results.items(), strict=True):
        for name, style in (("exact", "k-"), ("network", "C1--")):
            res = r["runs"][name]
            n = r["numbers"][name]
            lab = (f"exact kernels (final {n['final_norm']:.2e})" if name == "exact" else
                   f"network (final {n['final_norm']:.2e}, OOD {n['ood']} of {n['calls']})")
            ax.semilogy(res.t, res.norm(), style, label=lab)
        ax.set_title(rf"paper-2x2, N = {N}, $u_0 = \sin({omega:g}\pi x)$, $m_0 = x$")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(r"$\|(u, m)\|_{L^2}$")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("adaptive loop: exact kernels against the loop-set network")
    fig.tight_layout()
    return _save(fig, str(path))


def cmd_loop(args: argparse.Namespace) -> dict:
    results = run_loops(args.model, tuple(args.omega), args.T, args.on_ood)
    nums = {str(k): v["numbers"] for k, v in results.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"loop_{args.on_ood}.json").write_text(json.dumps(nums, indent=1) + "\n")
    print(json.dumps(nums, indent=1))
    if args.figure:
        print("wrote", loop_figure(results, Path(args.figure)))
    return nums


def cmd_ship(args: argparse.Namespace) -> Path:
    """Write ``learn/pretrained/NAME.pt`` (the checkpoint without its optimizer state) and
    ``NAME.json`` (the shipped-model metadata: name, file, sha256, N, preset, description,
    scenario, dataset spec, train_command, accuracy, created)."""
    import datetime
    import hashlib

    import torch

    from hyperno.learn import read_manifest
    from hyperno.learn._train import _read, save_checkpoint

    folder = Path(__file__).resolve().parent.parent / "learn" / "pretrained"
    folder.mkdir(parents=True, exist_ok=True)
    state = dict(_read(args.model))
    state.pop("optimizer", None)
    pt = save_checkpoint(state, folder / f"{args.name}.pt")
    cfg = json.loads(state["config"])
    grid = json.loads(state["grid"])
    accuracy = json.loads(Path(args.result).read_text())
    if args.loop_result:
        accuracy["in_loop"] = json.loads(Path(args.loop_result).read_text())
    meta = {"name": args.name, "file": pt.name,
            "sha256": hashlib.sha256(pt.read_bytes()).hexdigest(), "N": int(grid["N"]),
            "preset": cfg["preset"], "description": args.description, "scenario": "paper-2x2",
            "dataset": read_manifest(args.data)["spec"], "dataset_hash": state["dataset_hash"],
            "train_command": args.train_command, "accuracy": accuracy,
            "created": datetime.datetime.now(datetime.timezone.utc).strftime(
                "%Y-%m-%dT%H:%M:%SZ"),
            "package_version": state["package_version"], "torch_version": torch.__version__,
            "config": cfg, "options": json.loads(state["options"])}
    if args.extra_data:  # the second recording of the same runs the training also saw
        man = read_manifest(args.extra_data)
        meta["extra_dataset"] = man["spec"]
        meta["extra_dataset_hash"] = man["content_hash"]
    path = folder / f"{args.name}.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1) + "\n")
    tmp.replace(path)
    print(f"wrote {pt} ({pt.stat().st_size} bytes) and {path}")
    return path


WINDOWS = ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 5.0), (5.0, np.inf))
"""The time windows (s) of the error-by-time-in-run table of ``evaluate``."""


def _by_window(e: np.ndarray, t: np.ndarray) -> dict:
    """Per-window statistics of the per-sample errors ``e`` at times ``t`` in their runs:
    samples, median, max and the share of samples over 1e-2 (the max target)."""
    out = {}
    for a, b in WINDOWS:
        w = e[(t >= a) & (t < b)]
        if w.size:
            out[f"[{a:g}, {b:g})"] = {"samples": int(w.size), "median": float(np.median(w)),
                                      "max": float(w.max()),
                                      "over_1e-2": float(np.mean(w > 1e-2))}
    return out


def _new_draws(model, data, new, floor: float) -> dict:
    """Errors of ``model`` on every run of the loop set ``new`` (t = 0 samples dropped), which
    must come from another root seed than the training's set ``data`` (so that no run is one
    the training saw), with the per-window table."""
    from hyperno.learn import drop_zero_gains

    if new.meta["seed"] == data.meta["seed"]:
        raise SystemExit(f"--new-draws must be a loop set of another --seed than --data (both "
                         f"{data.meta['seed']}): its runs would be the training's.")
    part = drop_zero_gains(new)
    g = new.meta["generator"]
    step = g["dt"] * g["record_every"]
    e = _gain_errors(model, part, floor)
    out = _stats(e, part.group)
    out["by_time"] = _by_window(e, _sample_times(part, step, step))
    out["dataset"] = new.meta["content_hash"]
    return out


def cmd_evaluate(args: argparse.Namespace) -> dict:
    """Held-out errors of a checkpoint on the split of ``--data`` (as ``train`` reports)."""
    import torch

    from hyperno.learn import holdout_split, load_dataset
    from hyperno.learn._train import gain_errors, load_checkpoint

    torch.set_num_threads(1)
    data = load_dataset(args.data)
    parts = _parts(data, args.omega_band, keep_zero_train=False)
    ck = load_checkpoint(args.model)
    nrm = np.linalg.norm(np.concatenate([parts["train"].Ku1, parts["train"].Km1], 1), axis=1)
    floor = 1e-2 * float(np.median(nrm))
    blew = {g for g, v in data.meta["truth"].items() if v["blew_up"]}
    res = {"floor": floor, "omega_band": list(args.omega_band),
           "dataset": data.meta["content_hash"], "checkpoint_dataset": ck.dataset_hash,
           "train_seconds": ck.history.get("seconds", [0.0])[-1] if ck.history else None}
    step = data.meta["generator"]["dt"] * data.meta["generator"]["record_every"]
    for k in ("test_trajectories", "test_family"):
        part = parts[k]
        e = _gain_errors(ck.model, part, floor)  # once; every row below is a subset of it
        res[k] = _stats(e, part.group)
        conv = ~np.isin(part.group, list(blew))
        res[f"{k}_converging"] = _stats(e[conv], part.group[conv])
        t = _sample_times(part, step, step)  # (the t = 0 sample was dropped)
        for t0 in (2.0, 5.0):
            res[f"{k}_after_{t0:g}s"] = _stats(e[t >= t0], part.group[t >= t0])
        res[f"{k}_by_time"] = _by_window(e, t)
    if args.extra_data:
        extra = load_dataset(args.extra_data)
        _same_runs(data, extra)
        ex = _parts(extra, args.omega_band, keep_zero_train=False)
        g = extra.meta["generator"]
        xstep = g["dt"] * g["record_every"]
        for k in ("test_trajectories", "test_family"):
            e = _gain_errors(ck.model, ex[k], floor)
            res[f"{k}_extra"] = _stats(e, ex[k].group)
            res[f"{k}_extra_by_time"] = _by_window(e, _sample_times(ex[k], xstep, xstep))
    for key, path in (("new_draws", args.new_draws), ("new_draws_extra", args.new_draws_extra)):
        if path:  # a loop set of another seed: every run is new (plant, initial state, gains)
            res[key] = _new_draws(ck.model, data, load_dataset(path), floor)
    # the t = 0 samples (zero estimates, zero gains): the largest absolute gain error
    full = holdout_split(data, omega_band=tuple(args.omega_band), test_fraction=0.1, seed=0)
    zero = [p.subset(np.abs(p.c).max(axis=(1, 2)) + np.abs(p.r) == 0) for p in full.values()]
    res["zero_estimates_max_abs_error"] = max(
        float(gain_errors(ck.model, z, floor=1.0).max()) for z in zero if len(z))
    res["call_us"] = call_cost_us(ck.model)
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))
    return res


def cmd_cost(args: argparse.Namespace) -> dict:
    """Per-call cost of every checkpoint given and of the exact compiled gains, in one process,
    interleaved over ``--rounds`` rounds (median of the rounds): the ratios are the reliable
    part on a shared machine."""
    import torch

    from hyperno.discretize import KernelSolver
    from hyperno.learn._train import load_model

    sys.path.insert(0, str(Path(__file__).parent))
    from deeponet import per_call_us

    torch.set_num_threads(1)
    models = {Path(p).stem: load_model(p) for p in args.models}
    solver = KernelSolver(1.0, 1.0, N)
    c = np.zeros((4, N + 1))
    c[2] = 1.0
    times: dict[str, list[float]] = {k: [] for k in (*models, "exact")}
    from hyperno.learn import NetworkKernels

    nets = {k: NetworkKernels(m, on_ood="count") for k, m in models.items()}
    if args.numpy:  # the same models on the numpy backend (float32 weights), where supported
        for k, m in models.items():
            try:
                nets[f"{k} (numpy)"] = NetworkKernels(m, on_ood="count", backend="numpy")
            except ValueError:
                pass
        times.update({k: [] for k in nets if k not in times})
    priors = _coarse_priors() if args.prior else {}
    times.update({k: [] for k in priors})
    cb, rb = c[None], np.array([2.0])
    for _ in range(args.rounds):
        for k, net in nets.items():
            times[k].append(per_call_us(lambda n=net: n.gains(c, 2.0), reps=500))
        times["exact"].append(per_call_us(lambda: solver.gain(c, 2.0), reps=500))
        for k, (prior, patch) in priors.items():
            with patch():
                times[k].append(per_call_us(lambda p=prior: p(cb, rb), reps=200))
    out = {k: float(np.median(v)) for k, v in times.items()}
    print("| model | us per call (torch, batch 1) | / exact |")
    print("|---|---|---|")
    for k, v in out.items():
        print(f"| {k} | {v:.1f} | {v / out['exact']:.2f} |")
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return out


def _coarse_priors() -> dict:
    """The coarse prior (``coarse_N = 10`` on grid ``N``, batch 1) three ways, each with the
    context that selects its solve: the C march (the default), the CasADi compiled gains
    (``KernelSolver.gain``, the solve before the C march) and the plain-numpy march."""
    import contextlib
    from unittest import mock

    from hyperno.discretize import KernelSolver
    from hyperno.learn._scaled import CoarsePrior

    def no_march():
        return mock.patch("hyperno.discretize.kernels._march.march_c", lambda *a, **k: None)

    out = {}
    for name, backend, patch in (("coarse prior, C march", "compiled", contextlib.nullcontext),
                                 ("coarse prior, CasADi gains", "compiled", no_march),
                                 ("coarse prior, numpy march", "numpy", no_march)):
        prior = CoarsePrior(N=N, coarse_N=10, lam=1.0, mu=1.0)
        prior._solver = KernelSolver(1.0, 1.0, 10, backend=backend)
        out[name] = (prior, patch)
    return out


def cmd_ood(args: argparse.Namespace) -> dict:
    """How many held-out samples the model's out-of-distribution check flags (with the
    paper-2x2 box), and how many estimates of exact adaptive runs whose projection box is twice
    as wide (omega0 = 2 and 10, T = 20 s)."""
    import dataclasses

    import torch

    from hyperno import SCENARIOS, AdaptiveBackstepping, paper_2x2_plant, simulate
    from hyperno.learn import NetworkKernels, holdout_split, load_dataset
    from hyperno.learn._train import load_checkpoint

    torch.set_num_threads(1)
    a = SCENARIOS["paper-2x2"]().adaptation
    net = NetworkKernels(load_checkpoint(args.model, check_version=False).model,
                         on_ood="count", box=(a.c_bounds, a.r_bound))
    out: dict = {}
    parts = holdout_split(load_dataset(args.data), omega_band=tuple(args.omega_band),
                          test_fraction=0.1, seed=0)
    for k in ("test_family", "test_trajectories"):
        p = parts[k]
        out[k] = [sum(net.is_out_of_distribution(p.c[i], float(p.r[i])) for i in range(len(p))),
                  len(p)]
    wide = dataclasses.replace(a, c_bounds=tuple(2 * b for b in a.c_bounds),
                               r_bound=2 * a.r_bound)
    x = np.arange(N + 1) / N
    for w in (2.0, 10.0):
        res = simulate(paper_2x2_plant(), AdaptiveBackstepping(options=wide), T=20.0, dt=0.005,
                       N=N, u0=np.sin(w * np.pi * x), m0=x, record_every=10, backend="compiled")
        out[f"box x2, omega0 = {w:g}"] = [
            sum(net.is_out_of_distribution(c, float(r)) for c, r in zip(res.c_hat, res.r_hat,
                                                                        strict=True)),
            int(res.t.size)]
    for k, (n, tot) in out.items():
        print(f"{k}: {n} of {tot} flagged out of distribution")
    return out


def smoke() -> None:
    """Tiny end-to-end: a 24-run loop set at T = 4 s, 2 epochs, the loop at T = 2 s."""
    import tempfile

    from hyperno.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "loop"
        assert cli(["dataset", "--set", "loop", "--n", "24", "--N", str(N), "--T", "4",
                    "--out", str(data), "--workers", "1", "--no-progress"]) == 0
        ns = argparse.Namespace(data=str(data), variant="base", epochs=2, out=tmp,
                                omega_band=[4.0, 8.0], resume=False, stride=1,
                                extra_data=None)
        cmd_train(ns)
        cmd_report(argparse.Namespace(out=tmp))
        new = Path(tmp) / "new"  # new draws: another root seed
        assert cli(["dataset", "--set", "loop", "--n", "8", "--N", str(N), "--T", "4",
                    "--seed", "1", "--out", str(new), "--workers", "1", "--no-progress"]) == 0
        ev = argparse.Namespace(data=str(data), model=str(Path(tmp) / "base.pt"),
                                omega_band=[4.0, 8.0], out=str(Path(tmp) / "eval.json"),
                                extra_data=None, new_draws=str(new), new_draws_extra=None)
        res = cmd_evaluate(ev)
        assert res["new_draws"]["trajectories"] == 8 and res["new_draws"]["by_time"]
        try:
            cmd_evaluate(argparse.Namespace(**{**vars(ev), "new_draws": str(data)}))
        except SystemExit as exc:
            assert "another --seed" in str(exc)
        else:
            raise AssertionError("--new-draws of the training's own seed was accepted")
        cmd_loop(argparse.Namespace(model=str(Path(tmp) / "base.pt"), omega=[2.0], T=2.0,
                                    on_ood="fallback", out=tmp, figure=None))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny end-to-end run")
    sub = ap.add_subparsers(dest="cmd")
    t = sub.add_parser("train", help="train one variant, held-out errors to OUT/VARIANT.json")
    t.add_argument("--data", required=True)
    t.add_argument("--variant", choices=list(VARIANTS), required=True)
    t.add_argument("--epochs", type=int, default=30)
    t.add_argument("--out", required=True)
    t.add_argument("--omega-band", type=float, nargs=2, default=[5.0, 7.0])
    t.add_argument("--resume", action="store_true", help="continue OUT/VARIANT.pt")
    t.add_argument("--stride", type=int, default=1,
                   help="train on every STRIDE-th sample of the training runs (default 1)")
    t.add_argument("--extra-data", default=None,
                   help="a loop set of the same runs (same --n, --seed) recorded otherwise "
                        "(e.g. --T 2 --record-every 8: the early transient densely); its "
                        "training runs join the training")
    r = sub.add_parser("report", help="the ablation table from OUT/*.json")
    r.add_argument("--out", required=True)
    lp = sub.add_parser("loop", help="exact and network adaptive loops at omega0 = 2 and 10")
    lp.add_argument("--model", required=True)
    lp.add_argument("--omega", type=float, nargs="+", default=[2.0, 10.0])
    lp.add_argument("--T", type=float, default=20.0)
    lp.add_argument("--on-ood", default="count", choices=["count", "fallback"])
    lp.add_argument("--out", required=True)
    lp.add_argument("--figure", default=None)
    e = sub.add_parser("evaluate", help="held-out errors of a checkpoint, to a JSON file")
    e.add_argument("--data", required=True)
    e.add_argument("--model", required=True)
    e.add_argument("--omega-band", type=float, nargs=2, default=[5.0, 7.0])
    e.add_argument("--out", required=True, help="JSON file to write")
    e.add_argument("--extra-data", default=None,
                   help="also the errors on the held-out runs of this recording of the same "
                        "runs (the early transient densely)")
    e.add_argument("--new-draws", default=None,
                   help="also the errors on every run of this loop set of another --seed (new "
                        "plants, initial states and update gains: draws no training saw)")
    e.add_argument("--new-draws-extra", default=None,
                   help="the same for its dense first-2-s recording")
    s = sub.add_parser("ship", help="write learn/pretrained/NAME.pt and NAME.json")
    s.add_argument("--model", required=True)
    s.add_argument("--data", required=True)
    s.add_argument("--name", default="paper-2x2-loop")
    s.add_argument("--result", required=True, help="JSON of 'evaluate' (the accuracy)")
    s.add_argument("--loop-result", default=None, help="JSON of 'loop' (in-loop numbers)")
    s.add_argument("--description", required=True)
    s.add_argument("--extra-data", default=None, help="the --extra-data set of the training")
    s.add_argument("--train-command", nargs="+", required=True)
    co = sub.add_parser("cost", help="per-call cost of checkpoints beside the exact gains")
    co.add_argument("models", nargs="+")
    co.add_argument("--rounds", type=int, default=5)
    co.add_argument("--out", default=None)
    co.add_argument("--numpy", action="store_true",
                    help="also each model on NetworkKernels' numpy backend")
    co.add_argument("--prior", action="store_true",
                    help="also the coarse prior alone (coarse_N = 10, batch 1): C march, "
                         "CasADi gains, numpy march")
    o = sub.add_parser("ood", help="the out-of-distribution check on held-out and wider-box "
                                   "estimates")
    o.add_argument("--data", required=True)
    o.add_argument("--model", required=True)
    o.add_argument("--omega-band", type=float, nargs=2, default=[5.0, 7.0])
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.path.insert(0, str(Path(__file__).parent))
    if args.smoke:
        smoke()
    elif args.cmd == "train":
        cmd_train(args)
    elif args.cmd == "report":
        cmd_report(args)
    elif args.cmd == "loop":
        cmd_loop(args)
    elif args.cmd == "evaluate":
        cmd_evaluate(args)
    elif args.cmd == "ship":
        cmd_ship(args)
    elif args.cmd == "cost":
        cmd_cost(args)
    elif args.cmd == "ood":
        cmd_ood(args)
    else:
        ap.print_help()


if __name__ == "__main__":
    main()
