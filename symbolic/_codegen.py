"""C code generation for CasADi Functions, compiled with the system C compiler, cached on disk.

One explicit call, :func:`compile_functions`, writes the C source, hashes it together with the
compiler and its flags, compiles it with ``subprocess.run(..., check=True)`` into a shared library
whose file name carries that hash, and loads it back with ``casadi.external``. A stale library can
never be loaded for a new source, and a library is moved into place atomically, so an interrupted
compilation leaves nothing behind. The cache directory is safe to delete.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

DEFAULT_FLAGS: tuple[str, ...] = ("-O3", "-march=native")


class CompilerError(RuntimeError):
    """The C compiler is missing or failed; the message carries its output."""


def default_cache_dir() -> Path:
    """``$HYPERNO_CACHE_DIR`` if set, else ``~/.cache/hyperno``."""
    env = os.environ.get("HYPERNO_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "hyperno"


def find_compiler(compiler: str | None = None) -> str:
    """Path of the C compiler: ``compiler``, else ``$CC``, else ``cc``/``gcc``/``clang`` on PATH."""
    candidates = [compiler] if compiler else [os.environ.get("CC"), "cc", "gcc", "clang"]
    for cand in candidates:
        if cand and shutil.which(cand):
            return shutil.which(cand)  # type: ignore[return-value]
    raise CompilerError(
        "no C compiler found (tried $CC, cc, gcc, clang); install gcc or use backend='numpy'."
    )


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
        Where libraries are kept (default :func:`default_cache_dir`).
    flags : tuple of str
        Compiler flags.
    compiler : str, optional
        Compiler executable (default ``$CC`` or ``cc``).

    Returns
    -------
    (dict of name -> casadi.Function, CompiledLibrary)
        The loaded functions and a record of the library.
    """
    cc = find_compiler(compiler)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="hyperno-cg-") as tmp:
        src = generate_c(functions, name, Path(tmp), with_header=False)
        source = src.read_bytes()
        h = hashlib.sha256(source)
        h.update(cc.encode())
        h.update(" ".join(flags).encode())
        if "-march=native" in flags:
            h.update(_cpu_fingerprint().encode())
        key = h.hexdigest()[:20]
        lib = cache / f"{name}_{key}.so"
        compiled = False
        if not lib.exists():
            fd, tmp_lib = tempfile.mkstemp(prefix=f".{name}_", suffix=".so", dir=cache)
            os.close(fd)
            cmd = [cc, *flags, "-shared", "-fPIC", str(src), "-o", tmp_lib, "-lm"]
            log.info("compiling %s (%d kB of C, cached afterwards under %s)", name,
                     len(source) // 1000, cache)
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0:
                    raise CompilerError(
                        f"{' '.join(cmd)} failed with exit code {proc.returncode}:\n{proc.stderr}"
                    )
                os.replace(tmp_lib, lib)
            finally:
                if os.path.exists(tmp_lib):
                    os.unlink(tmp_lib)
            compiled = True
    loaded = {f.name(): ca.external(f.name(), str(lib)) for f in functions}
    return loaded, CompiledLibrary(path=lib, key=key, source_bytes=len(source), compiled=compiled)
