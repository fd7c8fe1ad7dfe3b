r"""Kernel datasets on disk: generation (resumable, parallel), the storage format, loading.

The format
----------
A dataset is a directory::

    DIR/manifest.json        what the dataset is (spec, package version) and, once complete,
                             its shards with their hashes and the content hash
    DIR/shard-00000.npz      draws [0, shard_size) ...
    DIR/shard-00001.npz      draws [shard_size, 2 shard_size) ...

Each shard is a NumPy ``.npz`` archive (``numpy.savez_compressed``) of plain arrays,

==========  =================  ===============================================================
key         shape              content
==========  =================  ===============================================================
x           (N+1,)             the grid ``x_i = i/N``
c           (k, 4, N+1)        coefficients (set (b)) or estimates (set (a)) on the grid (1/s)
r           (k,)               boundary coefficient or its estimate
Ku1, Km1    (k, N+1)           gains ``K(1, xi_j)``
Ku, Km      (k, N+1, N+1)      full triangles, NaN above the diagonal (only with ``full``)
group       (k,)               the draw each sample belongs to (a trajectory, or one draw)
t           (k,)               set (a) only: time along the trajectory (s)
truth       (k, 5) or (k, 1)   set (a) only: the true ``(sigma1..sigma4, r)``, or ARZ ``tau``
t_stop      (k,)               set (a) only: when the draw's loop ended (``T``, or its blow-up)
__meta__    ()                 JSON text: format, shard index, draw range, grid, spec hash
==========  =================  ===============================================================

loaded with ``allow_pickle=False``: no code runs when a file is read.

Why NPZ shards and a JSON manifest (and not HDF5 or zarr): the arrays are small and dense
(a paper-size set of gains at N = 20 is a few MB; full triangles at N = 100 a few hundred MB),
read whole for training, and written once. NPZ needs nothing beyond numpy, is readable from any
language with a zip and a ``.npy`` reader, and one file per shard makes atomic, resumable
writes trivial: a shard is written to a temporary file and renamed with ``os.replace``, so it
is either complete or absent, and shards are independent, so any number of processes or
cluster workers can produce them. HDF5 would add a compiled dependency and a single file that
a killed writer can leave corrupt; zarr would add a dependency for chunking we do not need.

Determinism and the content hash
--------------------------------
Draw ``g`` uses the generator ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(g,)))``
(the ``g``-th child of ``SeedSequence(seed).spawn``), so a shard's arrays depend only on the spec
and its index, never on the order in which shards are made, on the number of workers or on
restarts. A shard's hash is the SHA-256 of its arrays (name, dtype, shape and bytes of each, in
key order; not of the zip bytes, which hold time stamps). The content hash is the SHA-256 of the
canonical JSON of the spec and the shard hashes in index order; it does not include the package
version (recorded separately and checked on load), so a new version that reproduces the same
samples has the same content hash.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._executor import run_tasks
from hyperno._filelock import output_lock
from hyperno._validation import ParameterError, check_int

from ._data import DatasetError, KernelData
from ._sampling import (
    DIRECT_SETS,
    GENERATORS,
    ArzSet,
    FamilySet,
    Generator,
    PaperSet,
    TheoremSet,
    make_generator,
)

logger = logging.getLogger("hyperno.learn")

FORMAT = "hyperno-kernel-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
LOCK_FILE = ".lock"
"""Held (``flock``) by the generation writing the directory; removed when it ends."""
SHARD_PATTERN = "shard-{:05d}.npz"
DEFAULT_SHARD_SIZE = {"theorem": 256, "paper": 1, "arz": 1, "family": 256, "loop": 16}
"""Draws per shard: one trajectory per shard for set (a), 16 for the loop set (many short
compiled runs), 256 functions for set (b) and for the direct family draws."""
TRAJECTORY_SETS = (PaperSet, ArzSet)


def package_version() -> str:
    """The installed hyperno version (recorded in every manifest)."""
    from hyperno import __version__

    return str(__version__)


@dataclass(frozen=True, kw_only=True)
class DatasetSpec:
    """Everything that determines a dataset's content.

    Parameters
    ----------
    generator : TheoremSet, PaperSet, ArzSet, FamilySet or LoopSet
        Set (b), set (a), set (a) for ARZ, direct draws of the paper's family or the loop
        set (a subclass of PaperSet), with their
        parameters.
    n : int
        Number of draws (>= 1): independent functions for set (b), trajectories for set (a).
    N : int
        Grid intervals (>= 2) of the coefficients and kernels.
    lam, mu : float, optional
        Transport speeds (> 0); default 1 (the ARZ set takes the model's and refuses others).
    kernel_form : {"corrected", "as_printed"}
    full : bool
        Store the full triangles ``Ku, Km`` besides the gains.
    seed : int
        Root seed (>= 0).
    shard_size : int, optional
        Draws per shard (default 256 for set (b), 1 for set (a)).
    """

    generator: Generator
    n: int
    N: int
    lam: float | None = None
    mu: float | None = None
    kernel_form: str = "corrected"
    full: bool = False
    seed: int = 0
    shard_size: int | None = None

    def __post_init__(self) -> None:
        from hyperno.discretize import check_grid_size
        from hyperno.symbolic import Plant2x2, check_kernel_form

        if not isinstance(self.generator, TheoremSet | PaperSet | ArzSet | FamilySet):
            raise TypeError(f"generator must be a TheoremSet, PaperSet, ArzSet, FamilySet or "
                            f"LoopSet; got "
                            f"{type(self.generator).__name__}.")
        lam, mu = self.generator.speeds(self.lam, self.mu)
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "mu", mu)
        for name, low in (("n", 1), ("seed", 0)):
            object.__setattr__(self, name, check_int(name, getattr(self, name), low=low))
        object.__setattr__(self, "N", check_grid_size(self.N))
        Plant2x2(lam=self.lam, mu=self.mu)  # validates lam, mu
        object.__setattr__(self, "lam", float(self.lam))
        object.__setattr__(self, "mu", float(self.mu))
        check_kernel_form(self.kernel_form)
        if not isinstance(self.full, bool):
            raise ParameterError(name="full", value=self.full, allowed="True or False")
        size = self.shard_size if self.shard_size is not None else \
            DEFAULT_SHARD_SIZE[self.generator.name]
        object.__setattr__(self, "shard_size", check_int("shard_size", size, low=1))
        if isinstance(self.generator, TRAJECTORY_SETS):
            self.generator.check_grid(self.lam, self.mu, self.N)

    @property
    def n_shards(self) -> int:
        return -(-self.n // self.shard_size)  # type: ignore[operator]

    def draws(self, index: int) -> range:
        """The draw indices held by shard ``index``."""
        lo = index * self.shard_size  # type: ignore[operator]
        return range(lo, min(lo + self.shard_size, self.n))  # type: ignore[operator]

    @property
    def x(self) -> NDArray[np.float64]:
        return np.arange(self.N + 1) / self.N

    def to_json(self) -> dict:
        """The spec as a JSON-ready dict (what the manifest records and the hash covers)."""
        return {"set": self.generator.name, "generator": self.generator.params(),
                "bounds": self.generator.bounds, "n": self.n, "N": self.N, "lam": self.lam,
                "mu": self.mu, "kernel_form": self.kernel_form, "full": self.full,
                "seed": self.seed, "shard_size": self.shard_size,
                "seeding": "default_rng(SeedSequence(seed, spawn_key=(draw,))) per draw"}

    @classmethod
    def from_json(cls, d: dict) -> DatasetSpec:
        name = d["set"]
        if name not in GENERATORS:
            raise DatasetError(f"unknown set {name!r}; expected one of {GENERATORS}.")
        gen = make_generator(name, **d["generator"])
        return cls(generator=gen, n=d["n"], N=d["N"], lam=d["lam"], mu=d["mu"],
                   kernel_form=d["kernel_form"], full=d["full"], seed=d["seed"],
                   shard_size=d["shard_size"])

    def hash(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`to_json`."""
        return _sha256_text(_canonical(self.to_json()))


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def array_hash(arrays: dict[str, NDArray]) -> str:
    """SHA-256 over ``arrays`` in key order: each key, dtype, shape and C-order bytes."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(a.dtype.str.encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def content_hash(spec_hash: str, shard_hashes: list[str]) -> str:
    """The dataset's content hash from the spec hash and the shard hashes in index order."""
    return _sha256_text(_canonical({"spec": spec_hash, "shards": shard_hashes}))


# ---------------------------------------------------------------------------------------------
# one shard (runs in a worker)

_SOLVERS: dict[tuple, object] = {}
_LOCK = threading.Lock()


def _solver(spec: DatasetSpec) -> Any:
    """This process's solver for ``(lam, mu, N, kernel_form)``: built (compiled) once."""
    from hyperno.discretize import KernelSolver

    key = (spec.lam, spec.mu, spec.N, spec.kernel_form)
    if key not in _SOLVERS:
        _SOLVERS[key] = KernelSolver(spec.lam, spec.mu, spec.N, spec.kernel_form)  # type: ignore[arg-type]
    return _SOLVERS[key]


def draw_rng(seed: int, draw: int) -> np.random.Generator:
    """The generator of draw ``draw``: the ``draw``-th child of ``SeedSequence(seed)``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(draw,)))


def make_shard(spec: DatasetSpec, index: int) -> tuple[int, dict[str, NDArray]]:
    """Compute shard ``index`` of ``spec``: ``(index, arrays)`` (see the module docstring).

    Thread-safe (one lock per process around the solver); the solver is built once per
    process and reused for every later shard with the same ``(lam, mu, N, kernel_form)``.
    """
    if not 0 <= index < spec.n_shards:
        raise ParameterError(name="index", value=index,
                             allowed=f"a shard of this spec, 0..{spec.n_shards - 1}")
    with _LOCK:
        return index, _make_shard(spec, index)


def _make_shard(spec: DatasetSpec, index: int) -> dict[str, NDArray]:
    solver = _solver(spec)
    x = spec.x
    gen = spec.generator
    cols: dict[str, list] = {"c": [], "r": [], "group": []}
    if isinstance(gen, TRAJECTORY_SETS):
        cols.update(t=[], truth=[], t_stop=[])
    for g in spec.draws(index):
        rng = draw_rng(spec.seed, g)
        if isinstance(gen, DIRECT_SETS):
            c, r = gen.sample(rng, x)
            cols["c"].append(c[None])
            cols["r"].append(np.array([r]))
            cols["group"].append(np.array([g], dtype=np.int64))
        else:
            traj = gen.trajectory(rng, lam=spec.lam, mu=spec.mu, N=spec.N, solver=solver)
            k = traj["r"].size
            for key in ("c", "r", "t", "truth", "t_stop"):
                cols[key].append(traj[key])
            cols["group"].append(np.full(k, g, dtype=np.int64))
    out = {k: np.concatenate(v) for k, v in cols.items()}
    c, r = out["c"], out["r"]
    k = r.size
    n1 = spec.N + 1
    Ku1, Km1 = np.empty((k, n1)), np.empty((k, n1))
    if spec.full:
        Ku, Km = np.empty((k, n1, n1)), np.empty((k, n1, n1))
    for s in range(k):
        if spec.full:
            tri = solver.triangle(c[s], float(r[s]))
            Ku[s], Km[s] = tri[0], tri[1]
            Ku1[s], Km1[s] = Ku[s, -1], Km[s, -1]
        else:
            Ku1[s], Km1[s] = solver.gain(c[s], float(r[s]))
    out.update(x=x, Ku1=Ku1, Km1=Km1)
    if spec.full:
        out.update(Ku=Ku, Km=Km)
    if not (np.all(np.isfinite(Ku1)) and np.all(np.isfinite(Km1))):
        raise DatasetError(f"shard {index}: the solver returned non-finite gains.")
    out = {key: np.ascontiguousarray(v, dtype=np.int64 if key == "group" else np.float64)
           for key, v in out.items()}
    return out


# ---------------------------------------------------------------------------------------------
# files


def _shard_meta(spec: DatasetSpec, index: int, shard_hash: str) -> dict:
    d = spec.draws(index)
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "index": index,
            "draws": [d.start, d.stop], "N": spec.N, "lam": spec.lam, "mu": spec.mu,
            "kernel_form": spec.kernel_form, "spec_hash": spec.hash(), "sha256": shard_hash}


def _atomic_write(path: Path, write: Any) -> None:
    """Write ``path`` through a temporary file in the same directory and ``os.replace``."""
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_shard(directory: Path, spec: DatasetSpec, index: int,
                arrays: dict[str, NDArray]) -> str:
    """Write shard ``index`` atomically; return its hash."""
    h = array_hash(arrays)
    meta = np.array(_canonical(_shard_meta(spec, index, h)))
    _atomic_write(directory / SHARD_PATTERN.format(index),
                  lambda f: np.savez_compressed(f, __meta__=meta, **arrays))
    return h


def shards_present(directory: str | os.PathLike, n_shards: int) -> int:
    """How many of the shard files ``0 .. n_shards - 1`` the folder ``directory`` holds (0 where
    it does not exist). Shards are written atomically, so each one present is complete (its
    contents are checked when the dataset is loaded or its generation resumed)."""
    folder = Path(directory)
    return sum((folder / SHARD_PATTERN.format(i)).exists() for i in range(n_shards))


def _write_manifest(directory: Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=1, sort_keys=True, allow_nan=False) + "\n"
    _atomic_write(directory / MANIFEST, lambda f: f.write(text.encode()))


def read_shard(path: Path, *, keys: tuple[str, ...] | None = None
               ) -> tuple[dict, dict[str, NDArray]]:
    """``(meta, arrays)`` of one shard file; :class:`DatasetError` naming the file if it cannot
    be read (missing, truncated, corrupt, not a shard)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            names = z.files
            if "__meta__" not in names:
                raise DatasetError(f"{path} is not a hyperno dataset shard: it has no "
                                   "__meta__ entry.")
            meta = json.loads(str(z["__meta__"]))
            arrays = {k: z[k] for k in names if k != "__meta__" and (keys is None or k in keys)}
    except DatasetError:
        raise
    except FileNotFoundError:
        raise DatasetError(f"shard {path} is missing; regenerate the dataset (running "
                           "`hyperno dataset` again with the same arguments resumes).") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError,
            json.JSONDecodeError) as exc:
        raise DatasetError(f"shard {path} is corrupt or truncated ({type(exc).__name__}: "
                           f"{exc}); run `hyperno dataset` again with the same arguments to "
                           "regenerate it.") from None
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{path} is not a hyperno dataset shard (format "
                           f"{meta.get('format')!r}).")
    return meta, arrays


def _check_shard(path: Path, meta: dict, arrays: dict[str, NDArray], spec: DatasetSpec,
                 index: int, expect_hash: str | None, *, full_hash: bool = True) -> str:
    """Raise :class:`DatasetError` unless the shard belongs to ``spec`` at ``index``."""
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path} has format version {meta.get('format_version')!r}; this "
                           f"hyperno reads version {FORMAT_VERSION}.")
    grid = (meta.get("N"), meta.get("lam"), meta.get("mu"), meta.get("kernel_form"))
    want = (spec.N, spec.lam, spec.mu, spec.kernel_form)
    if grid != want:
        raise DatasetError(
            f"{path} is from another grid: N = {grid[0]}, lam = {grid[1]}, mu = {grid[2]}, "
            f"{grid[3]} form, but the dataset is N = {want[0]}, lam = {want[1]}, "
            f"mu = {want[2]}, {want[3]} form; it does not belong in this directory.")
    if "x" in arrays and not (arrays["x"].shape == (spec.N + 1,)
                              and np.array_equal(arrays["x"], spec.x)):
        raise DatasetError(f"{path}: its grid x (shape {arrays['x'].shape}) is not the "
                           f"dataset's grid x_i = i/{spec.N}.")
    if meta.get("index") != index:
        raise DatasetError(f"{path} holds shard {meta.get('index')}, not shard {index}: "
                           "shard files were renamed or mixed.")
    if meta.get("spec_hash") != spec.hash():
        raise DatasetError(f"{path} was generated for another dataset spec (spec hash "
                           f"{str(meta.get('spec_hash'))[:12]}..., this dataset's "
                           f"{spec.hash()[:12]}...): it does not belong in this directory.")
    if full_hash:
        h = array_hash(arrays)
        if h != meta.get("sha256") or (expect_hash is not None and h != expect_hash):
            raise DatasetError(f"{path} is corrupt: its arrays hash to {h[:12]}..., the "
                               f"manifest records {str(expect_hash or meta.get('sha256'))[:12]}"
                               "...; run `hyperno dataset` again with the same arguments to "
                               "regenerate it.")
        return h
    h = str(meta.get("sha256"))
    if expect_hash is not None and h != expect_hash:
        raise DatasetError(f"{path} records the hash {h[:12]}..., the manifest "
                           f"{expect_hash[:12]}...: the file was replaced after the dataset "
                           "was written; regenerate it.")
    return h


def read_manifest(directory: str | os.PathLike) -> dict:
    """The manifest of a dataset directory; :class:`DatasetError` naming the file if absent
    or unreadable."""
    directory = Path(directory)
    path = directory / MANIFEST
    if not directory.is_dir():
        raise DatasetError(f"dataset directory {directory} does not exist.")
    if not path.is_file():
        raise DatasetError(f"{directory} has no {MANIFEST}: it is not a hyperno dataset, or its "
                           "metadata was lost; regenerate it with `hyperno dataset`.")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path} is unreadable ({type(exc).__name__}: {exc}).") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise DatasetError(f"{path} is not a hyperno dataset manifest (format "
                           f"{manifest.get('format') if isinstance(manifest, dict) else None!r}"
                           f", expected {FORMAT!r}).")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path} has format version {manifest.get('format_version')!r}; "
                           f"this hyperno reads version {FORMAT_VERSION}.")
    for key in ("spec", "package_version", "complete"):
        if key not in manifest:
            raise DatasetError(f"{path} lacks the field {key!r}; the metadata is incomplete.")
    return manifest


# ---------------------------------------------------------------------------------------------
# generation


def generate_dataset(out: str | os.PathLike, spec: DatasetSpec, *, workers: int | None = None,
                     scheduler: Any = None, progress: bool = True) -> Path:
    """Generate (or finish) the dataset ``spec`` in directory ``out``; return the directory.

    Resumable: shards already in ``out`` are checked and kept, missing ones are made; a run
    killed at any point and started again ends with the same files and content hash as an
    uninterrupted run. A complete dataset of the same spec is checked shard by shard against
    its manifest, and a damaged or missing shard is made again (the rest are kept).

    Parameters
    ----------
    out : path
        Dataset directory (created if needed).
    spec : DatasetSpec
    workers : int, optional
        Local processes (default: the CPU count); 1 runs in this process.
    scheduler : str or distributed.Client, optional
        Address of a Dask distributed scheduler (or a client): shards are made on its workers
        (which need hyperno installed); the files are written here.
    progress : bool
        Show a progress bar.

    Notes
    -----
    Shards are computed by workers and written by this process only, so cluster workers need
    no shared file system. One generation per directory at a time: a second run into the same
    directory while one is running is refused at once (a lock file ``.lock`` in the directory,
    released when its holder exits, however it exits). The manifest is written with the first
    shard, so a run that fails before any shard exists leaves no file (and no new folder).
    Local workers are started with the ``spawn`` method, so a script calling this with
    ``workers > 1`` needs the usual ``if __name__ == "__main__":`` guard. A process makes one
    shard at a time (a lock guards its solver), so Dask workers with several threads gain
    nothing over one thread each.

    Raises
    ------
    DatasetError
        ``out`` holds a dataset of another spec or package version, or shard files without a
        manifest, or another generation is writing into it now.
    """
    out = Path(out)
    if workers is not None:
        check_int("workers", workers, low=1)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"--out {out} is a file, not a directory.")
    if (out / MANIFEST).exists():
        _check_resumable(out, spec)  # before anything is written or started
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        # one generation per directory: a second run started at the same moment is refused
        # (its checks would pass, and both would make every shard and overwrite each other)
        with output_lock(out / LOCK_FILE, what=str(out), error=DatasetError):
            return _generate(out, spec, workers=workers, scheduler=scheduler,
                             progress=progress)
    finally:
        # a run that failed before writing anything (a bad option found late, a scheduler
        # that cannot be reached) leaves no folder behind
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()


def _check_resumable(out: Path, spec: DatasetSpec) -> dict:
    """The manifest of ``out`` if it is ``spec``'s, written by this version; else raise."""
    spec_json = json.loads(_canonical(spec.to_json()))
    version = package_version()
    manifest = read_manifest(out)
    if manifest["package_version"] != version:
        raise DatasetError(f"{out / MANIFEST} was written by hyperno "
                           f"{manifest['package_version']}, this is {version}: resuming "
                           "could mix samples of two versions; use another directory.")
    if manifest["spec"] != spec_json:
        diff = sorted(k for k in set(spec_json) | set(manifest["spec"])
                      if manifest["spec"].get(k) != spec_json.get(k))
        raise DatasetError(f"{out} already holds another dataset (differs in "
                           f"{', '.join(diff)}); use another --out, or the same arguments "
                           "to resume it.")
    return manifest


def _generate(out: Path, spec: DatasetSpec, *, workers: int | None, scheduler: Any,
              progress: bool) -> Path:
    """:func:`generate_dataset` in ``out``, with its lock held."""
    from tqdm.auto import tqdm

    if (out / MANIFEST).exists():  # checked again under the lock
        manifest = _check_resumable(out, spec)
    else:
        if any(out.glob("shard-*.npz")):
            raise DatasetError(f"{out} holds shard files but no {MANIFEST}; it is not a "
                               "dataset this command can resume; use an empty directory.")
        # written with the first shard: a run that fails before it (a scheduler that cannot
        # be reached, a draw that fails) leaves no manifest that would refuse a corrected rerun
        manifest = {"format": FORMAT, "format_version": FORMAT_VERSION,
                    "package_version": package_version(), "spec": spec.to_json(),
                    "spec_hash": spec.hash(), "complete": False}
    for tmp in out.glob("*.tmp-*"):
        tmp.unlink()  # left by a killed writer; the file it was replacing is intact or absent

    # a complete dataset is checked too (every shard against the manifest's hash), so that
    # running the same command again repairs a damaged or deleted shard
    recorded = ({k: e.get("sha256") for k, e in enumerate(manifest.get("shards", []))}
                if manifest.get("complete") else {})
    hashes: dict[int, str] = {}
    sizes: dict[int, int] = {}
    for i in tqdm(range(spec.n_shards), desc="checking shards", unit="shard",
                  disable=not progress, leave=False):
        path = out / SHARD_PATTERN.format(i)
        if not path.exists():
            continue
        try:
            meta, arrays = read_shard(path)
            hashes[i] = _check_shard(path, meta, arrays, spec, i, recorded.get(i))
            sizes[i] = int(arrays["r"].size)
        except DatasetError as exc:
            logger.warning("regenerating %s: %s", path, exc)
            path.unlink()
    todo = [i for i in range(spec.n_shards) if i not in hashes]
    if not todo and manifest.get("complete"):
        # the summary (samples, content hash) is the caller's to print: the CLI does
        logger.info("%s is already complete: all %d shards checked, nothing to generate", out,
                    spec.n_shards)
        return out
    if todo:
        n_workers = workers or os.cpu_count() or 1
        tasks = (result for _, result in run_tasks(make_shard, [(spec, i) for i in todo],
                                                   workers=n_workers, scheduler=scheduler))
        with tqdm(total=spec.n_shards, initial=len(hashes), desc=f"{spec.generator.name} shards",
                  unit="shard", disable=not progress) as bar:
            for i, arrays in tasks:
                if not (out / MANIFEST).exists():
                    _write_manifest(out, manifest)
                hashes[i] = write_shard(out, spec, i, arrays)
                sizes[i] = int(arrays["r"].size)
                bar.update()
    shard_list = [{"file": SHARD_PATTERN.format(i), "n_samples": sizes[i], "sha256": hashes[i],
                   "draws": [spec.draws(i).start, spec.draws(i).stop]}
                  for i in range(spec.n_shards)]
    manifest.update(complete=True, shards=shard_list, n_samples=sum(sizes.values()),
                    content_hash=content_hash(spec.hash(), [hashes[i]
                                                            for i in range(spec.n_shards)]))
    _write_manifest(out, manifest)
    logger.debug("wrote %s: %d samples in %d shards, content hash %s", out,
                 manifest["n_samples"], spec.n_shards, manifest["content_hash"])
    return out


# ---------------------------------------------------------------------------------------------
# loading


def load_dataset(path: str | os.PathLike, *, full: bool | None = None,
                 check_version: bool = True, progress: bool = False) -> KernelData:
    """Load a complete dataset directory into a :class:`KernelData`.

    Every shard is checked against the manifest (grid, spec, index and the hash of its arrays)
    before anything is returned; a mismatch raises :class:`DatasetError` naming the file.

    Parameters
    ----------
    path : path
        Dataset directory.
    full : bool, optional
        Load the full triangles (error if the dataset has none); False loads the gains only;
        default: whatever the dataset holds. With ``full=False`` the triangles are not read and
        the shards' hashes are taken from their metadata (the zip CRC still guards the bytes).
    check_version : bool
        Refuse a dataset written by another hyperno version (default).
    progress : bool
        Show a progress bar over the shards.

    Returns
    -------
    KernelData
        ``meta`` holds ``content_hash``, ``package_version``, ``set``, ``generator`` (its
        parameters), ``bounds``, ``grid``, ``kernel_form``, ``seed``, ``spec`` and ``path``; for
        set (a) also ``truth``: per group, the true ``sigma`` and ``r`` (ARZ: ``tau``),
        ``t_stop`` and ``blew_up`` (whether the exact adaptive loop diverged before ``T``).
    """
    from tqdm.auto import tqdm

    directory = Path(path)
    manifest = read_manifest(directory)
    mpath = directory / MANIFEST
    version = package_version()
    if check_version and manifest["package_version"] != version:
        raise DatasetError(f"{mpath} was written by hyperno {manifest['package_version']}; this "
                           f"is hyperno {version}. Regenerate the dataset, or load it with "
                           "check_version=False if you know the format and kernels agree.")
    try:
        spec = DatasetSpec.from_json(manifest["spec"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{mpath} holds an invalid spec ({type(exc).__name__}: {exc})."
                           ) from None
    if not manifest["complete"]:
        missing = spec.n_shards - shards_present(directory, spec.n_shards)
        raise DatasetError(f"{directory} is incomplete: its generation was interrupted "
                           f"({missing} of {spec.n_shards} shards missing); run "
                           "`hyperno dataset` again with the same arguments to finish it.")
    if full and not spec.full:
        raise DatasetError(f"{directory} holds gains only (it was generated without --full); "
                           "the full triangles cannot be loaded.")
    want_full = spec.full if full is None else bool(full)
    shards = manifest.get("shards")
    if not isinstance(shards, list) or len(shards) != spec.n_shards:
        raise DatasetError(f"{mpath} lists {len(shards) if isinstance(shards, list) else 0} "
                           f"shards; the spec has {spec.n_shards}.")
    keys = None if (want_full or not spec.full) else tuple(
        k for k in ("x", "c", "r", "Ku1", "Km1", "group", "t", "truth", "t_stop"))
    parts: list[dict[str, NDArray]] = []
    hashes = []
    for i, entry in enumerate(tqdm(shards, desc="loading shards", unit="shard",
                                   disable=not progress)):
        p = directory / SHARD_PATTERN.format(i)
        meta, arrays = read_shard(p, keys=keys)
        hashes.append(_check_shard(p, meta, arrays, spec, i, entry.get("sha256"),
                                   full_hash=keys is None))
        expect_n = entry.get("n_samples")
        if arrays["r"].size != expect_n:
            raise DatasetError(f"{p} holds {arrays['r'].size} samples; the manifest records "
                               f"{expect_n}.")
        parts.append(arrays)
    ch = content_hash(spec.hash(), hashes)
    if ch != manifest.get("content_hash"):
        raise DatasetError(f"{mpath}: the shards hash to content {ch[:12]}..., the manifest "
                           f"records {str(manifest.get('content_hash'))[:12]}...; the "
                           "directory was modified.")

    def cat(key: str) -> NDArray:
        return np.concatenate([p[key] for p in parts])

    meta_out = {"content_hash": ch, "package_version": manifest["package_version"],
                "format_version": FORMAT_VERSION, "set": spec.generator.name,
                "generator": spec.generator.params(), "bounds": spec.generator.bounds,
                "grid": {"N": spec.N, "x": "x_i = i/N"}, "kernel_form": spec.kernel_form,
                "seed": spec.seed, "n_draws": spec.n, "spec": manifest["spec"],
                "path": str(directory)}
    if isinstance(spec.generator, TRAJECTORY_SETS):
        group, truth, t_stop = cat("group"), cat("truth"), cat("t_stop")
        _, first = np.unique(group, return_index=True)
        T = spec.generator.T
        meta_out["truth"] = {int(group[j]): {**spec.generator.describe_truth(truth[j]),
                                             "t_stop": float(t_stop[j]),
                                             "blew_up": bool(t_stop[j] < T - 1e-9)}
                             for j in first}
    try:
        return KernelData(x=spec.x, lam=spec.lam, mu=spec.mu, c=cat("c"), r=cat("r"),
                          Ku1=cat("Ku1"), Km1=cat("Km1"), group=cat("group"),
                          Ku=cat("Ku") if want_full else None,
                          Km=cat("Km") if want_full else None, meta=meta_out)
    except DatasetError as exc:
        raise DatasetError(f"{directory}: {exc}") from None
