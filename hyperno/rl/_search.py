"""A small, resumable hyperparameter search for PPO on ``Hyperbolic2x2-v0``.

Each configuration is trained for one short budget with a search seed (``SEARCH_SEED0 + k``,
apart from the evaluation seeds 0, 1, 2 of the final runs) and scored on validation episodes
that are not the test episodes (noisy initial states at the training frequency, see
:func:`score_policy`). Layout of a search directory ``out``::

    out/search.json     the configurations (written first; a resumed search must match it)
    out/cfg<k>/seed<s>/ the training directory of configuration k (see ``hyperno.rl._ppo``)
    out/cfg<k>.json     its result: config, steps, training seconds, score, per-episode
                        numbers (written atomically once the configuration is done)

A killed search continues where it stopped: finished configurations (with a result file) are
not trained again, an interrupted one resumes from its last checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hyperno._validation import check_int, check_positive
from hyperno.envs._common import EnvOptionError
from hyperno.envs._hyperbolic import Hyperbolic2x2Options

from ._ppo import PPOConfig, RLTrainingError, _record, load_policy, make_env, train_seed

log = logging.getLogger(__name__)

SEARCH_VERSION = 1
SEARCH_SEED0 = 1000
"""Training seed of configuration k is ``SEARCH_SEED0 + k`` (the final runs use 0, 1, 2)."""
VALIDATION_SEEDS = (101, 102, 103)
"""Seeds of the validation episodes' initial-state noise."""
VALIDATION_NOISE = 0.05
"""Standard deviation of the noise added to ``u0 = sin(2 pi x)``, ``m0 = x`` per node."""

SPACE: dict[str, tuple[Any, ...]] = {
    "learning_rate": (5e-5, 1e-3),  # log-uniform
    "n_steps": (128, 256, 512),  # per environment; 8 environments
    "batch_size": (64, 128, 256, 512),
    "gamma": (0.99, 0.995, 0.998, 0.999),
    "gae_lambda": (0.9, 0.95, 0.98),
    "ent_coef": (0.0, 1e-4, 1e-3, 1e-2),
    "net_width": (64, 128, 256),
    "log_std_init": (-2.0, -1.0, -0.5, 0.0),
    "blowup": (5.0, 10.0, 50.0),
}
"""The search space: ``learning_rate`` log-uniform between its bounds, the rest uniform over
the listed values. Every sampled configuration uses ``VecNormalize`` and 8 environments.

``blowup`` is the training environment's blow-up factor (an episode ends once the norm passes
``blowup * (1 + norm0)``; evaluation always uses 1e3): with ``VecNormalize`` the observation
statistics are those of every state visited, and with episodes that run to 50 (1 + norm0) = 96
they are dominated by the blow-up tail (standard deviations of 40-60 per node against initial
values of order 1, measured in a first search), so the policy sees the states it must act on
as nearly zero. A lower factor ends a failing episode sooner and keeps the statistics on the
states near the start."""


TUNED: dict[str, Any] = {
    "omega0": 2.0, "N": 20, "T": 10.0, "scheme": "upwind2", "n_steps": 512, "batch_size": 128,
    "learning_rate": 0.000351, "gamma": 0.995, "blowup": 50.0, "checkpoint_every": 20480,
    "n_envs": 8, "n_epochs": 10, "gae_lambda": 0.98, "ent_coef": 0.01, "clip_range": 0.2,
    "net_width": 256, "log_std_init": -1.0, "normalize": True}
"""The best configuration of the 2026-12-22 search (``benchmarks/ppo_search.py --configs 8
--no-untuned --minutes 3``: configuration 5 of 8, the latest blow-up on the validation
episodes; benchmarks/RESULTS.md). Trained longer, seed 0 (15 min) still blew up and seed 1
(10 min) held the norm near 0.07 without converging."""


def tuned_config(**overrides: Any) -> PPOConfig:
    """:data:`TUNED` as a :class:`PPOConfig`, with ``overrides`` (e.g. ``timesteps``)."""
    return PPOConfig.from_fields(TUNED, **overrides)


def sample_configs(n: int, *, seed: int = 0, base: PPOConfig | None = None,
                   untuned: bool = True) -> list[PPOConfig]:
    """``n`` random configurations of :data:`SPACE` (seeded, reproducible), each on ``base``
    with ``normalize=True`` and ``n_envs=8``; with ``untuned``, configuration 0 is ``base``
    itself with stable-baselines3's defaults and no normalization (the old PPO row), and the
    ``n`` sampled ones follow it.
    """
    n = check_int("n", n, low=1, error=EnvOptionError)
    base = PPOConfig() if base is None else base
    rng = np.random.default_rng(check_int("seed", seed, low=0, error=EnvOptionError))
    out = [dataclasses.replace(base, n_steps=2048, batch_size=64, n_envs=1, normalize=False,
                               learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, ent_coef=0.0,
                               net_width=64, log_std_init=0.0)] if untuned else []
    while len(out) < n + untuned:
        lo, hi = SPACE["learning_rate"]
        pick = {k: v[int(rng.integers(len(v)))] for k, v in SPACE.items()
                if k != "learning_rate"}
        lr = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        pick["learning_rate"] = float(f"{lr:.3g}")
        if (pick["n_steps"] * 8) % pick["batch_size"]:
            continue  # cannot happen for this space; kept for a changed one
        out.append(dataclasses.replace(base, n_envs=8, normalize=True, **pick))
    return out


@dataclass(frozen=True)
class Episode:
    """One validation (or test) episode of a deterministic policy."""

    seed: int | None
    survived: bool
    t_end: float
    norm0: float
    final_norm: float

    @property
    def score(self) -> float:
        """``log10(norm0 / final_norm)`` when it did not blow up (decades of decay; at least
        about -3.3, the blow-up limit being 1e3 (1 + norm0)); ``-4 - (T - t_blowup)`` when it
        did (below any run that survived; a later blow-up scores higher)."""
        if self.survived:
            return math.log10(self.norm0 / max(self.final_norm, 1e-300))
        return -4.0 - (self.T - self.t_end)

    T: float = 10.0


def score_policy(model_file: str | Path, options: Hyperbolic2x2Options, *,
                 seeds: tuple[int, ...] = VALIDATION_SEEDS,
                 noise: float = VALIDATION_NOISE) -> list[Episode]:
    """The deterministic policy on validation episodes: ``u0 = sin(omega0 pi x)``, ``m0 = x``
    at the training ``omega0`` plus Gaussian noise of std ``noise`` per node, one episode per
    seed, with the environment's default blow-up factor (1e3) and ``options.T``."""
    policy = load_policy(model_file)
    opts = dataclasses.replace(options, noise=noise, blowup=1e3)
    eps = []
    for s in seeds:
        env = make_env(opts)
        run = _record(opts, env, policy, opts.omega0, 50, "ppo", None, reset_seed=s)
        env.close()
        n = run.result.norm()
        eps.append(Episode(s, run.blowup_t is None, float(run.result.t[-1]), float(n[0]),
                           float(n[-1]), T=opts.T))
    return eps


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


def result_path(out: str | Path, k: int) -> Path:
    """The result file of configuration ``k``."""
    return Path(out) / f"cfg{k}.json"


def run_search(out: str | Path, configs: list[PPOConfig], *, max_seconds: float,
               threads: int = 1) -> list[dict[str, Any]]:
    """Train and score each configuration (resumable; see the module doc).

    Parameters
    ----------
    out : path
        The search directory.
    configs : list of PPOConfig
        The configurations; ``timesteps`` of each is its step budget.
    max_seconds : float
        Training-time cap per configuration (s), over all sessions: whichever of it and
        ``timesteps`` comes first ends the configuration.
    threads : int
        torch CPU threads.

    Returns
    -------
    list of dict
        One result per configuration, in order (``score`` the mean episode score).

    Raises
    ------
    RLTrainingError
        ``out`` holds a search of other configurations.
    """
    check_positive("max_seconds", max_seconds, error=EnvOptionError)
    if not configs:
        raise EnvOptionError("configs is empty; give at least one configuration.",
                             name="configs", value=configs, allowed="a non-empty list")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec = {"version": SEARCH_VERSION, "max_seconds": max_seconds,
            "configs": [dataclasses.asdict(c) for c in configs]}
    spec_file = out / "search.json"
    if spec_file.exists():
        saved = json.loads(spec_file.read_text())
        if saved != spec:
            raise RLTrainingError(f"{out} holds a search of other configurations or budget "
                                  f"({spec_file}); use another directory.")
    else:
        _write_json(spec_file, spec)
    results = []
    for k, cfg in enumerate(configs):
        rfile = result_path(out, k)
        if rfile.exists():
            results.append(json.loads(rfile.read_text()))
            log.info("config %d: done before (score %.3f)", k, results[-1]["score"])
            continue
        seed = SEARCH_SEED0 + k
        d = out / f"cfg{k}"
        t0 = time.perf_counter()
        summary = train_seed(d, seed, cfg, resume=(d / f"seed{seed}" / "state.json").exists(),
                             max_seconds=max_seconds, threads=threads)
        eps = score_policy(summary.directory / "model.zip", cfg.env_options())
        score = float(np.mean([e.score for e in eps]))
        res = {"config": k, "seed": seed, "fields": dataclasses.asdict(cfg),
               "timesteps": summary.timesteps, "train_seconds": summary.seconds,
               "wall_seconds_this_session": time.perf_counter() - t0, "score": score,
               "episodes": [dataclasses.asdict(e) | {"score": e.score} for e in eps]}
        _write_json(rfile, res)
        log.info("config %d: %d steps in %.0f s, score %.3f", k, summary.timesteps,
                 summary.seconds, score)
        results.append(res)
    return results


def best_config(results: list[dict[str, Any]]) -> tuple[int, PPOConfig]:
    """The index and config of the highest-scoring result (the first of equal scores)."""
    k = int(np.argmax([r["score"] for r in results]))
    return results[k]["config"], PPOConfig.from_fields(results[k]["fields"])


def search_table(results: list[dict[str, Any]]) -> str:
    """A markdown table of the results: config, its fields, budget and score."""
    keys = ("normalize", "n_envs", "learning_rate", "n_steps", "batch_size", "gamma",
            "gae_lambda", "ent_coef", "net_width", "log_std_init", "blowup")
    lines = ["| cfg | " + " | ".join(keys) + " | steps | train s | validation: survived | "
             "t end (s, mean) | final norm (median) | score |",
             "|" + "---|" * (len(keys) + 7)]
    for r in results:
        f = r["fields"]
        eps = r["episodes"]
        alive = [e["final_norm"] for e in eps if e["survived"]]
        lines.append(f"| {r['config']} | " + " | ".join(f"{f[k]:g}" if not isinstance(f[k], bool)
                                                        else str(f[k]) for k in keys)
                     + f" | {r['timesteps']} | {r['train_seconds']:.0f} | "
                     f"{len(alive)} of {len(eps)} | "
                     f"{np.mean([e['t_end'] for e in eps]):.3f} | "
                     + (f"{np.median(alive):.3g}" if alive else "-")
                     + f" | {r['score']:.3f} |")
    return "\n".join(lines)
