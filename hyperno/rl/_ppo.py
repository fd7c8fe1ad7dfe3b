"""PPO (stable-baselines3) on ``Hyperbolic2x2-v0``, and its comparison with adaptive control.

The paper's RL comparison (Section 5.1 E): PPO trained at :math:`\\omega_0 = 2`, tested with
:math:`u_0 = \\sin(\\omega_0 \\pi x)` at :math:`\\omega_0 = 2` and 10, against the adaptive
controller with exact kernels (:func:`hyperno.simulate` with
:class:`hyperno.AdaptiveBackstepping`) on the same plant, grid, scheme, ``dt`` and ``T``.

Layout of a training directory ``out``::

    out/seed<k>/model.zip     the latest checkpoint (policy, optimizer, step count)
    out/seed<k>/vecnormalize.pkl  the observation/reward statistics of that checkpoint
                              (``PPOConfig(normalize=True)`` only; frozen at evaluation)
    out/seed<k>/state.json    format version, config, timesteps done, training seconds
                              (wall) and training CPU seconds (``cpu_seconds``, this
                              process's CPU time inside ``learn``, summed over sessions)
    out/seed<k>/curve.csv     one row per finished training episode (the training curve)

stable-baselines3 and torch are imported only by the functions that need them
(``pip install -e '.[rl]'``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import HypernoError, check_int, check_positive, check_real
from hyperno.envs._common import EnvOptionError
from hyperno.envs._hyperbolic import ENV_ID, Hyperbolic2x2Options

log = logging.getLogger(__name__)

STATE_VERSION = 1
VECNORMALIZE = "vecnormalize.pkl"
"""The file of a checkpoint's ``VecNormalize`` statistics, beside ``model.zip``."""
CURVE_FIELDS = ("timesteps", "episode", "return", "length", "final_norm", "blowup", "seconds")


class RLTrainingError(HypernoError, ValueError):
    """A training directory cannot be used (exists without ``resume``, was trained with other
    settings, has no checkpoint): a bad input, hence also a ``ValueError``."""


@dataclass(frozen=True, kw_only=True)
class PPOConfig:
    """What a PPO run trains on and with (stable-baselines3 defaults unless stated)."""

    timesteps: int = 200_000
    """Environment steps per seed (>= ``n_steps``; PPO trains whole rollouts, so a value that
    is not a multiple of ``n_steps`` trains up to the next multiple, with a notice)."""
    omega0: float = 2.0
    """Training frequency of :math:`u_0 = \\sin(\\omega_0 \\pi x)` (the paper's 2)."""
    N: int = 20
    """Grid intervals of the environment (its observation has 2(N+1) values)."""
    T: float = 10.0
    """Episode length (s)."""
    scheme: str = "upwind2"
    """Plant scheme of the environment."""
    n_steps: int = 2048
    """Environment steps per PPO rollout (>= 2)."""
    batch_size: int = 64
    """PPO minibatch size (>= 2, a divisor of ``n_steps``)."""
    learning_rate: float = 3e-4
    """Adam learning rate (> 0)."""
    gamma: float = 0.99
    """Discount factor (0 < gamma <= 1)."""
    blowup: float = 50.0
    """Blow-up factor of the training environment (see :class:`Hyperbolic2x2Options`): an
    episode ends once the norm passes ``blowup * (1 + norm0)`` (96 at omega0 = 2). Lower than
    the environment's default 1e3, so a failing episode ends sooner (the open loop crosses it at
    t = 2 s instead of 3.4 s) and its return is not dominated by one step; the exact-kernel
    adaptive controller peaks at 30 on this plant, below it. Evaluation uses the default."""
    checkpoint_every: int = 20_480
    """Write a checkpoint after the rollout that passes every this many steps (>= 1)."""
    n_envs: int = 1
    """Environments stepped side by side in one process (``DummyVecEnv``, 1..64): the policy
    runs once per step for all of them, which is most of a step's cost at N = 20. A rollout
    holds ``n_steps * n_envs`` transitions."""
    n_epochs: int = 10
    """Passes over each rollout (>= 1)."""
    gae_lambda: float = 0.95
    """GAE lambda (0 < lambda <= 1)."""
    ent_coef: float = 0.0
    """Entropy bonus weight (>= 0)."""
    clip_range: float = 0.2
    """PPO's probability-ratio clip (> 0)."""
    net_width: int = 64
    """Units in each of the two hidden layers of the policy and of the value network
    (separate networks, tanh, as stable-baselines3's ``MlpPolicy``; 4..1024)."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy in the rescaled action
    [-1, 1] (0: std 1, i.e. 20 in ``U``; -1: 7.4; finite, in [-5, 2])."""
    normalize: bool = False
    """Wrap the environments in ``VecNormalize``: observations standardized by running
    mean and variance (clipped at 10 standard deviations), rewards divided by the running
    standard deviation of the discounted return. The statistics are saved beside every
    checkpoint (``vecnormalize.pkl``) and frozen when the policy is evaluated."""

    def __post_init__(self) -> None:
        err = EnvOptionError
        check_int("timesteps", self.timesteps, low=1, error=err)
        check_int("n_steps", self.n_steps, low=2, error=err)
        check_int("n_envs", self.n_envs, low=1, high=64, error=err)
        check_int("n_epochs", self.n_epochs, low=1, error=err)
        check_int("net_width", self.net_width, low=4, high=1024, error=err)
        check_real("gae_lambda", self.gae_lambda, low=0.0, low_open=True, high=1.0, error=err)
        check_positive("ent_coef", self.ent_coef, allow_zero=True, error=err)
        check_positive("clip_range", self.clip_range, error=err)
        check_real("log_std_init", self.log_std_init, low=-5.0, high=2.0, error=err)
        if not isinstance(self.normalize, bool):
            raise err(f"normalize = {self.normalize!r} must be True or False.",
                      name="normalize", value=self.normalize, allowed="True or False")
        check_int("batch_size", self.batch_size, low=2, error=err)
        check_int("checkpoint_every", self.checkpoint_every, low=1, error=err)
        what = "n_steps" if self.n_envs == 1 else "n_steps * n_envs"
        if self.batch_size > self.rollout or self.rollout % self.batch_size:
            raise err(f"batch_size = {self.batch_size} must divide {what} = {self.rollout} "
                      "(PPO splits each rollout into minibatches of batch_size; a larger or "
                      f"non-dividing one is cut short); use a divisor of {what}.",
                      name="batch_size", value=self.batch_size,
                      allowed=f"a divisor of {what} = {self.rollout}")
        if self.timesteps < self.rollout:
            raise err(f"timesteps = {self.timesteps} is below {what} = {self.rollout}: PPO "
                      f"trains whole rollouts, so it would train {self.rollout} steps; use "
                      f"timesteps >= {what} or a smaller n_steps.", name="timesteps",
                      value=self.timesteps, allowed=f">= {what} = {self.rollout}")
        check_positive("learning_rate", self.learning_rate, error=err)
        check_real("gamma", self.gamma, low=0.0, low_open=True, high=1.0, error=err)
        self.env_options()  # validates omega0, N, T, scheme

    @property
    def rollout(self) -> int:
        """Environment steps per rollout, ``n_steps * n_envs``."""
        return self.n_steps * self.n_envs

    def env_options(self) -> Hyperbolic2x2Options:
        """The environment's options."""
        return Hyperbolic2x2Options(omega0=self.omega0, N=self.N, T=self.T, scheme=self.scheme,
                                    blowup=self.blowup)

    def training_fields(self) -> dict[str, Any]:
        """The fields a resumed run must share (all but ``timesteps``)."""
        d = dataclasses.asdict(self)
        d.pop("timesteps")
        return d

    def ppo_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of stable-baselines3's ``PPO`` for this config."""
        w = self.net_width
        return {"n_steps": self.n_steps, "batch_size": self.batch_size,
                "learning_rate": self.learning_rate, "gamma": self.gamma,
                "gae_lambda": self.gae_lambda, "ent_coef": self.ent_coef,
                "clip_range": self.clip_range, "n_epochs": self.n_epochs,
                "policy_kwargs": {"net_arch": {"pi": [w, w], "vf": [w, w]},
                                  "log_std_init": self.log_std_init}}

    @classmethod
    def from_fields(cls, fields: dict[str, Any], **overrides: Any) -> PPOConfig:
        """A config from a saved ``training_fields()`` dict (one written before a field
        existed takes that field's default), with ``overrides``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(fields) - names)
        if unknown:
            raise RLTrainingError(f"unknown PPO config fields {unknown}; this hyperno knows "
                                  f"{sorted(names)}.")
        return cls(**(fields | overrides))


def make_env(options: Hyperbolic2x2Options, **overrides: Any) -> gym.Env:
    """``Hyperbolic2x2-v0`` with the action rescaled to [-1, 1] (what the policy outputs).

    stable-baselines3 clips a Gaussian policy's sample to this box before it is rescaled, so
    the plant never sees more than ``+-u_max``."""
    import hyperno.envs  # noqa: F401  (registers the id)

    kw = dataclasses.asdict(options) | overrides
    one = np.ones(1, dtype=np.float32)  # float32 bounds, as the action space's own
    return gym.wrappers.RescaleAction(gym.make(ENV_ID, **kw), -one, one)


def make_vec_env(config: PPOConfig, *, vecnormalize: str | Path | None = None) -> Any:
    """The training environments of ``config``: ``n_envs`` copies in a ``DummyVecEnv``
    (each in a ``Monitor``), in a ``VecNormalize`` when ``config.normalize``.

    ``vecnormalize`` (a saved ``vecnormalize.pkl``) restores the statistics of a checkpoint,
    still updating (training)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    options = config.env_options()
    venv = DummyVecEnv([lambda: Monitor(make_env(options))] * config.n_envs)
    if not config.normalize:
        return venv
    if vecnormalize is not None:
        return _load_vecnormalize(vecnormalize, venv, training=True)
    return VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, clip_reward=10.0,
                        gamma=config.gamma)


def _load_vecnormalize(path: str | Path, venv: Any, *, training: bool) -> Any:
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if not path.exists():
        raise RLTrainingError(f"no normalization statistics at {path} (the run was trained "
                              "with normalize=True); restore it or train that seed again.")
    try:
        vn = VecNormalize.load(str(path), venv)
    except (EOFError, pickle.UnpicklingError, AttributeError, ValueError) as exc:
        raise RLTrainingError(f"{path} is corrupt or truncated, not a VecNormalize file "
                              f"({type(exc).__name__}: {exc}).") from None
    vn.training = training
    vn.norm_reward = training and vn.norm_reward
    return vn


@dataclass(frozen=True)
class TrainSummary:
    """One seed's training: steps done, training seconds (wall, all sessions), where it is,
    and its training CPU seconds (process CPU time, all sessions)."""

    seed: int
    timesteps: int
    seconds: float
    directory: Path
    cpu_seconds: float = float("nan")

    def __str__(self) -> str:
        return (f"seed {self.seed}: {self.timesteps} steps in {self.seconds:.0f} s wall, "
                f"{self.cpu_seconds / 60:.1f} CPU-min ({self.directory})")


def cpu_seconds_of(state: dict[str, Any]) -> float:
    """The training CPU seconds of a ``state.json`` (all sessions).

    A state written before CPU time was recorded has none; its wall seconds stand in (an upper
    bound for a one-thread run, whose CPU time cannot exceed its wall time), so a CPU-time
    cap on a resumed old run errs towards stopping early."""
    return float(state.get("cpu_seconds", state["seconds"]))


def _callback(curve: Path, t_prior: float, t_start: float, cfg: PPOConfig, save: Any,
              max_seconds: float | None, episode0: int, *, cpu_prior: float = 0.0,
              cpu_start: float = 0.0, max_cpu_seconds: float | None = None) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Curve(BaseCallback):
        """Appends each finished episode to the curve, checkpoints, stops at the time caps
        (wall and CPU, whichever comes first)."""

        def _on_training_start(self) -> None:
            self.ret = np.zeros(cfg.n_envs)
            self.episode = episode0
            self.last_ckpt = self.model.num_timesteps
            self.file = curve.open("a", newline="")
            self.writer = csv.writer(self.file)

        def _on_step(self) -> bool:
            env = self.training_env
            # the environment's own reward, not the normalized one PPO learns from
            raw = (env.get_original_reward() if hasattr(env, "get_original_reward")
                   else self.locals["rewards"])
            self.ret += np.asarray(raw, dtype=np.float64).reshape(-1)
            for i in np.flatnonzero(self.locals["dones"]):
                info = self.locals["infos"][i]
                self.episode += 1
                self.writer.writerow([self.model.num_timesteps, self.episode,
                                      f"{self.ret[i]:.6g}", info["step"], f"{info['norm']:.6g}",
                                      int(info["blowup"]),
                                      f"{t_prior + time.perf_counter() - t_start:.2f}"])
                self.file.flush()
                self.ret[i] = 0.0
            elapsed = t_prior + time.perf_counter() - t_start
            if max_seconds is not None and elapsed >= max_seconds:
                return False
            return (max_cpu_seconds is None
                    or cpu_prior + time.process_time() - cpu_start < max_cpu_seconds)

        def _on_rollout_end(self) -> None:
            if self.model.num_timesteps - self.last_ckpt >= cfg.checkpoint_every:
                save()
                self.last_ckpt = self.model.num_timesteps

        def _on_training_end(self) -> None:
            self.file.close()

    return Curve()


def train_seed(out: str | Path, seed: int, config: PPOConfig, *, resume: bool = False,
               max_seconds: float | None = None, threads: int = 1,
               max_cpu_seconds: float | None = None) -> TrainSummary:
    """Train (or resume) PPO for one seed; checkpoints under ``out/seed<seed>``.

    Parameters
    ----------
    out : path
        Training directory (see the module doc).
    seed : int
        Seed of the policy's weights, its sampling and the environment.
    config : PPOConfig
    resume : bool
        Continue from ``out/seed<seed>/model.zip`` up to ``config.timesteps`` (a larger
        ``timesteps`` than before trains further). The config must otherwise be the same. The
        curve's rows written after the checkpoint (by a run stopped between checkpoints) are
        dropped first, since those steps are trained again. The continued run is seeded from
        ``seed`` and the checkpoint's step count, so resuming one checkpoint twice gives the
        same curve; it is not bit-identical to an uninterrupted run (the rollout in progress
        and the environment's generator are not saved).
    max_seconds : float, optional
        Stop (with a checkpoint) once this seed has trained this long (wall clock), over all
        sessions.
    threads : int
        torch CPU threads.
    max_cpu_seconds : float, optional
        Stop (with a checkpoint) once this seed's training has used this much process CPU
        time (``time.process_time``: user + system time of all the process's threads, inside
        ``learn`` only), over all sessions. Unlike the wall clock it does not count the time
        the process waits for a loaded machine, so it is the fair budget on a shared one.
        With ``max_seconds`` too, whichever is reached first stops the run. The check runs at
        every environment step; stopping drops the rollout in progress (PPO trains whole
        rollouts), so the last rollout's CPU time is spent but not trained on.

    Returns
    -------
    TrainSummary
    """
    import torch
    from stable_baselines3 import PPO

    seed = check_int("seed", seed, low=0, error=EnvOptionError)
    if max_seconds is not None:
        check_positive("max_seconds", max_seconds, error=EnvOptionError)
    if max_cpu_seconds is not None:
        check_positive("max_cpu_seconds", max_cpu_seconds, error=EnvOptionError)
    torch.set_num_threads(check_int("threads", threads, low=1, error=EnvOptionError))
    d = Path(out) / f"seed{seed}"
    state_file, model_file, curve = d / "state.json", d / "model.zip", d / "curve.csv"
    vn_file = d / VECNORMALIZE
    if state_file.exists():
        if not resume:
            raise RLTrainingError(f"{d} already holds a run; pass resume=True (--resume) to "
                                  "continue it, or choose another output directory.")
        state = read_state(state_file)
        saved = PPOConfig.from_fields(state["config"]).training_fields()
        if saved != config.training_fields():
            diff = {k: (v, config.training_fields()[k]) for k, v in saved.items()
                    if config.training_fields().get(k) != v}
            raise RLTrainingError(f"{d} was trained with other settings (saved, given): {diff}")
        env = make_vec_env(config, vecnormalize=vn_file if config.normalize else None)
        model = load_model(model_file, env)
        t_prior, episode0 = float(state["seconds"]), int(state["episodes"])
        cpu_prior = cpu_seconds_of(state)
        done = int(model.num_timesteps)
        _truncate_curve(curve, done, episode0)
        # the continuation depends only on the checkpoint (not on what ran before in this
        # process): resuming the same checkpoint twice trains the same steps
        model.set_random_seed(int(np.random.SeedSequence([seed, done]).generate_state(1)[0]))
        log.info("seed %d: resuming at %d steps", seed, done)
    else:
        if model_file.exists():
            raise RLTrainingError(f"{d} holds {model_file.name} but no {state_file.name}; it is "
                                  "incomplete and cannot be resumed or overwritten; restore "
                                  f"{state_file.name} or choose another output directory.")
        if resume:
            log.warning("seed %d: nothing to resume in %s (no checkpoint); training from "
                        "scratch", seed, d)
        d.mkdir(parents=True, exist_ok=True)
        env = make_vec_env(config)
        model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                    **config.ppo_kwargs())
        with curve.open("w", newline="") as f:
            csv.writer(f).writerow(CURVE_FIELDS)
        t_prior, episode0, cpu_prior = 0.0, 0, 0.0
    t_start, cpu_start = time.perf_counter(), time.process_time()
    cb = None
    saved_at = [-1]  # the step count of the last checkpoint written by this call

    def save() -> None:
        tmp = d / "model.tmp.zip"
        model.save(tmp)
        if config.normalize:  # both written before either replaces its file
            tmp_vn = d / (VECNORMALIZE + ".tmp")
            env.save(str(tmp_vn))
            tmp_vn.replace(vn_file)
        tmp.replace(model_file)
        state = {"version": STATE_VERSION, "config": config.training_fields(),
                 "timesteps": int(model.num_timesteps),
                 "seconds": t_prior + time.perf_counter() - t_start,
                 "cpu_seconds": cpu_prior + time.process_time() - cpu_start,
                 "episodes": cb.episode if cb is not None and hasattr(cb, "episode")
                 else episode0}
        tmp_state = d / "state.tmp.json"
        tmp_state.write_text(json.dumps(state, indent=1))
        tmp_state.replace(state_file)
        saved_at[0] = int(model.num_timesteps)
        log.info("seed %d: checkpoint at %d steps", seed, model.num_timesteps)

    remaining = config.timesteps - int(model.num_timesteps)
    if remaining > 0 and (max_seconds is None or t_prior < max_seconds) and (
            max_cpu_seconds is None or cpu_prior < max_cpu_seconds):
        if remaining % config.rollout:
            log.info("seed %d: PPO trains whole rollouts of %s = %d: %d steps in all, not "
                     "%d", seed, "n_steps" if config.n_envs == 1 else "n_steps * n_envs",
                     config.rollout, int(model.num_timesteps)
                     + config.rollout * -(-remaining // config.rollout), config.timesteps)
        cb = _callback(curve, t_prior, t_start, config, save, max_seconds, episode0,
                       cpu_prior=cpu_prior, cpu_start=cpu_start,
                       max_cpu_seconds=max_cpu_seconds)
        model.learn(total_timesteps=remaining, callback=cb, reset_num_timesteps=False)
        if int(model.num_timesteps) != saved_at[0]:  # not just written by the last rollout
            save()
    elif not state_file.exists():
        save()
    state = read_state(state_file)
    env.close()
    return TrainSummary(seed, int(state["timesteps"]), float(state["seconds"]), d,
                        cpu_seconds_of(state))


def read_state(state_file: str | Path) -> dict[str, Any]:
    """The ``state.json`` of a seed (format version, config, timesteps, seconds, episodes).

    Raises
    ------
    RLTrainingError
        If the file is missing, not valid JSON (corrupt or truncated), or of another format.
    """
    state_file = Path(state_file)
    if not state_file.exists():
        raise RLTrainingError(f"no trained run at {state_file.parent} ({state_file.name} is "
                              "missing); train it first.")
    try:
        state = json.loads(state_file.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RLTrainingError(f"{state_file} is corrupt or truncated (not valid JSON: {exc}); "
                              "restore it or train that seed again in a new directory."
                              ) from None
    keys = ("version", "config", "timesteps", "seconds", "episodes")
    if not isinstance(state, dict) or any(k not in state for k in keys):
        raise RLTrainingError(f"{state_file} is not a training state of hyperno (it must hold "
                              f"{', '.join(keys)}).")
    if state["version"] != STATE_VERSION:
        raise RLTrainingError(f"{state_file} has format version {state['version']!r}; "
                              f"this hyperno reads {STATE_VERSION}.")
    return state


def load_model(model_file: str | Path, env: gym.Env | None = None) -> Any:
    """The PPO checkpoint ``model_file`` (on the CPU), bound to ``env`` when given.

    Raises
    ------
    RLTrainingError
        If the file is missing, or corrupt or truncated (not a readable checkpoint).
    """
    import pickle
    import zipfile

    from stable_baselines3 import PPO

    model_file = Path(model_file)
    if not model_file.exists():
        raise RLTrainingError(f"no checkpoint at {model_file}; train that seed first.")
    try:
        return PPO.load(model_file, env=env, device="cpu")
    except (ValueError, KeyError, EOFError, RuntimeError, AssertionError, zipfile.BadZipFile,
            pickle.UnpicklingError) as exc:  # AssertionError: SB3's "No data found" check
        raise RLTrainingError(f"{model_file} is corrupt or truncated, not a readable PPO "
                              f"checkpoint ({type(exc).__name__}: {exc}); restore it or train "
                              "that seed again in a new directory.") from None


def _truncate_curve(curve: Path, timesteps: int, episodes: int) -> None:
    """Drop the rows of ``curve`` written after the checkpoint at ``timesteps`` (a run stopped
    between checkpoints wrote them; the resumed run trains those steps again), atomically.

    Raises
    ------
    RLTrainingError
        If the curve is missing or does not hold the checkpoint's ``episodes`` episodes.
    """
    if not curve.exists():
        raise RLTrainingError(f"{curve} is missing; the run cannot be resumed with its training "
                              "curve (train into a new directory).")
    with curve.open(newline="") as f:
        rows = list(csv.reader(f))
    try:
        if tuple(rows[0]) != CURVE_FIELDS:
            raise ValueError("header")
        col = CURVE_FIELDS.index("timesteps")
        kept = [r for r in rows[1:] if int(r[col]) <= timesteps]
        last = int(kept[-1][CURVE_FIELDS.index("episode")]) if kept else 0
    except (IndexError, ValueError):
        raise RLTrainingError(f"{curve} is not a training curve of this hyperno (header "
                              f"{', '.join(CURVE_FIELDS)}); cannot resume it.") from None
    if last != episodes or len(kept) != episodes:
        raise RLTrainingError(f"{curve} holds {len(kept)} episodes up to the checkpoint at "
                              f"{timesteps} steps, but the checkpoint's state.json counts "
                              f"{episodes}; the directory is inconsistent, cannot resume it.")
    if len(kept) == len(rows) - 1:
        return
    log.info("%s: dropping %d episodes written after the checkpoint at %d steps", curve,
             len(rows) - 1 - len(kept), timesteps)
    tmp = curve.with_name(curve.stem + ".tmp.csv")
    with tmp.open("w", newline="") as f:
        csv.writer(f).writerows([rows[0], *kept])
    tmp.replace(curve)


def read_curve(out: str | Path, seed: int) -> dict[str, NDArray[np.float64]]:
    """The training curve of one seed: columns of ``curve.csv`` as arrays."""
    path = Path(out) / f"seed{seed}" / "curve.csv"
    if not path.exists():
        raise RLTrainingError(f"no training curve at {path}; train that seed first.")
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in CURVE_FIELDS}


# evaluation --------------------------------------------------------------------------------
TEST_OMEGAS = (2.0, 10.0)
"""The paper's test frequencies."""


@dataclass(frozen=True, eq=False)
class Run:
    """One evaluated closed-loop run.

    Attributes
    ----------
    controller : str
        ``"ppo"``, ``"adaptive"`` (exact kernels) or ``"open-loop"``.
    omega0 : float
    seed : int or None
        The PPO seed (None for the deterministic controllers).
    result : SimulationResult
        Recorded states (``u``, ``m`` shape (n_t, N+1)), ``t`` (s) and ``U``.
    blowup_t : float or None
        When the norm passed the environment's blow-up limit (s), else None.
    options : Hyperbolic2x2Options
        The environment (plant, grid, scheme, dt, T) it ran on.
    """

    controller: str
    omega0: float
    seed: int | None
    result: Any
    blowup_t: float | None
    options: Hyperbolic2x2Options

    def metrics(self) -> dict[str, float]:
        """``final_norm`` (at T; NaN after a blow-up), ``peak_norm`` and ``blowup_t``."""
        n = self.result.norm()
        return {"final_norm": float("nan") if self.blowup_t is not None else float(n[-1]),
                "peak_norm": float(n.max()),
                "blowup_t": float("nan") if self.blowup_t is None else self.blowup_t}


def _record(options: Hyperbolic2x2Options, env: Any, policy: Any, omega0: float,
            record_every: int, name: str, seed: int | None, *, reset_seed: int = 0) -> Run:
    from hyperno.discretize import SimulationResult

    base = env.unwrapped
    obs, info = env.reset(seed=reset_seed, options={"omega0": omega0})
    t, us, ms, Us = [0.0], [base.state[0]], [base.state[1]], [0.0]
    blowup_t = None
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if info["step"] % record_every == 0 or terminated or truncated:
            t.append(info["t"])
            us.append(base.state[0])
            ms.append(base.state[1])
            Us.append(info["U"])
        if terminated:
            blowup_t = float(info["t"])
        if terminated or truncated:
            break
    res = SimulationResult(t=np.array(t), x=base.x.copy(), u=np.array(us), m=np.array(ms),
                           U=np.array(Us), controller=name, scheme=options.scheme)
    return Run(name, omega0, seed, res, blowup_t, options)


def load_policy(model_file: str | Path) -> Any:
    """The deterministic policy of a checkpoint: a function from one observation (shape
    (2(N+1),), float32) to the rescaled action (shape (1,)).

    When ``vecnormalize.pkl`` lies beside ``model_file`` (a ``normalize=True`` run), the
    observation is standardized with its statistics, frozen: evaluating does not update them.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv

    model_file = Path(model_file)
    model = load_model(model_file)
    vn_file = model_file.with_name(VECNORMALIZE)
    state_file = model_file.with_name("state.json")
    normalized = vn_file.exists() or (state_file.exists() and bool(
        read_state(state_file)["config"].get("normalize", False)))
    if not normalized:
        return lambda o: model.predict(o, deterministic=True)[0]
    n = int(np.prod(model.observation_space.shape))
    N = n // 2 - 1
    vn = _load_vecnormalize(vn_file, DummyVecEnv([lambda: make_env(
        Hyperbolic2x2Options(N=N))]), training=False)
    if vn.observation_space.shape != model.observation_space.shape:
        raise RLTrainingError(f"{vn_file} normalizes observations of shape "
                              f"{vn.observation_space.shape}, the policy takes "
                              f"{model.observation_space.shape}; they are not of one run.")

    def policy(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        return model.predict(vn.normalize_obs(obs), deterministic=True)[0]

    policy.vecnormalize = vn  # type: ignore[attr-defined]  (for tests and inspection)
    return policy


def rollout_ppo(model_file: str | Path, options: Hyperbolic2x2Options, omega0: float, *,
                seed: int | None = None, record_every: int = 10) -> Run:
    """The deterministic PPO policy of ``model_file`` on one episode at ``omega0`` (its
    ``VecNormalize`` statistics, when saved beside it, frozen; :func:`load_policy`).

    The environment uses ``options`` (the default blow-up factor 1e3 unless given)."""
    env = make_env(options)
    run = _record(options, env, load_policy(model_file), omega0, record_every, "ppo", seed)
    env.close()
    return run


def rollout_open_loop(options: Hyperbolic2x2Options, omega0: float, *,
                      record_every: int = 10) -> Run:
    """U = 0 on the environment (the reference the controllers improve on)."""
    env = make_env(options)
    zero = np.zeros(1, dtype=np.float32)
    run = _record(options, env, lambda o: zero, omega0, record_every, "open-loop", None)
    env.close()
    return run


def rollout_adaptive(options: Hyperbolic2x2Options, omega0: float, *,
                     record_every: int = 10, provider: Any = None,
                     name: str = "adaptive") -> Run:
    """The adaptive controller (:func:`hyperno.simulate` with
    :class:`hyperno.AdaptiveBackstepping` and the ``paper-2x2`` scenario's adaptation
    options; exact kernels, or ``provider``'s, e.g. a :class:`hyperno.learn.NetworkKernels`)
    on the environment's plant, grid, scheme, ``dt``, ``T`` and blow-up rule.

    ``simulate`` recomputes ``U`` at each Runge-Kutta stage rather than holding it over the
    step as the environment does; both are the same plant discretization otherwise.
    """
    from hyperno import AdaptiveBackstepping, SimulationBlowUp, simulate
    from hyperno._scenarios import paper_2x2_scenario

    sc = paper_2x2_scenario()
    kw = {} if provider is None else {"provider": provider}
    try:
        res = simulate(sc.plant, AdaptiveBackstepping(options=sc.adaptation, **kw), T=options.T,
                       dt=options.dt, N=options.N, u0=lambda x: np.sin(omega0 * np.pi * x),
                       m0=lambda x: x, scheme=options.scheme, record_every=record_every,
                       blowup=options.blowup)
        blowup_t = None
    except SimulationBlowUp as exc:
        res, blowup_t = exc.result, float(exc.result.t[-1])
    return Run(name, omega0, None, res, blowup_t, options)


def _mean_std(values: list[float]) -> str:
    v = np.array([x for x in values if np.isfinite(x)])
    if v.size == 0:
        return "-"
    if len(values) == 1:
        return f"{v[0]:.3g}"
    return f"{v.mean():.3g} +- {v.std(ddof=1) if v.size > 1 else 0.0:.2g}"


def comparison_table(runs: list[Run]) -> str:
    """A markdown table: per controller and omega0, the blow-ups and their time, the norm at T
    (over the runs that did not blow up) and the peak norm, each as mean +- sample std."""
    lines = ["| controller | omega0 | runs | blow-ups (t) | blow-up t (s) | norm at T "
             "| peak norm |", "|---|---|---|---|---|---|---|"]
    keys = []
    for r in runs:
        if (r.controller, r.omega0) not in keys:
            keys.append((r.controller, r.omega0))
    for name, w in keys:
        group = [r for r in runs if r.controller == name and r.omega0 == w]
        ms = [r.metrics() for r in group]
        blown = [m["blowup_t"] for m in ms if np.isfinite(m["blowup_t"])]
        bl = f"{len(blown)}" + (f" ({', '.join(f'{b:.2f} s' for b in blown)})" if blown else "")
        lines.append(f"| {name} | {w:g} | {len(group)} | {bl} | "
                     f"{_mean_std([m['blowup_t'] for m in ms])} | "
                     f"{_mean_std([m['final_norm'] for m in ms])} | "
                     f"{_mean_std([m['peak_norm'] for m in ms])} |")
    return "\n".join(lines)


def write_runs_csv(runs: list[Run], path: str | Path) -> Path:
    """One row per run: controller, omega0, seed and the :meth:`Run.metrics`."""
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["controller", "omega0", "seed", "final_norm", "peak_norm", "blowup_t"])
        for r in runs:
            m = r.metrics()
            w.writerow([r.controller, r.omega0, "" if r.seed is None else r.seed,
                        f"{m['final_norm']:.6g}", f"{m['peak_norm']:.6g}",
                        f"{m['blowup_t']:.6g}"])
    return path


def evaluate(out: str | Path, seeds: list[int] | tuple[int, ...], *,
             omegas: tuple[float, ...] = TEST_OMEGAS, record_every: int = 10,
             options: Hyperbolic2x2Options | None = None) -> list[Run]:
    """PPO (each seed's latest checkpoint), the adaptive controller and the open loop at each
    ``omega0``; the environment is the training one (``state.json``) with the default blow-up
    factor, unless ``options`` is given."""
    runs: list[Run] = []
    states = [read_state(Path(out) / f"seed{s}" / "state.json") for s in seeds]
    for s in seeds:  # every checkpoint readable before any run
        load_model(Path(out) / f"seed{s}" / "model.zip")
    if options is None:
        fields = states[0]["config"]
        options = Hyperbolic2x2Options(N=fields["N"], T=fields["T"], scheme=fields["scheme"])
    for w in omegas:
        runs.append(rollout_adaptive(options, w, record_every=record_every))
        runs.append(rollout_open_loop(options, w, record_every=record_every))
        for s in seeds:
            runs.append(rollout_ppo(Path(out) / f"seed{s}" / "model.zip", options, w, seed=s,
                                    record_every=record_every))
    return runs


def plot_comparison(runs: list[Run], path: str | Path, *, seed: int | None = None) -> Path:
    """The paper's comparison figure: u(x, t) under the adaptive controller and under PPO
    (seed ``seed``, default the first) at each omega0, and the norms of all runs."""
    from hyperno._plots import _heat, _plt, _save

    plt = _plt()
    omegas = sorted({r.omega0 for r in runs})
    ppo_seeds = sorted({r.seed for r in runs if r.controller == "ppo"})
    seed = ppo_seeds[0] if seed is None and ppo_seeds else seed
    # two-line titles (what, then omega0 and the blow-up) so that adjacent panels' titles
    # keep apart; 15 x 4.6 inches per row at 110 dpi: 1650 px wide
    fig, axs = plt.subplots(len(omegas), 3, figsize=(15, 4.6 * len(omegas)), squeeze=False)
    for i, w in enumerate(omegas):
        for j, (name, s) in enumerate((("adaptive", None), ("ppo", seed))):
            run = next((r for r in runs if r.controller == name and r.omega0 == w
                        and r.seed == s), None)
            if run is None:
                axs[i, j].set_axis_off()
                continue
            res = run.result
            label = "adaptive (exact kernels)" if name == "adaptive" else f"PPO (seed {s})"
            extra = f", blew up at {run.blowup_t:.2f} s" if run.blowup_t is not None else ""
            _heat(axs[i, j], res.x, res.t, res.u, f"u(x, t), {label}\n"
                  rf"$\omega_0$ = {w:g}{extra}", label="u")
            axs[i, j].title.set_fontsize(10)
        ax = axs[i, 2]
        for r in runs:
            if r.omega0 != w:
                continue
            style = {"adaptive": "k-", "open-loop": "r:"}.get(r.controller, "-")
            lab = r.controller if r.seed is None else f"PPO seed {r.seed}"
            ax.semilogy(r.result.t, r.result.norm(), style, label=lab, lw=1.2)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(r"$\|(u, m)\|_{L^2}$")
        ax.set_title(f"norms\n" rf"$\omega_0$ = {w:g}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout(w_pad=2.0, h_pad=1.5)
    return _save(fig, path, dpi=110)


def plot_training(out: str | Path, seeds: list[int] | tuple[int, ...], path: str | Path
                  ) -> Path:
    """Training curves: episode return and episode length (steps; shorter than ``T/dt`` when
    the episode blew up) against environment steps, per seed."""
    from hyperno._plots import _plt, _save

    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.4))
    for s in seeds:
        c = read_curve(out, s)
        axs[0].plot(c["timesteps"], c["return"], lw=0.8, label=f"seed {s}")
        axs[1].plot(c["timesteps"], c["length"], lw=0.8, label=f"seed {s}")
    axs[0].set_ylabel("episode return")
    axs[1].set_ylabel("episode length (steps)")
    for ax in axs:
        ax.set_xlabel("environment steps")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(r"PPO on Hyperbolic2x2-v0 at $\omega_0$ = 2")
    fig.tight_layout()
    return _save(fig, path, dpi=70)
