"""The compiled-kernel cache: damaged libraries, unusable cache folders, explicit compilers.

A damaged library is loaded only in a child process (``dlopen`` of a truncated file can kill the
process with SIGBUS); every test uses its own cache folder.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from hyperno.symbolic import (
    CacheDirError,
    CompilerError,
    _codegen,
    compile_functions,
    fallback_cache_dir,
    find_compiler,
    library_problem,
    record_path,
)

# A library of about 270 kB (a 180 x 180 constant matrix), so that it can be truncated to
# 1,000 and to 200,000 bytes as in the report. The child evaluates it and prints the result.
CHILD = r"""
import json, logging, sys
import casadi as ca, numpy as np
logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
n = 180
A = np.sin(np.arange(n * n).reshape(n, n) * 0.37)
x = ca.MX.sym("x", n)
f = ca.Function("cache_test_big", [x], [ca.mtimes(ca.DM(A), x) + ca.sin(x)])
if sys.argv[1] == "raw":  # load the given file without hyperno's checks
    g = ca.external("cache_test_big", sys.argv[2])
    lib = {"path": sys.argv[2], "compiled": False}
else:
    from hyperno.symbolic import compile_functions
    loaded, info = compile_functions([f], "cache_test", cache_dir=sys.argv[2])
    g = loaded["cache_test_big"]
    lib = {"path": str(info.path), "compiled": info.compiled}
v = np.linspace(0.0, 1.0, n)
err = float(np.abs(np.array(g(v)).ravel() - (A @ v + np.sin(v))).max())
print(json.dumps({**lib, "err": err}))
"""


def run_child(mode: str, arg: Path, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", CHILD, mode, str(arg)], capture_output=True,
                          text=True, timeout=120, **kw)  # type: ignore[call-overload]


def child_result(proc: subprocess.CompletedProcess[str]) -> dict:
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def damage(lib: Path, how: str) -> None:
    data = lib.read_bytes()
    if how == "truncated_1000":
        lib.write_bytes(data[:1000])
    elif how == "truncated_200000":
        assert len(data) > 200_000
        lib.write_bytes(data[:200_000])
    elif how == "empty":
        lib.write_bytes(b"")
    elif how == "garbage":
        lib.write_bytes(np.random.default_rng(0).bytes(len(data)))
    elif how == "one_byte_flipped":  # same size: only the checksum sees it
        mid = len(data) // 2
        lib.write_bytes(data[:mid] + bytes([data[mid] ^ 0xFF]) + data[mid + 1:])
    else:
        raise AssertionError(how)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes]:
    """A cache holding the test library, built by a child process; (library, its bytes)."""
    cache = tmp_path_factory.mktemp("cache-built")
    res = child_result(run_child("hyperno", cache))
    assert res["compiled"] and res["err"] < 1e-12
    lib = Path(res["path"])
    return lib, lib.read_bytes()


DAMAGES = ["truncated_1000", "truncated_200000", "empty", "garbage"]


@pytest.mark.parametrize("how", DAMAGES)
def test_damaged_library_unchecked_crashes_or_fails(built: tuple[Path, bytes], how: str,
                                                    tmp_path: Path) -> None:
    """The hazard itself: loaded without checks, a damaged library kills the process (SIGBUS)
    or fails with CasADi's DllLibrary message."""
    lib = tmp_path / built[0].name
    lib.write_bytes(built[1])
    damage(lib, how)
    proc = run_child("raw", lib)
    assert proc.returncode != 0
    crashed = proc.returncode in (-signal.SIGBUS, -signal.SIGSEGV)
    assert crashed or "DllLibrary" in proc.stderr, (proc.returncode, proc.stderr[-2000:])


@pytest.mark.parametrize("how", [*DAMAGES, "one_byte_flipped", "no_record"])
def test_damaged_library_is_reported_and_rebuilt(built: tuple[Path, bytes], how: str,
                                                 tmp_path: Path) -> None:
    """Through compile_functions the same damage gives one warning line naming the library and
    what is wrong, a rebuilt library that computes A v + sin v, and a quiet next run."""
    good, data = built
    cache = tmp_path / "cache"
    cache.mkdir()
    lib = cache / good.name
    lib.write_bytes(data)
    shutil.copy(record_path(good), record_path(lib))
    assert library_problem(lib) is None
    if how == "no_record":
        record_path(lib).unlink()
    else:
        damage(lib, how)
    problem = library_problem(lib)
    assert problem is not None
    proc = run_child("hyperno", cache)
    res = child_result(proc)
    assert res["compiled"] and res["path"] == str(lib) and res["err"] < 1e-12
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("WARNING") and str(lib) in lines[0] and "rebuilding" in lines[0]
    assert problem in lines[0]
    assert library_problem(lib) is None and lib.read_bytes() == data  # gcc is deterministic
    again = run_child("hyperno", cache)
    assert not child_result(again)["compiled"] and again.stderr.strip() == ""


def small_function() -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("cache_test_small", [x], [ca.exp(x) * x])


def check_small(loaded: dict[str, ca.Function]) -> None:
    v = np.array([0.1, -0.4, 2.0])
    np.testing.assert_allclose(np.array(loaded["cache_test_small"](v)).ravel(), np.exp(v) * v,
                               rtol=1e-15)


def test_record_written_beside_library(tmp_path: Path) -> None:
    """The record holds the library's size and SHA-256; no temporary files are left."""
    import hashlib

    loaded, lib = compile_functions([small_function()], "small", cache_dir=tmp_path)
    check_small(loaded)
    data = lib.path.read_bytes()
    text = record_path(lib.path).read_text()
    assert f"sha256 {hashlib.sha256(data).hexdigest()}" in text
    assert f"size {len(data)}" in text
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [lib.path.name, record_path(lib.path).name])


@pytest.fixture
def private_tempdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """tempfile.gettempdir() (where the fallback cache lives) inside this test's folder."""
    tmp = tmp_path / "systemp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setattr(_codegen, "_warned_fallbacks", set())
    return tmp


@pytest.mark.parametrize("kind", ["is_a_file", "under_a_file"])
def test_cache_dir_that_is_a_file_falls_back(kind: str, tmp_path: Path, private_tempdir: Path,
                                            monkeypatch: pytest.MonkeyPatch,
                                            caplog: pytest.LogCaptureFixture) -> None:
    """HYPERNO_CACHE_DIR that is a file (FileExistsError before) or lies under a file
    (NotADirectoryError): one warning naming both folders, libraries go to the fallback."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    bad = blocker if kind == "is_a_file" else blocker / "sub" / "cache"
    monkeypatch.setenv("HYPERNO_CACHE_DIR", str(bad))
    with caplog.at_level(logging.WARNING, logger="hyperno.symbolic._codegen"):
        loaded, lib = compile_functions([small_function()], "small")
        compile_functions([small_function()], "small")  # warned once per process
    check_small(loaded)
    fb = fallback_cache_dir()
    assert fb.parent == private_tempdir and lib.path.parent == fb
    assert oct(fb.stat().st_mode & 0o777) == oct(0o700)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and str(bad) in warnings[0] and str(fb) in warnings[0]
    assert blocker.read_text() == "not a folder"


def test_read_only_cache_dir_falls_back_monkeypatched(tmp_path: Path, private_tempdir: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    """A folder that the OS reports not writable (os.access, as for a non-root user on a
    read-only folder) is not used; root ignores chmod, so the real case is the next test."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == ro
                        else real_access(p, mode, **kw))
    with caplog.at_level(logging.WARNING, logger="hyperno.symbolic._codegen"):
        loaded, lib = compile_functions([small_function()], "small", cache_dir=ro)
    check_small(loaded)
    assert lib.path.parent == fallback_cache_dir() and list(ro.iterdir()) == []
    assert any(str(ro) in r.getMessage() and "not writable" in r.getMessage()
               for r in caplog.records)


def test_read_only_cache_dir_falls_back_for_real(tmp_path: Path) -> None:
    """An empty read-only HYPERNO_CACHE_DIR (PermissionError before): the child warns once
    with both folders and runs from the per-user temporary cache. As a normal user the folder
    is chmod 0o555; root ignores that, so as root the child runs in a private mount namespace
    where the folder is a read-only bind mount (writes fail with EROFS, for root too)."""
    ro, tmp = tmp_path / "ro", tmp_path / "tmp"
    ro.mkdir()
    tmp.mkdir()
    ro.chmod(0o555)
    env = {**os.environ, "HYPERNO_CACHE_DIR": str(ro), "TMPDIR": str(tmp)}
    cmd = [sys.executable, "-c", CHILD, "hyperno", str(ro)]
    if os.geteuid() == 0:
        probe = subprocess.run(["unshare", "-rm", "sh", "-c", 'mount --bind -o ro "$0" "$0" '
                                '&& ! touch "$0/x" 2>/dev/null', str(ro)], capture_output=True)
        if probe.returncode != 0:
            pytest.skip("running as root without unshare/mount: no way to make a read-only "
                        "folder (the os.access test above still runs)")
        cmd = ["unshare", "-rm", "sh", "-c", 'mount --bind -o ro "$0" "$0" && exec "$@"',
               str(ro), *cmd]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
        res = child_result(proc)
        fb = tmp / f"hyperno-cache-{os.getuid()}"
        assert res["compiled"] and Path(res["path"]).parent == fb and res["err"] < 1e-12
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and str(ro) in lines[0] and str(fb) in lines[0], proc.stderr
        assert "not writable" in lines[0]
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_no_usable_cache_dir_is_one_sentence(tmp_path: Path, private_tempdir: Path) -> None:
    """Cache folder and fallback both unusable: one sentence with both folders and the remedy."""
    bad = tmp_path / "a_file"
    bad.write_text("x")
    fallback_cache_dir().write_text("the fallback is a file too")
    with pytest.raises(CacheDirError) as info:
        compile_functions([small_function()], "small", cache_dir=bad)
    msg = str(info.value)
    assert isinstance(info.value, CompilerError)
    assert "\n" not in msg and str(bad) in msg and str(fallback_cache_dir()) in msg
    assert "HYPERNO_CACHE_DIR" in msg and "backend='numpy'" in msg


def test_fallback_owned_by_others_is_not_used(tmp_path: Path, private_tempdir: Path) -> None:
    """A fallback folder that others can write to is refused: its libraries would be loaded."""
    fb = fallback_cache_dir()
    fb.mkdir()
    fb.chmod(0o777)
    bad = tmp_path / "a_file"
    bad.write_text("x")
    with pytest.raises(CacheDirError, match="other users can write"):
        compile_functions([small_function()], "small", cache_dir=bad)


def test_explicit_compiler_that_does_not_exist_is_an_error(monkeypatch: pytest.MonkeyPatch,
                                                            tmp_path: Path) -> None:
    """CC=/nonexistent/cc (or compiler=) names the missing compiler; it is not replaced by cc."""
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(CompilerError, match="/nonexistent/cc") as info:
        find_compiler()
    assert "$CC" in str(info.value) and "backend='numpy'" in str(info.value)
    with pytest.raises(CompilerError, match="/nonexistent/cc"):
        compile_functions([small_function()], "small", cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.delenv("CC")
    with pytest.raises(CompilerError, match="compiler = '/nonexistent/gcc'"):
        find_compiler("/nonexistent/gcc")
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None
    monkeypatch.setenv("CC", cc)
    assert find_compiler() == cc
    monkeypatch.setenv("CC", "")  # empty means unset
    assert find_compiler() == (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang"))
    monkeypatch.setenv("CC", "gcc -m64")  # one executable, no arguments: named, not replaced
    with pytest.raises(CompilerError, match=r"\$CC = 'gcc -m64'.*one executable, no arguments"):
        find_compiler()


def test_missing_compiler_message_names_numpy_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    """No $CC and no cc/gcc/clang on PATH: a one-sentence CompilerError with the way around."""
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", "")
    with pytest.raises(CompilerError) as info:
        find_compiler()
    msg = str(info.value)
    assert "\n" not in msg and "no C compiler found" in msg and "backend='numpy'" in msg
