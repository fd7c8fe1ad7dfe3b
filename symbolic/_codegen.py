"""C code generation for CasADi Functions, compiled with the system C compiler, cached on disk.

One explicit call, :func:`compile_functions`, writes the C source, hashes it together with the
compiler and its flags, compiles it with ``subprocess.run(..., check=True)`` into a shared library
whose file name carries that hash, and loads it back with ``casadi.external``. A stale library can
never be loaded for a new source, and a library is moved into place atomically, so an interrupted
compilation leaves nothing behind. Beside each library a record of its size and SHA-256 is written
(atomically too); a cached library is loaded only if it matches its record, so a truncated, empty
or overwritten file (which ``dlopen`` would crash on, or reject with a long message) is reported in
one warning line and rebuilt. A cache directory that cannot be written (read-only, or a file) is
replaced by a per-user temporary one, with a warning naming both. The cache directory is safe to
delete.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import stat
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from hyperno._validation import HypernoError

log = logging.getLogger(__name__)

DEFAULT_FLAGS: tuple[str, ...] = ("-O3", "-march=native")

NUMPY_REMEDY = "or pass backend='numpy' to solve without compiling (same results, slower)"
"""The end of every message about compiled kernels that cannot be had: the way around them."""


class CompilerError(HypernoError, RuntimeError):
    """Compiled kernels cannot be built or loaded: the C compiler is missing or failed, or the
    cache cannot be used. The message is one self-contained sentence with the remedy (and, for a
    failed compilation, the compiler's output after it)."""


class CacheDirError(CompilerError):
    """Neither the cache directory nor the per-user temporary fallback can be written."""


def default_cache_dir() -> Path:
    """``$HYPERNO_CACHE_DIR`` if set, else ``~/.cache/hyperno``."""
    env = os.environ.get("HYPERNO_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "hyperno"


def fallback_cache_dir() -> Path:
    """The per-user temporary cache used when the configured one cannot be written:
    ``<tempdir>/hyperno-cache-<uid>``."""
    user = str(os.getuid()) if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
    return Path(tempfile.gettempdir()) / f"hyperno-cache-{user}"


def find_compiler(compiler: str | None = None) -> str:
    """Path of the C compiler: ``compiler``, else ``$CC``, else ``cc``/``gcc``/``clang`` on PATH.

    An explicit ``compiler`` or a non-empty ``$CC`` must exist: it is never silently replaced by
    another compiler. Raises :class:`CompilerError` naming it otherwise, or if none is found.
    """
    env = os.environ.get("CC")
    if compiler is not None or env:
        given, what = (compiler, "compiler") if compiler is not None else (env, "$CC")
        path = shutil.which(given) if given else None  # type: ignore[arg-type]
        if path is None:
            fix = ("pass the name or path of an installed C compiler, or leave compiler unset"
                   if compiler is not None else
                   "set CC to the name or path of an installed C compiler (one executable, "
                   "no arguments), or unset it to use cc, gcc or clang from PATH")
            raise CompilerError(
                f"{what} = {given!r} is not an executable C compiler (not found on PATH or not "
                f"executable); {fix}, {NUMPY_REMEDY}."
            )
        return path
    for cand in ("cc", "gcc", "clang"):
        path = shutil.which(cand)
        if path:
            return path
    raise CompilerError(
        "no C compiler found ($CC is not set and none of cc, gcc, clang is on PATH); install one "
        f"(for example gcc) or set CC to its path, {NUMPY_REMEDY}."
    )


def _unusable(directory: Path) -> str | None:
    """Why ``directory`` cannot hold the cache (created if missing), or None if it can."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return "it is a file, not a folder"
    except NotADirectoryError:
        return "a part of its path is a file, not a folder"
    except OSError as exc:
        return f"it cannot be created ({exc.strerror or exc})"
    if not directory.is_dir():
        return "it is not a folder"
    if not os.access(directory, os.W_OK | os.X_OK):
        return "it is not writable"
    try:  # os.access can say yes where a write fails (root on a read-only mount, ACLs, quotas)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=directory)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return f"it is not writable ({exc.strerror or exc})"
    return None


def _unsafe_fallback(directory: Path) -> str | None:
    """Why the shared-temp fallback ``directory`` must not be trusted (someone else's, or
    writable by others: libraries in it are loaded into this process), or None."""
    try:
        st = directory.lstat()
    except OSError:
        return None  # not there yet: created with mode 0o700
    if stat.S_ISLNK(st.st_mode):
        return "it is a symbolic link"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"it belongs to another user (uid {st.st_uid})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return "other users can write to it"
    return None


_warned_fallbacks: set[tuple[str, str]] = set()


def usable_cache_dir(cache: Path) -> Path:
    """``cache`` if it can be written (created if missing), else the per-user fallback
    :func:`fallback_cache_dir`, with one warning naming both per process.

    Raises
    ------
    CacheDirError
        If neither can be used; the message names the folder and the remedy.
    """
    problem = _unusable(cache)
    if problem is None:
        return cache
    fallback = fallback_cache_dir()
    if fallback.resolve() == cache.resolve():
        fb_problem: str | None = "it is the same folder"
    else:
        fb_problem = _unsafe_fallback(fallback)
        if fb_problem is None:
            try:
                fallback.mkdir(mode=0o700, parents=True, exist_ok=True)
            except OSError:
                pass  # reported by _unusable below
            fb_problem = _unsafe_fallback(fallback) or _unusable(fallback)
    if fb_problem is not None:
        raise CacheDirError(
            f"cannot use {cache} as the compiled-kernel cache ({problem}), nor the temporary "
            f"fallback {fallback} ({fb_problem}); set HYPERNO_CACHE_DIR to a writable folder, "
            f"{NUMPY_REMEDY}."
        )
    if (str(cache), str(fallback)) not in _warned_fallbacks:
        _warned_fallbacks.add((str(cache), str(fallback)))
        log.warning("cannot use %s as the compiled-kernel cache (%s); using %s instead "
                    "(set HYPERNO_CACHE_DIR to a writable folder to keep libraries across "
                    "restarts)", cache, problem, fallback)
    return fallback


def record_path(lib: Path) -> Path:
    """The record of size and SHA-256 kept beside the library ``lib``."""
    return lib.with_name(lib.name + ".sha256")


def _digest(path: Path) -> tuple[int, str]:
    """(size in bytes, SHA-256 hex digest) of a file."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def _format_record(size: int, digest: str) -> str:
    return f"sha256 {digest}\nsize {size}\n"


def library_problem(lib: Path) -> str | None:
    """Why the cached library ``lib`` must not be loaded (it does not match the record of its
    size and SHA-256 written with it, or that record is missing), or None if it matches."""
    rec = record_path(lib)
    try:
        text = rec.read_text(encoding="ascii")
    except FileNotFoundError:
        return f"has no checksum record {rec.name} (written by an older version, or damaged)"
    except (OSError, UnicodeDecodeError) as exc:
        return f"has an unreadable checksum record {rec.name} ({exc})"
    fields = dict(line.split(" ", 1) for line in text.splitlines() if " " in line)
    want_digest, want_size = fields.get("sha256", ""), fields.get("size", "")
    if len(want_digest) != 64 or not want_size.isdigit():
        return f"has a malformed checksum record {rec.name}"
    try:
        size, digest = _digest(lib)
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if size != int(want_size):
        return f"is {size} bytes long but {want_size} were written (truncated or overwritten)"
    if digest != want_digest:
        return "does not match the SHA-256 recorded when it was written (damaged or overwritten)"
    return None


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0o600 would hide it from other readers of the cache
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _cpu_fingerprint() -> str:
    # -march=native code must not be reused on another CPU sharing the cache directory.
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            lines = [ln for ln in fh if ln.startswith(("model name", "flags"))][:2]
        return "".join(lines)
    except OSError:
        import platform

        return platform.processor() + platform.machine()


def generate_c(functions: list[ca.Function], name: str, directory: Path, *,
               with_header: bool = True) -> Path:
    """Write C source (and header) for ``functions`` as ``directory/name.c``; return its path."""
    directory.mkdir(parents=True, exist_ok=True)
    cwd = os.getcwd()
    try:  # CasADi writes into the working directory
        os.chdir(directory)
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": with_header})
        for f in functions:
            cg.add(f)
        cg.generate()
    finally:
        os.chdir(cwd)
    return directory / f"{name}.c"


@dataclass(frozen=True)
class CompiledLibrary:
    """A compiled shared library and what went into it."""

    path: Path
    """The shared library."""
    key: str
    """Hash of the C source, compiler and flags."""
    source_bytes: int
    """Size of the generated C source in bytes."""
    compiled: bool
    """True if this call ran the compiler, False if the library came from the cache."""


def compile_functions(
    functions: list[ca.Function], name: str, *, cache_dir: Path | str | None = None,
    flags: tuple[str, ...] = DEFAULT_FLAGS, compiler: str | None = None,
) -> tuple[dict[str, ca.Function], CompiledLibrary]:
    """Generate, compile (or fetch from the cache) and load CasADi Functions.

    Parameters
    ----------
    functions : list of casadi.Function
        Functions to put in one library; their names must be distinct.
    name : str
        Stem of the file names.
    cache_dir : path, optional
        Where libraries are kept (default :func:`default_cache_dir`); if it cannot be written,
        the per-user :func:`fallback_cache_dir` is used, with a warning naming both.
    flags : tuple of str
        Compiler flags.
    compiler : str, optional
        Compiler executable (default ``$CC``, else ``cc``, ``gcc`` or ``clang``); an explicit one
        that does not exist is an error, never replaced by another.

    Returns
    -------
    (dict of name -> casadi.Function, CompiledLibrary)
        The loaded functions and a record of the library.

    Raises
    ------
    CompilerError
        No compiler, a failed compilation, or a library that cannot be loaded.
    CacheDirError
        Neither the cache directory nor the fallback can be written.

    Notes
    -----
    A cached library is loaded only if its size and SHA-256 match the record written beside it
    (:func:`record_path`); otherwise one warning says what is wrong and it is rebuilt.
    """
    with tempfile.TemporaryDirectory(prefix="hyperno-cg-") as tmp:
        src = generate_c(functions, name, Path(tmp), with_header=False)
        lib, key, compiled, n_bytes = _cached_build(src, name, cache_dir, flags, compiler)
    try:
        loaded = {f.name(): ca.external(f.name(), str(lib)) for f in functions}
    except RuntimeError as exc:  # CasADi's DllLibrary message: its cause is on the last line
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        raise CompilerError(
            f"cannot load the compiled library {lib} ({lines[-1] if lines else exc}); delete it "
            f"to rebuild it, or set HYPERNO_CACHE_DIR to a folder on a file system that allows "
            f"executables, {NUMPY_REMEDY}."
        ) from exc
    return loaded, CompiledLibrary(path=lib, key=key, source_bytes=n_bytes, compiled=compiled)


def _cached_build(src: Path, name: str, cache_dir: Path | str | None, flags: tuple[str, ...],
                  compiler: str | None) -> tuple[Path, str, bool, int]:
    """``src`` compiled into the cache, keyed by the source, compiler and flags (and CPU for
    ``-march=native``), unless a matching library is there: ``(library, key, compiled,
    source bytes)``."""
    cc = find_compiler(compiler)
    cache = usable_cache_dir(Path(cache_dir) if cache_dir is not None else default_cache_dir())
    source = src.read_bytes()
    h = hashlib.sha256(source)
    h.update(cc.encode())
    h.update(" ".join(flags).encode())
    if "-march=native" in flags:
        h.update(_cpu_fingerprint().encode())
    key = h.hexdigest()[:20]
    lib = cache / f"{name}_{key}.so"
    compiled = False
    problem = library_problem(lib) if lib.exists() else None
    if problem is not None:
        log.warning("cached library %s %s; rebuilding it", lib, problem)
    if problem is not None or not lib.exists():
        _build(cc, flags, src, lib, name, len(source))
        compiled = True
    return lib, key, compiled, len(source)


def compile_c(source: str, name: str, *, cache_dir: Path | str | None = None,
              flags: tuple[str, ...] = DEFAULT_FLAGS, compiler: str | None = None
              ) -> CompiledLibrary:
    """Compile hand-written C ``source`` into a shared library in the cache (as
    :func:`compile_functions`: hash-keyed, checksummed, built atomically), for ``ctypes``.

    Raises
    ------
    CompilerError, CacheDirError
        As :func:`compile_functions`.
    """
    with tempfile.TemporaryDirectory(prefix="hyperno-cg-") as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(source, encoding="ascii")
        lib, key, compiled, n_bytes = _cached_build(src, name, cache_dir, flags, compiler)
    return CompiledLibrary(path=lib, key=key, source_bytes=n_bytes, compiled=compiled)


def _build(cc: str, flags: tuple[str, ...], src: Path, lib: Path, name: str,
           source_bytes: int) -> None:
    """Compile ``src`` into ``lib`` and write its record: both through temporary files in the
    cache, moved into place (record first), so that no reader sees a partial file."""
    cache = lib.parent
    fd, tmp_lib = tempfile.mkstemp(prefix=f".{name}_", suffix=".so", dir=cache)
    os.close(fd)
    cmd = [cc, *flags, "-shared", "-fPIC", str(src), "-o", tmp_lib, "-lm"]
    log.info("compiling %s (%d kB of C, cached afterwards under %s)", name,
             source_bytes // 1000, cache)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise CompilerError(
                f"{' '.join(cmd)} failed with exit code {proc.returncode}; {NUMPY_REMEDY}. "
                f"The compiler said:\n{proc.stderr}"
            )
        size, digest = _digest(Path(tmp_lib))
        _atomic_write_text(record_path(lib), _format_record(size, digest))
        os.replace(tmp_lib, lib)
    finally:
        if os.path.exists(tmp_lib):
            os.unlink(tmp_lib)
