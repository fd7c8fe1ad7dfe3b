"""Trained models shipped with the package (``hyperno/learn/pretrained/``).

Each model is two files in the package folder ``pretrained/``: ``NAME.pt``, a checkpoint of
:mod:`hyperno.learn` (its optimizer state left out), and ``NAME.json``, its metadata::

    {"name", "file", "sha256", "N", "preset", "description", "scenario",
     "dataset": {...spec...}, "train_command": [...], "accuracy": {...}, "created"}

The folder is searched for ``*.json`` files, so a model is shipped by dropping its two files
there. Loading checks the checkpoint's SHA-256 against the metadata before torch reads it: a
damaged or replaced file raises :class:`PretrainedError` naming it. Listing reads only the JSON
files (no torch).
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from hyperno._validation import HypernoError, ParameterError

log = logging.getLogger(__name__)

FOLDER = Path(__file__).resolve().parent / "pretrained"
"""Where the shipped models live (package data of ``hyperno.learn``)."""
REQUIRED = ("name", "file", "sha256", "N", "preset", "description", "scenario", "dataset",
            "train_command", "accuracy", "created")
"""The metadata fields every shipped model has."""


class PretrainedError(HypernoError, ValueError):
    """A shipped model's files are missing, damaged or inconsistent with its metadata."""


def file_sha256(path: Path) -> str:
    """SHA-256 (hex) of the bytes of ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_meta(path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PretrainedError(f"shipped model metadata {path} is unreadable "
                              f"({type(exc).__name__}: {exc}).") from None
    missing = [k for k in REQUIRED if not isinstance(meta, dict) or k not in meta]
    if missing:
        raise PretrainedError(f"shipped model metadata {path} lacks {', '.join(missing)}.")
    if meta["name"] != path.stem:
        raise PretrainedError(f"{path} names the model {meta['name']!r}; the file is "
                              f"{path.name}: the two must agree.")
    return meta


def catalog(folder: Path | None = None) -> dict[str, dict[str, Any]]:
    """``{name: metadata}`` of the models in ``folder`` (default :data:`FOLDER`), sorted by name.

    A metadata file that cannot be read is skipped with a warning in the log, so that one bad
    model does not hide the others; :func:`pretrained_path` of that name raises.
    """
    folder = FOLDER if folder is None else Path(folder)
    out: dict[str, dict[str, Any]] = {}
    for p in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            out[p.stem] = _read_meta(p)
        except PretrainedError as exc:
            log.warning("%s", exc)
    return out


def pretrained_info(name: str, *, folder: Path | None = None) -> dict[str, Any]:
    """The metadata of the shipped model ``name`` (a :class:`ParameterError` lists the names
    if it is not one)."""
    folder = FOLDER if folder is None else Path(folder)
    path = folder / f"{name}.json"
    if not isinstance(name, str) or not name or "/" in name or not path.is_file():
        names = sorted(catalog(folder))
        raise ParameterError(f"no shipped model is called {name!r}; the shipped models are: "
                             f"{', '.join(names) if names else 'none'}.", name="name",
                             value=name, allowed=", ".join(names) if names else "none")
    return _read_meta(path)


def pretrained_path(name: str, *, folder: Path | None = None) -> Path:
    """The checkpoint file of the shipped model ``name``, after checking its SHA-256 against
    the metadata (:class:`PretrainedError` if it is missing or differs)."""
    folder = FOLDER if folder is None else Path(folder)
    meta = pretrained_info(name, folder=folder)
    ck = folder / str(meta["file"])
    if not ck.is_file():
        raise PretrainedError(f"shipped model {name!r}: its checkpoint {ck} is missing "
                              "(reinstall hyperno, or regenerate it with the metadata's "
                              "train_command).")
    digest = file_sha256(ck)
    if digest != meta["sha256"]:
        raise PretrainedError(f"shipped model {name!r}: {ck} is damaged (its SHA-256 is "
                              f"{digest[:12]}..., the metadata records "
                              f"{str(meta['sha256'])[:12]}...); reinstall hyperno or "
                              "regenerate it with the metadata's train_command.")
    return ck


def pretrained(name: str | None = None, **kwargs: Any) -> Any:
    """The shipped models: their names, or one of them as a ready kernel provider.

    Parameters
    ----------
    name : str, optional
        Without it, the list of shipped model names (sorted; reads only the metadata, no torch).
        With it, that model as a :class:`~hyperno.learn.NetworkKernels` (``.N`` its grid,
        ``.name`` the model name), its checkpoint's checksum checked first.
    **kwargs
        Passed to :class:`~hyperno.learn.NetworkKernels` (``on_ood``, ``margin``, ``backend``).

    Returns
    -------
    list of str or NetworkKernels

    Raises
    ------
    ParameterError
        ``name`` is not a shipped model (the message lists them).
    PretrainedError
        The checkpoint is missing or damaged, or its grid is not the metadata's ``N``.
    """
    if name is None:
        return list(catalog())
    path = pretrained_path(name)
    meta = pretrained_info(name)
    from ._provider import NetworkKernels
    from ._train import load_checkpoint

    # the checksum pins the exact file, so the version check would only refuse a shipped model
    # after a version bump; it is recorded in the metadata instead
    ck = load_checkpoint(path, check_version=False)
    if int(ck.grid["N"]) != int(meta["N"]):
        raise PretrainedError(f"shipped model {name!r}: the checkpoint's grid has "
                              f"N = {ck.grid['N']}, the metadata says N = {meta['N']}.")
    return NetworkKernels(ck.model, name=name, **kwargs)


def resolve_model(spec: str) -> Path:
    """A ``--model`` argument as a checkpoint file: an existing path as given, else the name of
    a shipped model (checksum checked); a :class:`ParameterError` names both readings."""
    p = Path(spec)
    if p.exists():
        return p
    if (FOLDER / f"{spec}.json").is_file():
        return pretrained_path(spec)
    names = sorted(catalog())
    raise ParameterError(f"--model {spec} does not exist as a checkpoint file, and no shipped "
                         f"model has that name (shipped: {', '.join(names) if names else 'none'})"
                         ".",
                         name="model", value=spec,
                         allowed="a checkpoint file or " + (", ".join(names) or "a shipped name"))


def write_pretrained(checkpoint: str | Path, name: str, *, description: str, scenario: str,
         dataset: dict[str, Any], train_command: list[str], accuracy: dict[str, Any],
         folder: Path | None = None, created: str | None = None) -> Path:
    """Write ``NAME.pt`` (the checkpoint without its optimizer state, which only resuming needs)
    and ``NAME.json`` (the metadata above, plus the config, options and versions) into
    ``folder`` (default :data:`FOLDER`); returns the JSON file.

    ``dataset`` is the training set's spec (the ``spec`` of its manifest), ``train_command``
    the shell commands that regenerate the model, ``accuracy`` the measured numbers."""
    import datetime

    import torch

    from ._train import _read, save_checkpoint

    folder = FOLDER if folder is None else Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = dict(_read(checkpoint))
    state.pop("optimizer", None)
    pt = save_checkpoint(state, folder / f"{name}.pt")
    cfg = json.loads(state["config"])
    grid = json.loads(state["grid"])
    meta = {"name": name, "file": pt.name, "sha256": file_sha256(pt), "N": int(grid["N"]),
            "preset": cfg["preset"], "description": description, "scenario": scenario,
            "dataset": dataset, "dataset_hash": state["dataset_hash"],
            "train_command": list(train_command), "accuracy": accuracy,
            "created": created or datetime.datetime.now(datetime.timezone.utc)
            .strftime("%Y-%m-%dT%H:%M:%SZ"),
            "package_version": state["package_version"], "torch_version": torch.__version__,
            "config": cfg, "options": json.loads(state["options"])}
    path = folder / f"{name}.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1) + "\n")
    tmp.replace(path)
    return path


def evaluate_pretrained(name: str, *, n: int | None = None, seed: int | None = None,
                        workdir: str | Path | None = None) -> dict[str, Any]:
    """Measure the shipped model ``name`` on fresh draws of its metadata's test set.

    The metadata's ``accuracy["test_set"]`` names the set (``{"set", "generator", "N", "n",
    "seed", "norm_floor"}``, a :class:`~hyperno.learn.DatasetSpec` in words); ``n`` and ``seed``
    override its size and seed. The relative L2 gain error of each sample divides by
    ``max(||K(1, .)||, norm_floor * median ||K(1, .)||)`` (ARZ runs start at zero estimates,
    whose kernels are zero).

    Returns
    -------
    dict
        ``median``, ``p99``, ``max`` of the per-sample errors, ``samples``, ``seed``, ``ood``
        (inputs the provider flags as out of distribution).
    """
    import tempfile

    import numpy as np

    from ._dataset import DatasetSpec, generate_dataset, load_dataset
    from ._sampling import make_generator
    from ._train import gain_errors

    meta = pretrained_info(name)
    ts = dict(meta["accuracy"].get("test_set") or {})
    if not ts:
        raise PretrainedError(f"shipped model {name!r} records no test set "
                              "(accuracy['test_set']); its claim cannot be checked here.")
    spec = DatasetSpec(generator=make_generator(ts["set"], **ts.get("generator", {})),
                       n=int(n if n is not None else ts["n"]), N=int(ts["N"]),
                       seed=int(seed if seed is not None else ts["seed"]))
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        data = load_dataset(generate_dataset(Path(tmp) / "test", spec, workers=1,
                                             progress=False))
    net = pretrained(name, on_ood="count")
    norms = np.linalg.norm(np.concatenate([data.Ku1, data.Km1], axis=1), axis=1)
    floor = float(ts.get("norm_floor", 0.0)) * float(np.median(norms))
    e = gain_errors(net.model, data, floor=floor)
    ood = sum(bool(net.is_out_of_distribution(data.c[k], float(data.r[k])))
              for k in range(len(data.r)))
    return {"median": float(np.median(e)), "p99": float(np.quantile(e, 0.99)),
            "max": float(e.max()), "samples": int(e.size), "seed": spec.seed, "ood": int(ood)}
