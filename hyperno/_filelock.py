"""An exclusive lock on an output, so that two processes never write the same one at once.

``hyperno train --out CKPT`` and ``hyperno dataset --out DIR`` (through
:func:`hyperno.learn.generate_dataset`) check that their output is free *inside* the lock, so the
check holds when two runs start at the same moment: the second is refused at once, naming the
process that holds the output. The lock is an advisory ``flock`` on a small lock file, released
by the operating system when its holder exits in any way (SIGKILL included), so a killed run
leaves no stale lock; the file itself is removed when the holder finishes.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

from hyperno._validation import HypernoError


class OutputBusyError(HypernoError):
    """Another process holds the lock of the output (it is writing it now)."""


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        return "another process"
    return f"process {pid}" if pid.isdigit() else "another process"


@contextlib.contextmanager
def output_lock(lock_file: str | os.PathLike, *, what: str,
                error: type[Exception] = OutputBusyError) -> Iterator[None]:
    """Hold an exclusive lock on ``lock_file`` (created if missing) for the ``with`` block.

    Parameters
    ----------
    lock_file : path
        The lock file; its folder must exist. It holds the holder's process id.
    what : str
        How to name the output in the message (``"--out cc.pt"``).
    error : exception class
        Raised (with a one-line message) when another process holds the lock.
    """
    path = Path(lock_file)
    if fcntl is None:  # pragma: no cover - not POSIX: an exclusive create instead
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise error(f"{what} is being written by {_holder(path)} now (lock file {path}); "
                        "wait for it to finish, or use another output.") from None
    else:
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise error(f"{what} is being written by {_holder(path)} now (lock file "
                            f"{path}); wait for it to finish, or use another output.") from None
            try:  # a holder that just finished may have removed the file we opened
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        with contextlib.suppress(OSError):
            path.unlink()
        os.close(fd)
