"""Ship a trained checkpoint as a package model, and measure the shipped models' accuracy.

    python benchmarks/pretrained.py measure                  # every shipped model, its test set
    python benchmarks/pretrained.py measure --name paper-2x2-gain --n 4000
    python benchmarks/pretrained.py ship --name NAME --checkpoint CKPT --data DIR \\
        --scenario paper-2x2 --description TEXT --claim median=1e-4 --claim max=1e-3 \\
        --test-set '{"set": "family", "generator": {"margin": 0}, "N": 20, "n": 4000, "seed": 1}' \\
        --train-command 'hyperno dataset ...' --train-command 'hyperno train ...'
    python benchmarks/pretrained.py measure --smoke          # seconds: 50 draws or 1 run each

``ship`` writes ``learn/pretrained/NAME.pt`` (the checkpoint without its optimizer state) and
``NAME.json`` (:func:`hyperno.learn.write_pretrained`), then measures the model on its test set
(fresh draws, another seed than training) and records the numbers, the machine's load and the
time in the JSON. ``measure`` prints each model's numbers against its claim.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch

from hyperno.learn import (
    evaluate_pretrained,
    pretrained,
    pretrained_info,
    read_manifest,
    write_pretrained,
)


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def measure(name: str, n: int | None) -> dict:
    t0 = time.perf_counter()
    acc = evaluate_pretrained(name, n=n)
    acc["seconds"] = round(time.perf_counter() - t0, 1)
    claim = pretrained_info(name)["accuracy"].get("claim", {})
    ok = all(acc[k] <= v for k, v in claim.items())
    print(f"{name}: median {acc['median']:.2e}, p99 {acc['p99']:.2e}, max {acc['max']:.2e} on "
          f"{acc['samples']} fresh samples (seed {acc['seed']}), {acc['ood']} out of "
          f"distribution, {acc['seconds']:.1f} s; claim {claim}: {'met' if ok else 'NOT met'}",
          flush=True)
    return acc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("measure")
    m.add_argument("--name", default=None)
    m.add_argument("--n", type=int, default=None, help="samples (default: the test set's)")
    m.add_argument("--smoke", action="store_true")
    s = sub.add_parser("ship")
    s.add_argument("--name", required=True)
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--data", required=True, help="the training dataset (its spec is recorded)")
    s.add_argument("--scenario", required=True)
    s.add_argument("--description", required=True)
    s.add_argument("--claim", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--test-set", required=True, help="JSON: set, generator, N, n, seed")
    s.add_argument("--train-command", action="append", required=True)
    s.add_argument("--training", default="", help="how long training took, where, at what load")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.cmd == "measure":
        for name in [args.name] if args.name else pretrained():
            test_set = pretrained_info(name)["accuracy"].get("test_set")
            if not test_set and not args.name:  # e.g. paper-2x2-loop: held-out runs of its
                print(f"{name}: no test set in its metadata; its claim is checked by its own "
                      "test (tests/test_loop_set.py)", flush=True)  # own split, not fresh draws
                continue
            trajectories = (test_set or {}).get("set") in ("paper", "arz")
            measure(name, (1 if trajectories else 50) if args.smoke else args.n)
        return
    manifest = read_manifest(args.data)
    claim = {k: float(v) for k, v in (c.split("=", 1) for c in args.claim)}
    acc = {"claim": claim, "test_set": json.loads(args.test_set), "training": args.training}
    spec = dict(manifest["spec"], content_hash=manifest["content_hash"])
    write_pretrained(args.checkpoint, args.name, description=args.description,
                     scenario=args.scenario, dataset=spec, train_command=args.train_command,
                     accuracy=acc)
    l0 = load()
    acc["measured"] = measure(args.name, None)
    acc["measured"]["load"] = f"{l0} -> {load()}"
    path = write_pretrained(args.checkpoint, args.name, description=args.description,
                            scenario=args.scenario, dataset=spec,
                            train_command=args.train_command, accuracy=acc)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
