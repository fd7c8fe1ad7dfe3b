"""Outputs under concurrency and failure (issue 17, section 1): two ``train`` or ``dataset`` runs
into one ``--out`` at once (one is refused), a ``dataset`` that fails its checks or cannot reach
its scheduler leaves nothing behind, and local workers exit when their parent is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hyperno._filelock import output_lock
from hyperno.cli._main import main

HYPERNO = [sys.executable, "-c", "import sys; from hyperno.cli import main; sys.exit(main())"]


def _one_error_line(capsys: pytest.CaptureFixture) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hyperno: error: "), lines
    return lines[0]


def test_train_is_refused_while_another_process_writes_the_same_out(tmp_path, capsys) -> None:
    (tmp_path / "ds").mkdir()
    out = tmp_path / "m.pt"
    with output_lock(tmp_path / ".m.pt.lock", what="test"):
        assert main(["train", "--data", str(tmp_path / "ds"), "--out", str(out),
                     "--no-progress"]) == 2
    msg = _one_error_line(capsys)
    assert f"--out {out} is being written by process {os.getpid()} now" in msg
    assert not out.exists() and not (tmp_path / ".m.pt.lock").exists()


def test_dataset_is_refused_while_another_process_writes_the_same_out(tmp_path,
                                                                       capsys) -> None:
    out = tmp_path / "ds"
    out.mkdir()
    with output_lock(out / ".lock", what="test"):
        assert main(["dataset", "--set", "theorem", "--n", "2", "--N", "10", "--out", str(out),
                     "--workers", "1", "--no-progress"]) == 2
    assert f"is being written by process {os.getpid()} now" in _one_error_line(capsys)
    assert list(out.iterdir()) == []


def test_the_lock_is_released_when_its_holder_is_killed(tmp_path) -> None:
    lock = tmp_path / "x.lock"
    code = ("import sys, time; from hyperno._filelock import output_lock\n"
            f"with output_lock({str(lock)!r}, what='x'):\n"
            "    print('held', flush=True); time.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(Exception, match=f"process {p.pid}"):
            with output_lock(lock, what="x"):
                pass
    finally:
        p.kill()
        p.wait()
    with output_lock(lock, what="x"):  # SIGKILL released it: no stale lock
        pass


def test_dataset_with_a_bad_horizon_writes_nothing_and_the_corrected_run_works(
        tmp_path, capsys) -> None:
    out = tmp_path / "d2"
    argv = ["dataset", "--set", "paper", "--n", "1", "--N", "20", "--out", str(out),
            "--workers", "1", "--no-progress", "--T", "0.1"]
    assert main(argv + ["--dt", "0.003"]) == 2
    assert "is not a whole number of steps" in _one_error_line(capsys)
    assert not out.exists()
    assert main(argv + ["--dt", "0.005"]) == 0
    assert (out / "manifest.json").is_file()


def test_dataset_with_an_unreachable_scheduler_writes_nothing(tmp_path, monkeypatch,
                                                              capsys) -> None:
    pytest.importorskip("distributed")
    import dask

    out = tmp_path / "d3"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        assert main(["dataset", "--set", "theorem", "--n", "2", "--N", "10", "--out", str(out),
                     "--no-progress", "--scheduler", "tcp://127.0.0.1:9"]) == 2
    msg = _one_error_line(capsys)
    assert "the Dask scheduler tcp://127.0.0.1:9 cannot be reached" in msg
    assert "--scheduler" in msg
    assert not out.exists()


def _start(argv: list[str]) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(HYPERNO + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


@pytest.mark.slow
def test_two_trains_into_one_out_at_once_one_is_refused(tmp_path) -> None:
    """Measured about 25 s on the shared 2-core VM (two torch imports at once)."""
    ds = tmp_path / "ds"
    assert main(["dataset", "--set", "theorem", "--n", "64", "--N", "10", "--out", str(ds),
                 "--workers", "1", "--no-progress"]) == 0
    argv = ["train", "--data", str(ds), "--out", str(tmp_path / "m.pt"), "--epochs", "30",
            "--no-progress"]
    runs = [_start(argv), _start(argv)]
    results = [(p.wait(timeout=300), p.stdout.read(), p.stderr.read()) for p in runs]
    codes = sorted(r[0] for r in results)
    assert codes == [0, 2], results
    refused = next(r for r in results if r[0] == 2)[2]
    assert "is being written by process" in refused or "exists; pass --resume" in refused
    from hyperno.learn import load_checkpoint

    assert load_checkpoint(tmp_path / "m.pt").options.epochs == 30


@pytest.mark.slow
def test_two_datasets_into_one_out_at_once_one_is_refused(tmp_path) -> None:
    out = tmp_path / "ds"
    argv = ["dataset", "--set", "paper", "--n", "2", "--N", "20", "--out", str(out),
            "--workers", "1", "--T", "2", "--no-progress"]
    runs = [_start(argv), _start(argv)]
    results = [(p.wait(timeout=300), p.stdout.read(), p.stderr.read()) for p in runs]
    assert sorted(r[0] for r in results) == [0, 2], results
    assert "is being written by process" in next(r for r in results if r[0] == 2)[2]
    from hyperno.learn import load_dataset

    assert len(load_dataset(out)) > 0


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_dataset_workers_exit_when_the_parent_is_killed(tmp_path) -> None:
    """SIGKILL of ``hyperno dataset --workers 2``: its two workers and multiprocessing's
    resource tracker are gone within seconds (before the fix they stayed alive for ever)."""
    p = _start(["dataset", "--set", "paper", "--n", "6", "--N", "20", "--out",
                str(tmp_path / "dk"), "--workers", "2", "--no-progress"])
    try:
        t0 = time.monotonic()
        kids: list[int] = []
        while len(kids) < 3 and time.monotonic() - t0 < 60:  # tracker + 2 workers
            time.sleep(0.1)
            kids = _children(p.pid)
        assert len(kids) >= 3, kids
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        t1 = time.monotonic()
        while any(_alive(k) for k in kids) and time.monotonic() - t1 < 10:
            time.sleep(0.1)
        alive = [k for k in kids if _alive(k)]
    finally:
        p.kill()
        p.wait()
    for k in alive:
        os.kill(k, signal.SIGKILL)
    assert not alive, f"still alive 10 s after the parent was killed: {alive}"
