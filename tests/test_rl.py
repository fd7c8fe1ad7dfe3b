"""PPO on Hyperbolic2x2-v0 (a tiny configuration): checkpoints, resume, the training curve,
the evaluation against the adaptive controller, and the ``hyperno rl`` commands."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from hyperno.cli import main  # noqa: E402
from hyperno.envs import EnvOptionError  # noqa: E402
from hyperno.rl._ppo import (  # noqa: E402
    CURVE_FIELDS,
    PPOConfig,
    RLTrainingError,
    comparison_table,
    evaluate,
    read_curve,
    rollout_ppo,
    train_seed,
)

TINY = dict(T=0.5, n_steps=128, batch_size=32, checkpoint_every=128)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ppo")
    s = train_seed(out, 0, PPOConfig(timesteps=256, **TINY))
    assert s.timesteps == 256
    return out


@pytest.mark.usefixtures("one_torch_thread")
def test_training_writes_checkpoint_state_and_curve(trained: Path) -> None:
    d = trained / "seed0"
    assert (d / "model.zip").exists()
    state = json.loads((d / "state.json").read_text())
    assert state["timesteps"] == 256 and state["seconds"] > 0
    c = read_curve(trained, 0)
    # T = 0.5 s is 100 steps: 256 steps hold at least 2 whole episodes (fewer if one blew up)
    assert len(c["episode"]) >= 2
    assert np.all(c["length"] <= 100) and np.all(np.diff(c["timesteps"]) > 0)
    assert np.all(c["timesteps"] <= 256)


@pytest.mark.usefixtures("one_torch_thread")
def test_resume_continues_and_refuses_other_settings(trained: Path, tmp_path: Path) -> None:
    import shutil

    out = tmp_path / "run"
    shutil.copytree(trained, out)
    with pytest.raises(RLTrainingError, match="already holds a run; pass resume=True"):
        train_seed(out, 0, PPOConfig(timesteps=384, **TINY))
    with pytest.raises(RLTrainingError, match="other settings .*'gamma'"):
        train_seed(out, 0, PPOConfig(timesteps=384, gamma=0.9, **TINY), resume=True)
    before = read_curve(out, 0)
    s = train_seed(out, 0, PPOConfig(timesteps=384, **TINY), resume=True)
    assert s.timesteps == 384
    after = read_curve(out, 0)
    n = len(before["episode"])
    assert len(after["episode"]) > n
    np.testing.assert_array_equal(after["timesteps"][:n], before["timesteps"])
    assert np.all(np.diff(after["timesteps"]) > 0)
    assert np.all(np.diff(after["episode"]) == 1)  # numbering continues across sessions


def _curve_rows(out: Path) -> list[dict[str, str]]:
    with (out / "seed0" / "curve.csv").open() as f:
        return [{k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(f)]


@pytest.mark.usefixtures("one_torch_thread")
def test_resume_after_an_interruption_between_checkpoints_drops_the_stale_rows(
        tmp_path: Path) -> None:
    import shutil

    clean, stopped = tmp_path / "clean", tmp_path / "stopped"
    train_seed(clean, 0, PPOConfig(timesteps=128, **TINY))  # a checkpoint at 128 steps
    shutil.copytree(clean, stopped)
    saved = tmp_path / "ckpt128"
    shutil.copytree(stopped / "seed0", saved)
    # a run killed between checkpoints: its curve has rows past the last checkpoint (128)
    train_seed(stopped, 0, PPOConfig(timesteps=256, **TINY), resume=True)
    for name in ("model.zip", "state.json"):
        shutil.copy(saved / name, stopped / "seed0" / name)
    stale = _curve_rows(stopped)
    assert int(stale[-1]["timesteps"]) > 128
    # resuming it equals resuming the same checkpoint without the stale rows
    for out in (stopped, clean):
        assert train_seed(out, 0, PPOConfig(timesteps=384, **TINY), resume=True
                          ).timesteps == 384
    rows = _curve_rows(stopped)
    assert rows == _curve_rows(clean)
    assert [int(r["episode"]) for r in rows] == list(range(1, len(rows) + 1))
    assert np.all(np.diff([int(r["timesteps"]) for r in rows]) > 0)
    assert rows[:len([r for r in stale if int(r["timesteps"]) <= 128])] == [
        r for r in stale if int(r["timesteps"]) <= 128]
    # a curve that does not match its checkpoint is refused, naming the file
    (stopped / "seed0" / "curve.csv").write_text(",".join(CURVE_FIELDS) + "\n")
    with pytest.raises(RLTrainingError, match=r"curve.csv holds 0 episodes .* counts"):
        train_seed(stopped, 0, PPOConfig(timesteps=512, **TINY), resume=True)


@pytest.mark.usefixtures("one_torch_thread")
def test_evaluation_compares_ppo_adaptive_and_open_loop(trained: Path) -> None:
    runs = evaluate(trained, [0], omegas=(2.0, 10.0))
    assert [(r.controller, r.omega0) for r in runs] == [
        ("adaptive", 2.0), ("open-loop", 2.0), ("ppo", 2.0),
        ("adaptive", 10.0), ("open-loop", 10.0), ("ppo", 10.0)]
    for r in runs:
        assert r.result.t[-1] == pytest.approx(0.5)  # T = 0.5 s from the training state
        assert r.result.u.shape == (len(r.result.t), 21)
        assert r.result.norm()[0] == pytest.approx(np.sqrt(0.5 + 1 / 3), rel=2e-2)
    # the deterministic policy gives the same run twice
    again = rollout_ppo(trained / "seed0" / "model.zip", runs[2].options, 2.0, seed=0)
    np.testing.assert_array_equal(again.result.u, runs[2].result.u)
    table = comparison_table(runs)
    assert table.count("\n") == 7 and "| adaptive | 10 | 1 | 0 | - |" in table


@pytest.mark.usefixtures("one_torch_thread")
def test_rl_commands_train_and_evaluate(tmp_path: Path, capsys: pytest.CaptureFixture,
                                        recwarn: pytest.WarningsRecorder) -> None:
    out = tmp_path / "rl"
    assert main(["rl", "train", "--out", str(out), "--seeds", "0", "1", "--timesteps", "128",
                 "--n-steps", "128", "--batch-size", "32", "--T", "0.5"]) == 0
    figures = tmp_path / "not" / "yet"  # created by the command
    assert main(["rl", "evaluate", "--out", str(out), "--seeds", "0", "1", "--figures",
                 str(figures)]) == 0
    # no gymnasium or stable-baselines3 warning reaches the user
    assert [str(w.message) for w in recwarn] == []
    text = capsys.readouterr().out
    assert "| ppo | 10 | 2 |" in text and "seed 1: 128 steps" in text
    for name in ("comparison.md", "runs.csv", "comparison.png", "training_curve.png"):
        assert (figures / name).stat().st_size > 0
    with (figures / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * (2 + 2)
    # an existing run without --resume is an input error (exit 2), in one line
    assert main(["rl", "train", "--out", str(out), "--seeds", "0", "--timesteps", "128",
                 "--n-steps", "128", "--T", "0.5"]) == 2
    assert "already holds a run" in capsys.readouterr().err


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


@pytest.mark.usefixtures("one_torch_thread")
def test_corrupt_files_are_one_line_errors_naming_the_file(
        trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import shutil

    from hyperno._validation import HypernoError
    from hyperno.rl._ppo import load_model, read_state

    out = tmp_path / "run"
    shutil.copytree(trained, out)
    state, model = out / "seed0" / "state.json", out / "seed0" / "model.zip"
    good_state, good_model = state.read_bytes(), model.read_bytes()
    evaluate_cmd = ["rl", "evaluate", "--out", str(out), "--seeds", "0", "--figures",
                    str(tmp_path / "fig")]
    resume_cmd = ["rl", "train", "--out", str(out), "--seeds", "0", "--timesteps", "384",
                  "--n-steps", "128", "--batch-size", "32", "--T", "0.5",
                  "--checkpoint-every", "128", "--resume"]
    state.write_bytes(good_state[: len(good_state) // 2])  # a truncated state.json
    with pytest.raises(HypernoError, match=r"state.json is corrupt or truncated"):
        read_state(state)
    for cmd in (evaluate_cmd, resume_cmd):
        assert main(cmd) == 2
        line = _one_line(capsys.readouterr().err)
        assert str(state) in line and "corrupt or truncated" in line
    state.write_bytes(good_state)
    model.write_bytes(good_model[: len(good_model) // 2])  # a truncated checkpoint
    with pytest.raises(HypernoError, match=r"model.zip is corrupt or truncated"):
        load_model(model)
    for cmd in (evaluate_cmd, resume_cmd):
        assert main(cmd) == 2
        line = _one_line(capsys.readouterr().err)
        assert str(model) in line and "corrupt or truncated" in line
    assert not (tmp_path / "fig").exists()  # refused before any work
    model.unlink()  # a checkpoint missing beside its state
    assert main(evaluate_cmd) == 2
    assert "no checkpoint at" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize(("args", "fragment"), [
    (["--batch-size", "1000", "--n-steps", "64"], "--batch-size: batch_size = 1000 must divide "
                                                  "n_steps = 64"),
    (["--batch-size", "48", "--n-steps", "64"], "--batch-size: batch_size = 48 must divide"),
    (["--timesteps", "100"], "--timesteps: timesteps = 100 is below n_steps = 2048: PPO trains "
                             "whole rollouts, so it would train 2048 steps"),
])
def test_rl_train_refuses_settings_ppo_would_change(
        tmp_path: Path, capsys: pytest.CaptureFixture, recwarn: pytest.WarningsRecorder,
        args: list[str], fragment: str) -> None:
    cmd = ["rl", "train", "--out", str(tmp_path / "rl"), "--seeds", "0", "--T", "0.5"]
    assert main(cmd + (args if "--timesteps" in args else args + ["--timesteps", "64"])) == 2
    assert fragment in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "rl").exists()
    assert not [w for w in recwarn if "batch" in str(w.message)]  # no SB3 warning leaks
    with pytest.raises(EnvOptionError, match=fragment.split(": ", 1)[1]):
        PPOConfig(**{a.lstrip("-").replace("-", "_"): int(v)
                     for a, v in zip(args[::2], args[1::2], strict=True)})


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_rl_omega0_must_be_finite(tmp_path: Path, capsys: pytest.CaptureFixture,
                                  command: str) -> None:
    with pytest.raises(SystemExit) as info:
        main(["rl", command, "--out", str(tmp_path), "--omega0", "nan"])
    assert info.value.code == 2
    line = _one_line(capsys.readouterr().err)
    assert "--omega0" in line and "finite" in line and "'nan'" in line


@pytest.mark.usefixtures("one_torch_thread")
def test_resume_without_a_run_says_so_and_trains_from_scratch(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import logging

    with caplog.at_level(logging.INFO, logger="hyperno"):
        s = train_seed(tmp_path, 0, PPOConfig(timesteps=200, **TINY), resume=True)
    assert s.timesteps == 256  # two whole rollouts of 128, as the notice says
    text = caplog.text
    assert "nothing to resume" in text and "training from scratch" in text
    assert "256 steps in all, not 200" in text
    # the last rollout's checkpoint is the final one: written and reported once
    assert text.count("checkpoint at 256 steps") == 1 and text.count("checkpoint at 128") == 1


class _FakeClock:
    """``time`` for ``hyperno.rl._ppo`` whose CPU clock advances 0.25 s per reading (exact
    in binary) and whose wall clock is the real one: the CPU cap alone decides when to stop."""

    def __init__(self) -> None:
        import time

        self.cpu, self.perf_counter = 0.0, time.perf_counter

    def process_time(self) -> float:
        self.cpu += 0.25
        return self.cpu


@pytest.mark.usefixtures("one_torch_thread")
def test_cpu_time_cap_stops_at_the_cap_and_resumes_with_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hyperno.rl import _ppo

    cfg = PPOConfig(timesteps=10_000, **TINY)  # the step budget is far off: the cap stops it
    monkeypatch.setattr(_ppo, "time", _FakeClock())
    # one reading at the start, one per environment step: at step k the run has used
    # 0.25 k CPU-s, so a 10 s cap stops it at step 40; the checkpoint reads the clock once more
    s = train_seed(tmp_path, 0, cfg, max_cpu_seconds=10.0, max_seconds=3600.0)
    assert s.timesteps == 40 and s.cpu_seconds == 10.25
    state = json.loads((tmp_path / "seed0" / "state.json").read_text())
    assert state["cpu_seconds"] == 10.25 and state["timesteps"] == 40
    curve = read_curve(tmp_path, 0)["timesteps"]
    # resumed under the same cap: nothing left to train, nothing changes
    monkeypatch.setattr(_ppo, "time", _FakeClock())
    again = train_seed(tmp_path, 0, cfg, resume=True, max_cpu_seconds=10.0)
    assert (again.timesteps, again.cpu_seconds) == (40, 10.25)
    np.testing.assert_array_equal(read_curve(tmp_path, 0)["timesteps"], curve)
    # a larger cap continues from the saved CPU time (10.25 s), not from zero: 39 more steps
    monkeypatch.setattr(_ppo, "time", _FakeClock())
    more = train_seed(tmp_path, 0, cfg, resume=True, max_cpu_seconds=20.0)
    assert (more.timesteps, more.cpu_seconds) == (79, 20.25)
    assert more.seconds > s.seconds  # the wall clock still adds up over the sessions
    with pytest.raises(EnvOptionError, match="max_cpu_seconds"):
        train_seed(tmp_path / "bad", 0, cfg, max_cpu_seconds=0.0)


def test_a_state_without_cpu_time_counts_its_wall_seconds() -> None:
    from hyperno.rl._ppo import cpu_seconds_of

    assert cpu_seconds_of({"seconds": 12.5}) == 12.5  # written before CPU time was recorded
    assert cpu_seconds_of({"seconds": 12.5, "cpu_seconds": 7.0}) == 7.0


@pytest.mark.usefixtures("one_torch_thread")
def test_rl_train_max_cpu_minutes_caps_the_real_cpu_time(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import time

    out = tmp_path / "rl"
    c0 = time.process_time()
    assert main(["rl", "train", "--out", str(out), "--seeds", "0", "--timesteps", "1000000",
                 "--n-steps", "128", "--batch-size", "32", "--T", "0.5",
                 "--max-cpu-minutes", "0.02"]) == 0
    used = time.process_time() - c0
    state = json.loads((out / "seed0" / "state.json").read_text())
    # stopped by the 1.2 CPU-s cap (just past it), far short of the step budget; the training's
    # CPU time is part of the command's own
    assert 1.2 <= state["cpu_seconds"] < 1.2 + 0.5 and state["cpu_seconds"] <= used
    assert 0 < state["timesteps"] < 1_000_000
    assert "CPU-min" in capsys.readouterr().out


def test_reproduce_retrain_caps_ppo_by_cpu_time(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """``hyperno reproduce --retrain`` trains PPO for the comparison row's budget definition:
    30 min of training CPU time, no wall-clock cap, the step count out of reach."""
    from types import SimpleNamespace

    from hyperno import _reproduce
    from hyperno.rl import _ppo

    calls = []
    monkeypatch.setattr(_ppo, "train_seed", lambda *a, **kw: calls.append((a, kw)))
    monkeypatch.setattr(_ppo, "rollout_ppo", lambda *a, **kw: a[2])
    ctx = SimpleNamespace(options=_reproduce.Options(retrain=True), out=tmp_path)
    assert _reproduce._ppo_runs(ctx, T=1.0, N=20) == {2.0: 2.0, 10.0: 10.0}
    (out, seed, cfg), kw = calls[0]
    assert (seed, kw["max_cpu_seconds"], kw.get("max_seconds")) == (0, 1800.0, None)
    assert cfg.timesteps >= 10_000_000 and cfg.normalize and cfg.n_envs == 8
    ctx = SimpleNamespace(options=_reproduce.Options(retrain=False), out=tmp_path)
    assert _reproduce._ppo_runs(ctx, T=1.0, N=20) is None
