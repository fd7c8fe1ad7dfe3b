"""Cost of one environment step: ``Hyperbolic2x2-v0`` (target <= 100 us at N = 20) and ARZ-v0.

``python benchmarks/env_step.py`` times ``env.step`` on the unwrapped environments (no
gymnasium checker wrappers) over full or partial episodes with a fixed small action, best of
several repetitions, and the plant step underneath (``Linear2x2Plant.step`` + ``settle``, which
the env replaces by its linear map) for comparison. ``--smoke`` runs fewer repetitions.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import hyperno.envs  # noqa: F401  (registers the ids)
from hyperno.discretize import PlantState


def best_step_us(env: gym.Env, steps: int, reps: int) -> float:
    a = np.array([0.01], dtype=np.float32)
    best = np.inf
    for _ in range(reps):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            if env.step(a)[2]:
                env.reset(seed=0)
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


def plant_step_us(env: gym.Env, steps: int, reps: int) -> float:
    plant, dt = env.plant, env.options.dt
    s = PlantState(*env.state)
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(steps):
            plant.settle(plant.step(s, 0.01, dt))
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--smoke", action="store_true")
    args = p.parse_args()
    reps = 2 if args.smoke else 7
    print("| env | N | scheme | env.step us | plant step us (no linear map) |")
    print("|---|---|---|---|---|")
    for N in (20, 80):
        for scheme in ("upwind2", "upwind1"):
            env = gym.make("Hyperbolic2x2-v0", N=N, scheme=scheme, dt=0.005 if N == 20 else
                           0.001).unwrapped
            env.reset(seed=0)
            print(f"| Hyperbolic2x2-v0 | {N} | {scheme} | {best_step_us(env, 300, reps):.1f} | "
                  f"{plant_step_us(env, 300, reps):.1f} |")
    for scheme in ("rusanov", "muscl"):
        env = gym.make("ARZ-v0", scheme=scheme).unwrapped
        print(f"| ARZ-v0 | 100 cells | {scheme} | {best_step_us(env, 300, reps):.1f} | - |")


if __name__ == "__main__":
    main()
