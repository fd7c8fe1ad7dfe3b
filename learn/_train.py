r"""Training of the kernel operators: a keyword-only :class:`Trainer`, checkpoints, loss curves.

The loss is the mean over a batch of the per-sample relative :math:`L^2` error
:math:`\|\hat K - K\|_2 / \|K\|_2` of both kernels together (the plain Euclidean norm of the grid
values), in physical units; inputs and targets are normalized inside the model (statistics of the
training split, stored as buffers of the model). The train/test split is by ``KernelData.group``
(trajectory or independent draw), never by sample.

Determinism: for a fixed seed on CPU two runs give identical weights. The model's initial weights
come from ``torch.manual_seed(seed)`` in a forked RNG state, the split from
``numpy.random.default_rng(seed)``, and the batch order of epoch ``e`` from
``numpy.random.default_rng([seed, e])``, so a run resumed from a checkpoint at any step continues
exactly as the uninterrupted run (the optimizer's state and the step counter are in the checkpoint;
the learning rate is a function of the step).

Checkpoint format (``torch.save``, loaded with ``weights_only=True``): a dict with ``format``
(``"hyperno-deeponet"``), ``format_version``, ``package_version``, ``config`` (JSON of the model
config), ``options`` (JSON of :class:`TrainOptions`), ``grid`` (JSON: ``N``, ``lam``, ``mu``),
``dataset_hash``, ``step``, ``history`` (JSON of the loss curves), ``model`` (the state dict, with
the normalization statistics as buffers) and ``optimizer``. Written to a temporary file in the same
folder, flushed and renamed, so a reader never sees a half-written checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import pickle
import tempfile
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from tqdm import tqdm

from hyperno._validation import (
    HypernoError,
    ParameterError,
    check_choice,
    check_int,
    check_positive,
    check_real,
)

from ._data import DEVICES, LOSSES, KernelData
from ._deeponet import (
    KernelOperator,
    ModelConfig,
    config_to_dict,
    kernel_targets,
    relative_l2,
)
from ._presets import build_model, config_from_dict, fit_statistics

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "hyperno-deeponet"
CHECKPOINT_VERSION = 1
SCHEDULES: tuple[str, ...] = ("cosine", "exponential")


class CheckpointError(HypernoError, ValueError):
    """A checkpoint cannot be used: missing, truncated, another format, version or grid."""


class TrainingError(ParameterError):
    """Training cannot start or resume: bad options, or a dataset that does not match."""


def _package_version() -> str:
    from hyperno import __version__

    return __version__


def resolve_device(device: str) -> torch.device:
    """``torch.device`` of ``"cpu"`` or ``"cuda"``; raise if CUDA is asked for and absent."""
    check_choice("device", device, DEVICES, error=TrainingError)
    if device == "cuda" and not torch.cuda.is_available():
        raise TrainingError("device = 'cuda' but torch finds no CUDA GPU here; use "
                            "device = 'cpu'.")
    return torch.device(device)


@dataclass(frozen=True, kw_only=True)
class TrainOptions:
    """Optimization settings; JSON-serializable, stored in every checkpoint."""

    epochs: int = 100
    """Passes over the training split."""
    batch_size: int = 256
    """Samples per step (the last batch of an epoch may be smaller)."""
    lr: float = 1e-3
    """Initial Adam learning rate."""
    lr_final: float = 1e-5
    """Learning rate at the last step."""
    schedule: str = "cosine"
    """Decay from ``lr`` to ``lr_final``: ``"cosine"``, or ``"exponential"`` (geometric: equal
    numbers of steps per decade of learning rate)."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    test_fraction: float = 0.2
    """Fraction of groups (trajectories or independent draws) held out for the test curve."""
    seed: int = 0
    """Seed of the split, the initial weights and the batch order."""
    loss: str = "relative_l2"
    r"""``"relative_l2"``: the batch mean of the per-sample relative L2 error;
    ``"relative_l2_squared"``: the mean of its square (smoother near zero error);
    ``"relative_lp"``: the batch's :math:`L^p` mean :math:`(\frac1B \sum_b e_b^p)^{1/p}` of the
    per-sample errors :math:`e_b`, with :math:`p` = ``loss_power``: it weights the worst samples
    (as :math:`p \to \infty` it tends to the batch maximum), which is what a bound on the
    *maximum* held-out error needs; the root keeps the gradient's scale that of ``relative_l2``."""
    loss_power: float = 4.0
    r"""The exponent :math:`p \ge 1` of ``loss="relative_lp"`` (unused by the other losses)."""
    norm_floor: float = 1e-2
    """The relative error divides by ``max(||K||, norm_floor * median ||K||)`` (median over the
    training split), so a sample with zero kernels (zero estimates) does not divide by zero."""

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "seed"):
            check_int(name, getattr(self, name), low=0 if name == "seed" else 1,
                      error=TrainingError)
        for name in ("lr", "lr_final"):
            check_positive(name, getattr(self, name), error=TrainingError)
        check_choice("schedule", self.schedule, SCHEDULES, error=TrainingError)
        check_choice("loss", self.loss, LOSSES, error=TrainingError)
        check_real("loss_power", self.loss_power, low=1, high=64, error=TrainingError)
        check_real("norm_floor", self.norm_floor, low=0, high=1, high_open=True,
                   error=TrainingError)
        check_positive("weight_decay", self.weight_decay, allow_zero=True, error=TrainingError)
        check_real("test_fraction", self.test_fraction, low=0, high=1, low_open=True,
                   high_open=True, error=TrainingError)


def batch_loss(rel: torch.Tensor, loss: str, power: float = 4.0) -> torch.Tensor:
    r"""The training loss of a batch from its per-sample relative errors ``rel`` (B,).

    ``"relative_l2"``: :math:`\frac1B\sum_b e_b`; ``"relative_l2_squared"``:
    :math:`\frac1B\sum_b e_b^2`; ``"relative_lp"``: :math:`(\frac1B\sum_b e_b^p)^{1/p}` with
    :math:`p` = ``power`` (computed as :math:`m (\frac1B\sum_b (e_b/m)^p)^{1/p}`, :math:`m`
    the batch maximum, so that large ``p`` does not underflow).
    """
    if loss == "relative_l2":
        return rel.mean()
    if loss == "relative_l2_squared":
        return rel.square().mean()
    if loss == "relative_lp":
        m = rel.detach().max().clamp_min(1e-30)
        return m * (rel / m).pow(power).mean().pow(1.0 / power)
    raise TrainingError(name="loss", value=loss, allowed=f"one of {LOSSES}")


def dataset_hash(data: KernelData) -> str:
    """The dataset's content hash: ``meta["content_hash"]`` if the file gave one, else a SHA-256
    of the arrays (prefixed ``"memory:"``)."""
    h = data.meta.get("content_hash")
    if h:
        return str(h)
    d = hashlib.sha256()
    d.update(np.array([data.lam, data.mu], dtype=np.float64).tobytes())
    for name in ("x", "c", "r", "Ku1", "Km1", "group", "Ku", "Km"):
        a = getattr(data, name)
        if a is not None:
            d.update(name.encode())
            d.update(np.ascontiguousarray(a).tobytes())
    return "memory:" + d.hexdigest()


def _tensors(config: ModelConfig, data: KernelData, device: torch.device
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    y = kernel_targets(config, data)
    f32 = torch.float32
    return (torch.as_tensor(np.asarray(data.c), dtype=f32, device=device),
            torch.as_tensor(np.asarray(data.r), dtype=f32, device=device),
            torch.as_tensor(y, dtype=f32, device=device))


class Trainer:
    """Trains one model on one dataset; keyword-only.

    Parameters
    ----------
    config : GainNetConfig or PaperNetConfig
        The model (its ``N`` must be the dataset's).
    data : KernelData
        The whole dataset; split by group with ``options.test_fraction`` and ``options.seed``.
    options : TrainOptions
    device : {"cpu", "cuda"}
        Where to train; results are bit-for-bit reproducible on CPU only.
    progress : bool
        Show a tqdm progress bar.
    """

    def __init__(self, *, config: ModelConfig, data: KernelData,
                 options: TrainOptions | None = None, device: str = "cpu",
                 progress: bool = True) -> None:
        self.options = options or TrainOptions()
        if not isinstance(data, KernelData):
            raise TrainingError(f"data must be a KernelData; got {type(data).__name__}.")
        if data.N != config.N:
            raise TrainingError(f"the dataset's grid has N = {data.N} but the model config has "
                                f"N = {config.N}.")
        self.config = config
        self.device = resolve_device(device)
        self.progress = progress
        self.data_hash = dataset_hash(data)
        self.grid = {"N": data.N, "lam": float(data.lam), "mu": float(data.mu)}
        o = self.options
        self.train_data, self.test_data = data.split_by_group(
            o.test_fraction, rng=np.random.default_rng(o.seed))
        stats = fit_statistics(config, self.train_data)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(o.seed)
            self.model: KernelOperator = build_model(config, stats).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=o.lr,
                                          weight_decay=o.weight_decay)
        self._train = _tensors(config, self.train_data, self.device)
        self._test = _tensors(config, self.test_data, self.device)
        n = len(self.train_data)
        y = self._train[2]
        med = float(y.flatten(1).norm(dim=1).median())
        self.floor = max(o.norm_floor * med, 1e-12)
        self.steps_per_epoch = max(1, math.ceil(n / o.batch_size))
        self.total_steps = o.epochs * self.steps_per_epoch
        self.step = 0
        self.history: dict[str, list[float]] = {"epoch": [], "train": [], "test": [],
                                                "seconds": []}
        self._epoch_losses: list[float] = []
        self._seconds = 0.0

    # -- schedule -----------------------------------------------------------------------------
    def lr_at(self, step: int) -> float:
        """The learning rate of ``step``: ``lr`` at step 0, ``lr_final`` at the last step."""
        o = self.options
        frac = min(1.0, step / max(1, self.total_steps - 1))
        if o.schedule == "exponential":
            return o.lr * (o.lr_final / o.lr) ** frac
        return o.lr_final + 0.5 * (o.lr - o.lr_final) * (1.0 + math.cos(math.pi * frac))

    def _batch(self, step: int) -> torch.Tensor:
        epoch, k = divmod(step, self.steps_per_epoch)
        perm = np.random.default_rng([self.options.seed, epoch]).permutation(len(self.train_data))
        bs = self.options.batch_size
        return torch.as_tensor(perm[k * bs:(k + 1) * bs], device=self.device)

    # -- training -----------------------------------------------------------------------------
    def fit(self, steps: int | None = None, *, checkpoint: str | Path | None = None,
            checkpoint_every: int | None = None) -> dict[str, list[float]]:
        """Run ``steps`` more optimizer steps (default: to the end of the schedule).

        Parameters
        ----------
        steps : int, optional
            At most this many steps now; the schedule is that of ``options.epochs``.
        checkpoint : path, optional
            Written (atomically) every ``checkpoint_every`` steps and at the end, if any step
            was taken (a finished schedule leaves the file untouched).
        checkpoint_every : int, optional

        Returns
        -------
        dict
            The loss history: ``epoch``, ``train`` (mean relative L2 of the epoch's batches),
            ``test`` (relative L2 on the held-out groups), ``seconds`` (training time so far).
        """
        end = self.total_steps if steps is None else min(self.total_steps, self.step + steps)
        start = self.step
        c, r, y = self._train
        o = self.options
        self.model.train()
        bar = tqdm(total=end - self.step, disable=not self.progress, desc="train",
                   unit="step", leave=False)
        t0 = time.perf_counter()
        try:
            while self.step < end:
                idx = self._batch(self.step)
                for g in self.optimizer.param_groups:
                    g["lr"] = self.lr_at(self.step)
                rel = self.model.training_errors(c[idx], r[idx], y[idx], self.floor)
                loss = batch_loss(rel, o.loss, o.loss_power)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                self._epoch_losses.append(float(rel.detach().mean()))
                self.step += 1
                bar.update(1)
                if self.step % self.steps_per_epoch == 0:
                    self._seconds += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    self._end_epoch()
                    bar.set_postfix(train=f"{self.history['train'][-1]:.2e}",
                                    test=f"{self.history['test'][-1]:.2e}")
                if checkpoint is not None and checkpoint_every and \
                        self.step % checkpoint_every == 0:
                    self.save(checkpoint)
        finally:
            bar.close()
            self._seconds += time.perf_counter() - t0
        # a finished schedule trains nothing and leaves the checkpoint as it is
        if checkpoint is not None and self.step > start:
            self.save(checkpoint)
        return self.history

    def _end_epoch(self) -> None:
        h = self.history
        h["epoch"].append(self.step // self.steps_per_epoch)
        h["train"].append(float(np.mean(self._epoch_losses)))
        h["test"].append(float(np.mean(self.test_errors())))
        h["seconds"].append(self._seconds)
        self._epoch_losses = []
        self.model.train()

    @torch.no_grad()
    def test_errors(self) -> NDArray[np.float64]:
        """Per-sample relative L2 error of the model's full output on the held-out split."""
        self.model.eval()
        c, r, y = self._test
        out = [relative_l2(self.model(c[k:k + 1024], r[k:k + 1024]), y[k:k + 1024], self.floor)
               for k in range(0, len(r), 1024)]
        return torch.cat(out).double().cpu().numpy()

    # -- checkpoints --------------------------------------------------------------------------
    def state(self) -> dict:
        """The checkpoint dict (see the module docstring)."""
        return {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "package_version": _package_version(),
            "config": json.dumps(config_to_dict(self.config)),
            "options": json.dumps(asdict(self.options)),
            "grid": json.dumps(self.grid),
            "dataset_hash": self.data_hash,
            "step": self.step,
            "history": json.dumps({"history": self.history, "epoch_losses": self._epoch_losses,
                                   "seconds": self._seconds}),
            "model": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
        }

    def save(self, path: str | Path) -> Path:
        """Write the checkpoint atomically to ``path``; return the path."""
        return save_checkpoint(self.state(), path)

    @classmethod
    def resume(cls, path: str | Path, *, data: KernelData, epochs: int | None = None,
               device: str = "cpu", progress: bool = True) -> Trainer:
        """A trainer at the state of checkpoint ``path``, on the same dataset.

        ``epochs`` may extend the schedule (the cosine decay is then over the new length, so
        the result differs from a run trained for that many epochs from the start only in the
        learning rates of the steps already taken).
        """
        ck = _read(path)
        h = dataset_hash(data)
        if h != ck["dataset_hash"]:
            raise TrainingError(f"checkpoint {path} was trained on dataset {ck['dataset_hash']}; "
                                f"the dataset given has content hash {h}. Resume on the same "
                                "dataset, or train anew.")
        opts = json.loads(ck["options"])
        if epochs is not None:
            opts["epochs"] = epochs
        t = cls(config=config_from_dict(json.loads(ck["config"])), data=data,
                options=TrainOptions(**opts), device=device, progress=progress)
        t.model.load_state_dict(ck["model"])
        t.optimizer.load_state_dict(ck["optimizer"])
        t.step = int(ck["step"])
        hist = json.loads(ck["history"])
        t.history = hist["history"]
        t._epoch_losses = hist["epoch_losses"]
        t._seconds = hist["seconds"]
        return t

    def plot_losses(self, path: str | Path) -> Path:
        """Write the loss curves (train and test relative L2 against epoch) as a figure."""
        return plot_losses(self.history, path)


def train(*, config: ModelConfig, data: KernelData, options: TrainOptions | None = None,
          out: str | Path | None = None, device: str = "cpu", progress: bool = True,
          plot: str | Path | None = None) -> Trainer:
    """Train ``config`` on ``data`` to the end of the schedule; write the checkpoint ``out``
    and the loss figure ``plot`` if given. Returns the trainer (``.model``, ``.history``)."""
    t = Trainer(config=config, data=data, options=options, device=device, progress=progress)
    t.fit(checkpoint=out)
    if plot is not None:
        t.plot_losses(plot)
    return t


def save_checkpoint(state: dict, path: str | Path) -> Path:
    """``torch.save`` to a temporary file beside ``path``, fsync, then rename over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates the file 0600; a checkpoint gets the mode of any file the user writes
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _read(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist (or is not a file).")
    # torch.save writes a zip archive; anything else (text, JSON, random bytes, a file cut
    # short, whose central directory at the end is missing) is not read at all
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"checkpoint {path} cannot be read: it is not a torch checkpoint "
                              "archive; the file is truncated or not a checkpoint written by "
                              "'hyperno train'.")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError,
            pickle.UnpicklingError) as exc:
        # torch's own message is not repeated: it suggests weights_only=False, which would run
        # whatever code the file holds
        what = ("it holds objects other than tensors and plain data"
                if isinstance(exc, pickle.UnpicklingError) else type(exc).__name__)
        raise CheckpointError(f"checkpoint {path} cannot be read ({what}); the file is "
                              "truncated or not a checkpoint written by 'hyperno train'."
                              ) from exc
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint.")
    if ck.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path} has format version {ck.get('format_version')!r}; "
                              f"this hyperno reads version {CHECKPOINT_VERSION}.")
    missing = {"package_version", "config", "options", "grid", "dataset_hash", "step", "model",
               "history"} - set(ck)
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks the fields {sorted(missing)}.")
    return ck


@dataclass(frozen=True, kw_only=True, eq=False)
class Checkpoint:
    """A loaded checkpoint: the rebuilt model and its provenance."""

    path: Path
    model: KernelOperator
    config: ModelConfig
    options: TrainOptions
    grid: dict
    """``N``, ``lam``, ``mu`` of the training data."""
    dataset_hash: str
    package_version: str
    step: int
    history: dict = field(default_factory=dict)


def load_checkpoint(path: str | Path, *, N: int | None = None, lam: float | None = None,
                    mu: float | None = None, check_version: bool = True) -> Checkpoint:
    """Rebuild the model of checkpoint ``path`` from the file alone (CPU, eval mode).

    Parameters
    ----------
    path : path
    N, lam, mu : optional
        If given, the checkpoint's grid must match; else :class:`CheckpointError`.
    check_version : bool
        Refuse a checkpoint written by another hyperno version (the default).
    """
    ck = _read(path)
    if check_version and ck["package_version"] != _package_version():
        raise CheckpointError(f"checkpoint {path} was written by hyperno "
                              f"{ck['package_version']}; this is hyperno {_package_version()}. "
                              "Retrain, or pass check_version=False to load it anyway.")
    grid = json.loads(ck["grid"])
    for name, want in (("N", N), ("lam", lam), ("mu", mu)):
        if want is not None and not np.isclose(grid[name], want, rtol=1e-12, atol=0):
            raise CheckpointError(f"checkpoint {path} was trained on a grid with {name} = "
                                  f"{grid[name]}; asked for {name} = {want}.")
    try:
        config = config_from_dict(json.loads(ck["config"]))
        model = build_model(config)
        model.load_state_dict(ck["model"])
    except (ValueError, RuntimeError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {path}: the model cannot be rebuilt from its config "
                              f"({exc}).") from exc
    model.eval()
    return Checkpoint(path=Path(path), model=model, config=config,
                      options=TrainOptions(**json.loads(ck["options"])), grid=grid,
                      dataset_hash=ck["dataset_hash"], package_version=ck["package_version"],
                      step=int(ck["step"]), history=json.loads(ck["history"])["history"])


def load_model(path: str | Path, **kwargs: object) -> KernelOperator:
    """The model of checkpoint ``path`` (see :func:`load_checkpoint`)."""
    return load_checkpoint(path, **kwargs).model  # type: ignore[arg-type]


def plot_losses(history: dict[str, list[float]], path: str | Path) -> Path:
    """Train and test relative L2 against epoch, log scale (the paper's loss figure)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 3.5))
    ax = fig.add_subplot(1, 1, 1)
    ax.semilogy(history["epoch"], history["train"], label="train")
    ax.semilogy(history["epoch"], history["test"], label="test (held-out groups)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("relative $L^2$ error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


@torch.no_grad()
def gain_errors(model: KernelOperator, data: KernelData, floor: float = 0.0
                ) -> NDArray[np.float64]:
    """Per-sample relative L2 error of the predicted gains ``K(1, .)`` (both kernels), (n,).

    Divides by ``max(||K(1, .)||, floor)`` (the plain Euclidean norm over the grid)."""
    model.eval()
    dev = next(model.buffers()).device
    c = torch.as_tensor(np.asarray(data.c), dtype=torch.float32, device=dev)
    r = torch.as_tensor(np.asarray(data.r), dtype=torch.float32, device=dev)
    pred = torch.cat([model.gains(c[k:k + 1024], r[k:k + 1024])
                      for k in range(0, len(r), 1024)]).double().cpu().numpy()
    y = np.stack([data.Ku1, data.Km1], axis=1)
    return np.linalg.norm((pred - y).reshape(len(y), -1), axis=1) / \
        np.maximum(np.linalg.norm(y.reshape(len(y), -1), axis=1), floor)


PAPER_RANGES = {"sigma1": (3.5, 4.5), "sigma2": (0.8, 1.0), "sigma3": (20.0, 21.0),
                "sigma4": (10.0, 11.0), "r": (2.0, 5.0)}
"""The seed's sampling ranges of the paper family (Section 5.1)."""


def sample_paper_family(n: int, N: int, *, rng: np.random.Generator, full: bool = False,
                        lam: float = 1.0, mu: float = 1.0,
                        r_range: tuple[float, float] | None = None,
                        sigma: tuple[float, float, float, float] | None = None,
                        margin: float = 0.0) -> KernelData:
    """Independent draws of the paper family with their exact kernels (a test/benchmark helper).

    Draws ``sigma_i``, ``r`` uniformly from :data:`PAPER_RANGES` (each widened by ``margin``),
    samples ``c`` of
    :func:`hyperno.paper_2x2_plant` on the grid and solves with one compiled
    :class:`hyperno.KernelSolver`. Each draw is its own group.

    Parameters
    ----------
    n : int
        Draws.
    N : int
        Grid intervals.
    rng : numpy.random.Generator
    full : bool
        Keep the full triangles ``Ku``, ``Km`` too.
    r_range : (float, float), optional
        Draw ``r`` from this range instead of the paper's (2, 5).
    sigma : 4 floats, optional
        Fix ``sigma`` (only ``r`` varies).
    margin : float
        Widen every range by this fraction of its width on both sides (0 <= margin <= 1), so that
        a training set covers a neighbourhood of the box a uniform test set is drawn from: the
        worst held-out errors of a model trained on the box itself sit at its faces and corners,
        where the training draws are one-sided (``benchmarks/accuracy.py``; ``docs/datasets.md``).
    """
    from hyperno import KernelSolver, paper_2x2_plant

    check_real("margin", margin, low=0, high=1)
    solver = KernelSolver(lam, mu, N)
    x = solver.x
    lo = np.array([v[0] for v in PAPER_RANGES.values()])
    hi = np.array([v[1] for v in PAPER_RANGES.values()])
    if r_range is not None:
        lo[4], hi[4] = r_range
    if sigma is not None:
        lo[:4] = hi[:4] = sigma
    lo, hi = lo - margin * (hi - lo), hi + margin * (hi - lo)
    draws = lo + (hi - lo) * rng.random((n, 5))
    c = np.empty((n, 4, N + 1))
    Ku1 = np.empty((n, N + 1))
    Km1 = np.empty((n, N + 1))
    Ku = np.empty((n, N + 1, N + 1)) if full else None
    Km = np.empty((n, N + 1, N + 1)) if full else None
    for k, d in enumerate(draws):
        c[k] = paper_2x2_plant(tuple(d[:4]), d[4], lam=lam, mu=mu).sample(x)
        if full:
            tu, tm = solver.triangle(c[k], d[4])
            Ku[k], Km[k] = tu, tm  # type: ignore[index]
            Ku1[k], Km1[k] = tu[-1], tm[-1]
        else:
            Ku1[k], Km1[k] = solver.gain(c[k], d[4])
    return KernelData(x=x, lam=lam, mu=mu, c=c, r=draws[:, 4].copy(), Ku1=Ku1, Km1=Km1,
                      group=np.arange(n), Ku=Ku, Km=Km,
                      meta={"generator": "paper-family draws",
                            "ranges": {k: (float(a), float(b))
                                       for k, a, b in zip(PAPER_RANGES, lo, hi, strict=True)},
                            "sigma": sigma, "margin": margin, "draws": draws})


def sample_paper_trajectories(n_traj: int, N: int, *, rng: np.random.Generator, T: float = 4.0,
                              dt: float = 0.005, record_every: int = 10,
                              c_bound: float = 3.0, r_bound: float = 6.0) -> KernelData:
    """Estimates along exact adaptive runs of the paper family (a small set-(a)-like helper).

    Each run draws ``sigma``, ``r`` from :data:`PAPER_RANGES`, simulates the adaptive loop with
    the exact compiled kernels (``u0 = sin(2 pi x)``, ``m0 = x``, projection bounds ``c_bound``
    and ``r_bound``, zero initial estimates) and records ``(c_hat, r_hat, Ku1, Km1)`` every
    ``record_every`` steps; each run is one group. A draw whose exact loop blows up on this grid
    (it happens for large ``r`` at ``N = 20``) is skipped and replaced by a new draw; their
    number is ``meta["blown_up"]``.
    """
    from hyperno import (
        AdaptationOptions,
        AdaptiveBackstepping,
        SimulationBlowUp,
        paper_2x2_plant,
        simulate,
    )

    lo = np.array([v[0] for v in PAPER_RANGES.values()])
    hi = np.array([v[1] for v in PAPER_RANGES.values()])
    opt = AdaptationOptions(c_bounds=(c_bound,) * 4, r_bound=r_bound)
    parts: dict[str, list] = {"c": [], "r": [], "Ku1": [], "Km1": [], "group": []}
    blown = 0
    g = 0
    while g < n_traj:
        d = lo + (hi - lo) * rng.random(5)
        try:
            res = simulate(paper_2x2_plant(tuple(d[:4]), d[4]),
                           AdaptiveBackstepping(options=opt), T=T, dt=dt, N=N,
                           u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x,
                           record_every=record_every)
        except SimulationBlowUp:
            blown += 1
            if blown > 10 * n_traj:
                raise
            continue
        parts["c"].append(res.c_hat)
        parts["r"].append(res.r_hat)
        parts["Ku1"].append(res.Ku1)
        parts["Km1"].append(res.Km1)
        parts["group"].append(np.full(res.t.size, g))
        g += 1
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return KernelData(x=np.arange(N + 1) / N, lam=1.0, mu=1.0, **cat,
                      meta={"generator": "paper-family adaptive trajectories", "T": T, "dt": dt,
                            "record_every": record_every, "ranges": PAPER_RANGES,
                            "blown_up": blown})
