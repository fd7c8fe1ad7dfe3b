"""Does the redesigned loop (issue 9) give the numbers of the old one?

``python benchmarks/loop_equivalence.py --reference DIR`` runs every controller on both plants
here and, in a subprocess, with the package installed in ``DIR`` (e.g. the main commit
48f29a3 installed by ``pip install --no-deps --target DIR``), and prints per case the largest
relative deviation ``max |new - old| / max |old|`` over every recorded array, the projection's
clip counts ``[crossings, violations]`` of both (event counts: an estimate held on its bound can
cross it by round-off, so they may differ where the arrays agree to round-off), and whether
both stopped with the same blow-up message. ``--cases`` runs the cases of one side and writes
``.npz`` (used for the subprocess).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np

FIELDS = ("t", "u", "m", "U", "u_hat", "m_hat", "c_hat", "r_hat", "Ku1", "Km1", "V1")


def cases() -> dict:
    from hyperno import (
        SCENARIOS,
        AdaptationOptions,
        AdaptiveBackstepping,
        Backstepping,
        OpenLoop,
        paper_2x2_plant,
        simulate,
        simulate_arz,
    )

    def sin2(x):
        return np.sin(2 * np.pi * x)

    def lin(x):
        return x

    p = paper_2x2_plant()
    tight = AdaptationOptions(c_bounds=(1.05, 1.05, 2.05, 1.05), r_bound=4.2)
    sc = SCENARIOS["paper-2x2"]()
    out = {}
    for scheme in ("upwind1", "upwind2"):
        kw = dict(T=2.0, dt=0.005, N=20, u0=sin2, m0=lin, scheme=scheme)
        out[f"2x2 open-loop {scheme}"] = lambda kw=kw: simulate(p, OpenLoop(), **kw)
        out[f"2x2 backstepping {scheme}"] = lambda kw=kw: simulate(p, Backstepping(), **kw)
        out[f"2x2 backstepping delay 0.01 {scheme}"] = lambda kw=kw: simulate(
            p, Backstepping(), delay=0.01, **kw)
        out[f"2x2 adaptive {scheme}"] = lambda kw=kw: simulate(
            p, AdaptiveBackstepping(options=sc.adaptation), **kw)
        out[f"2x2 adaptive projection {scheme}"] = lambda kw=kw: simulate(
            p, AdaptiveBackstepping(options=tight), **{**kw, "T": 4.0})
        out[f"2x2 adaptive kernel_every 3, delay 0.01 {scheme}"] = lambda kw=kw: simulate(
            p, AdaptiveBackstepping(options=tight, kernel_every=3), delay=0.01,
            record_every=7, **kw)
    out["2x2 adaptive measured-init N=100 upwind2"] = lambda: simulate(
        p, AdaptiveBackstepping(options=AdaptationOptions(identifier_init="measured",
                                                          c_bounds=(3.0,) * 4, r_bound=6.0)),
        T=2.0, dt=0.005, N=100, u0=sin2, m0=lin, record_every=20)
    out["2x2 paper scenario adaptive T=10 N=80"] = lambda: simulate(
        sc.plant, AdaptiveBackstepping(options=sc.adaptation), T=10.0, dt=sc.dt, N=sc.N,
        u0=sc.u0, m0=sc.m0, record_every=10)
    out["2x2 open-loop blow-up upwind1"] = lambda: simulate(
        p, OpenLoop(), T=20.0, dt=0.005, N=20, u0=sin2, m0=lin, scheme="upwind1")
    a = SCENARIOS["paper-arz"]()
    kwa = dict(dt=a.dt, N=100, rho0=a.rho0, v0=a.v0, record_every=5)
    out["arz open-loop"] = lambda: simulate_arz(a.arz, OpenLoop(), T=120.0, **kwa)
    out["arz backstepping"] = lambda: simulate_arz(a.arz, Backstepping(), T=120.0, **kwa)
    out["arz adaptive upwind1"] = lambda: simulate_arz(
        a.arz, AdaptiveBackstepping(options=a.adaptation), T=120.0, **kwa)
    out["arz adaptive upwind2 dt=0.1"] = lambda: simulate_arz(
        a.arz, AdaptiveBackstepping(options=a.adaptation), T=120.0,
        **{**kwa, "dt": 0.1}, identifier_scheme="upwind2")
    out["arz open-loop blow-up rule"] = lambda: simulate_arz(
        a.arz, OpenLoop(), T=20.0, dt=0.2, N=20, rho0=a.rho0, v0=a.v0, blowup=0.05)
    return out


def flatten(res: object) -> dict:
    loop = getattr(res, "loop", res)
    d = {k: np.asarray(getattr(loop, k), dtype=float) for k in FIELDS
         if getattr(loop, k) is not None}
    if loop.clips is not None:
        d["clips"] = np.array([loop.clips.crossings, loop.clips.violations], dtype=float)
    if hasattr(res, "rho"):
        d["rho"], d["v"] = np.asarray(res.rho), np.asarray(res.v)
    return d


def run_cases(path: str) -> None:
    arrays: dict = {}
    for name, fn in cases().items():
        try:
            d = flatten(fn())
            msg = ""
        except Exception as exc:  # the blow-up cases
            d = flatten(exc.result) if getattr(exc, "result", None) is not None else {}
            msg = f"{type(exc).__name__}: {exc}"
        for k, v in d.items():
            arrays[f"{name}|{k}"] = v
        arrays[f"{name}|__msg__"] = np.array(msg)
    np.savez(path, **arrays)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--reference", help="site directory of the reference installation")
    ap.add_argument("--cases", help="run this side's cases and write them to this .npz")
    args = ap.parse_args()
    if args.cases:
        run_cases(args.cases)
        return
    with tempfile.TemporaryDirectory() as tmp:
        ref, new = os.path.join(tmp, "ref.npz"), os.path.join(tmp, "new.npz")
        env = {**os.environ, "PYTHONPATH": args.reference}
        subprocess.run([sys.executable, __file__, "--cases", ref], check=True, env=env,
                       cwd=tmp)
        subprocess.run([sys.executable, __file__, "--cases", new], check=True)
        R, Nw = dict(np.load(ref)), dict(np.load(new))
    names = sorted({k.split("|")[0] for k in R})
    print("| case | max relative deviation | worst field | clip counts old -> new | "
          "same message |")
    print("|---|---|---|---|---|")
    for name in names:
        worst, field = 0.0, "-"
        clips = "-"
        for k in [k for k in R if k.startswith(name + "|") and not k.endswith("__msg__")]:
            if k.endswith("|clips"):  # event counts, not arrays: reported as they are
                c_new = Nw.get(k)
                clips = (f"{R[k].astype(int).tolist()} -> "
                         f"{c_new.astype(int).tolist() if c_new is not None else None}")
                continue
            a, b = Nw.get(k), R[k]
            if a is None or a.shape != b.shape:
                worst, field = float("inf"), k.split("|")[1] + " (missing or shape)"
                break
            scale = np.abs(b).max()
            dev = float(np.abs(a - b).max() / scale) if scale > 0 else float(np.abs(a).max())
            if dev > worst:
                worst, field = dev, k.split("|")[1]
        extra = [k for k in Nw if k.startswith(name + "|") and k not in R]
        same = str(R[name + "|__msg__"]) == str(Nw[name + "|__msg__"])
        print(f"| {name} | {worst:.2e} | {field} | {clips} | {'yes' if same else 'NO'}"
              + (f" (new has {extra})" if extra else "") + " |")
        if not same:
            print(f"|  old: {R[name + '|__msg__']} | new: {Nw[name + '|__msg__']} | | | |")


if __name__ == "__main__":
    main()
