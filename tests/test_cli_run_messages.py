"""What a new user hit in the fourth trial of 2026-12-22: the run's time checks of ``simulate``
come before any compile, the existing-output error agrees in number, and an interrupted
``hyperno dataset`` says how far it got and that rerunning resumes."""

from __future__ import annotations

from pathlib import Path

import pytest

from hyperno.cli import main
from hyperno.cli._outputs import refuse_existing


def test_refused_outputs_agree_in_number(tmp_path: Path) -> None:
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    a.write_text("x")
    with pytest.raises(FileExistsError, match=r"a\.png exists; pass --overwrite to replace it,"):
        refuse_existing([a, b], what="--plot", overwrite=False)
    b.write_text("x")
    with pytest.raises(FileExistsError,
                       match=r"a\.png \(and 1 more\) exist; pass --overwrite to replace them,"):
        refuse_existing([a, b], what="--plot", overwrite=False)


def test_simulate_checks_T_and_dt_before_any_compile(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture) -> None:
    """T not a whole number of steps dt: exit 2 with the driver's message, and no compile (nor
    its notice) before it."""
    import hyperno.cli._simulate as sim

    announced: list[int] = []
    monkeypatch.setattr(sim, "_announce_compile", lambda N: announced.append(N))
    assert main(["simulate", "--T", "1", "--dt", "0.3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "T = 1.0 is not a whole number of steps dt = 0.3" in err[0], err
    assert announced == [] and "compiling" not in err[0]


def test_an_interrupted_dataset_says_how_far_it_got_and_resumes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    """Ctrl-C after two of four shards: exit 130, stderr counts the shards written and says to
    rerun; the rerun writes only the other two and says so; the content hash equals that of
    an uninterrupted run."""
    import hyperno.learn._dataset as ds

    argv = ["dataset", "--set", "family", "--n", "8", "--N", "8", "--shard-size", "2",
            "--workers", "1", "--no-progress", "--out"]
    write, calls = ds.write_shard, []

    def interrupt_after_two(directory, spec, index, arrays):  # noqa: ANN001, ANN202
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(index)
        return write(directory, spec, index, arrays)

    monkeypatch.setattr(ds, "write_shard", interrupt_after_two)
    out = tmp_path / "d"
    assert main([*argv, str(out)]) == 130
    err = capsys.readouterr().err
    assert f"interrupted: 2 of 4 shards are written in {out}; run the same command to resume" \
        in err, err
    with pytest.raises(ds.DatasetError, match=r"interrupted \(2 of 4 shards missing\)"):
        ds.load_dataset(out)
    monkeypatch.setattr(ds, "write_shard", write)
    assert main([*argv, str(out)]) == 0
    resumed = capsys.readouterr().out
    assert "for the 2 shards this run wrote; 2 were there" in resumed, resumed
    assert main([*argv, str(tmp_path / "fresh")]) == 0
    fresh = capsys.readouterr().out
    assert "were there" not in fresh
    hashes = [line for text in (resumed, fresh) for line in text.splitlines()
              if line.startswith("content hash")]
    assert len(hashes) == 2 and hashes[0] == hashes[1]
