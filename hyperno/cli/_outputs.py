"""Checks of output paths, run before any heavy work so a bad path fails in one sentence.

Writability is judged in two steps: :func:`os.access` on the folder itself or, if it does not
exist yet, on its nearest existing ancestor (where it would be created); then a real try: the
missing folders are created, a temporary file is created in the folder and removed, and the
folders created for the try are removed again (the caller creates them when it writes). The try
is needed because ``os.access`` reports only the permission bits of the real user: for root they
do not restrict writing, and a folder such as ``/proc`` passes the check although nothing can be
created in it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hyperno._validation import ParameterError


def _nearest_existing(path: Path) -> Path:
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def _dir_problem(full: Path, file: Path | None = None) -> OSError | None:
    """Why files (or the file ``file``, inside it) cannot be written into the folder ``full``
    (absolute), or None."""
    if full.exists() and not full.is_dir():
        return NotADirectoryError(f"{full} is a file, not a folder")
    base = _nearest_existing(full)
    if not base.is_dir():
        return NotADirectoryError(f"{base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        where = f"the folder {base}" if base == full else f"{base}, where it would be created,"
        return PermissionError(f"{where} does not allow writing (permission denied or a "
                               "read-only file system)")
    return _try_writing(full, file)


def _try_writing(full: Path, file: Path | None = None) -> OSError | None:
    """Create the missing folders of ``full`` and a file in it (``file``, which must not exist,
    or a temporary one), and remove them again; return the error of the step that failed, or
    None."""
    created: list[Path] = []
    probe = full
    while not probe.exists() and probe != probe.parent:
        created.append(probe)
        probe = probe.parent
    step = ""
    try:
        for folder in reversed(created):
            step = f"creating the folder {folder}"
            folder.mkdir()
        if file is None:
            step = f"creating a file in {full}"
            fd, name = tempfile.mkstemp(prefix=".hyperno-probe-", dir=full)
        else:
            step = f"creating {file}"
            fd, name = os.open(file, os.O_WRONLY | os.O_CREAT | os.O_EXCL), str(file)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        return type(exc)(f"{step} failed ({exc.strerror or exc})")
    finally:
        for folder in created:
            try:
                folder.rmdir()
            except OSError:
                pass
    return None


def check_output_dir(path: str | Path, *, what: str = "output folder") -> Path:
    """Return ``path`` as a :class:`~pathlib.Path` if files can be written into it.

    The folder may be missing (it is created by whoever writes into it), but then every existing
    part of the path must be a folder and the deepest existing one writable.

    Parameters
    ----------
    path : str or Path
        The folder.
    what : str
        How to name it in the message (e.g. ``"--out"``).

    Raises
    ------
    NotADirectoryError
        ``path``, or one of its ancestors, is a file.
    PermissionError
        The folder (or the ancestor it would be created in) is not writable.
    """
    path = Path(path)
    problem = _dir_problem(path.absolute())
    if problem is not None:
        raise type(problem)(f"{what} {path} cannot be used as a folder to write into: "
                            f"{problem}; choose another folder.")
    return path


def check_output_file(path: str | Path, *, what: str = "output file") -> Path:
    """Return ``path`` if a file can be written there (created or replaced).

    Raises
    ------
    IsADirectoryError
        ``path`` is an existing folder.
    PermissionError
        ``path`` exists and is not writable, or its folder is not writable.
    NotADirectoryError
        A part of its folder path is a file.
    """
    path = Path(path)
    full = path.absolute()
    if full.is_dir():
        raise IsADirectoryError(f"{what} {path} is a folder; give a file name.")
    if full.exists() and not os.access(full, os.W_OK):
        raise PermissionError(f"{what} {path} cannot be written: the file exists and does not "
                              "allow writing (permission denied); choose another file name.")
    if full.exists():
        try:  # opened for appending, nothing written: the file is left as it is
            os.close(os.open(full, os.O_WRONLY | os.O_APPEND))
        except OSError as exc:
            raise type(exc)(f"{what} {path} cannot be written: the file exists and cannot be "
                            f"opened for writing ({exc.strerror or exc}); choose another file "
                            "name.") from None
    problem = _dir_problem(full.parent, None if full.exists() else full)
    if problem is not None:
        raise type(problem)(f"{what} {path} cannot be written: {problem}; choose another "
                            "path.")
    return path


def image_path(path: str | Path, *, what: str = "--plot", default_suffix: str = ".png") -> Path:
    """The file a figure saved under ``path`` lands in, checked to be writable.

    Matplotlib appends ``default_suffix`` when ``path`` has no suffix, so the path is normalised
    the same way here and the caller can report the file actually written. A suffix matplotlib
    cannot write is an error.

    Raises
    ------
    ParameterError
        The suffix names no image format matplotlib knows.
    OSError
        See :func:`check_output_file`.
    """
    from matplotlib.backend_bases import FigureCanvasBase

    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{what} {path} is a folder; give a file name.")
    if not path.suffix:
        path = path.with_name(path.name + default_suffix)
    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        listed = ", ".join("." + f for f in sorted(formats))
        raise ParameterError(f"{what} {path}: unknown image format {path.suffix!r}; use one of "
                             f"{listed}.", name=what, value=str(path), allowed=f"one of {listed}")
    return check_output_file(path, what=what)


OVERWRITE_HELP = ("replace {what} if it exists (without --overwrite an existing one is "
                  "refused, as by every hyperno command that writes files)")


def add_overwrite(parser: object, what: str) -> None:
    """Add ``--overwrite`` to ``parser`` (an :class:`argparse.ArgumentParser`); ``what`` names
    the outputs it lets the command replace."""
    parser.add_argument("--overwrite", action="store_true",  # type: ignore[attr-defined]
                        help=OVERWRITE_HELP.format(what=what))


def refuse_existing(paths: list[Path], *, what: str, overwrite: bool) -> None:
    """The one policy for existing outputs: unless ``overwrite``, a :class:`FileExistsError`
    (one line, exit 2) naming the first of ``paths`` that exists and ``--overwrite``."""
    if overwrite:
        return
    there = [p for p in paths if p.exists()]
    if there:
        more = f" (and {len(there) - 1} more)" if len(there) > 1 else ""
        verb, it = ("exist", "them") if len(there) > 1 else ("exists", "it")
        raise FileExistsError(f"{what}: {there[0]}{more} {verb}; pass --overwrite to replace "
                              f"{it}, or choose another path.")


def strict_json(data: object) -> str:
    """``data`` as standard JSON text (indent 2): every non-finite float (NaN, +-inf, which
    Python's :mod:`json` would write as the non-standard ``NaN`` / ``Infinity``) becomes
    ``null``, so any JSON reader can load the file."""
    import json
    import math

    def clean(x: object) -> object:
        if isinstance(x, float):
            return x if math.isfinite(x) else None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if hasattr(x, "tolist") and hasattr(x, "dtype"):  # numpy scalars and arrays
            return clean(x.tolist())
        return x

    return json.dumps(clean(data), indent=2, allow_nan=False)
