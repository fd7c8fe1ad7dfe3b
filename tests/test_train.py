"""Training: determinism, exact resume, checkpoints rebuilt from the file alone, clear errors."""

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno.learn._deeponet import GainNetConfig, PaperNetConfig  # noqa: E402
from hyperno.learn._train import (  # noqa: E402
    CheckpointError,
    Trainer,
    TrainingError,
    TrainOptions,
    gain_errors,
    load_checkpoint,
    sample_paper_family,
    train,
)

CFG = GainNetConfig(N=20, width=32, depth=2, n_basis=8)
OPTS = TrainOptions(epochs=6, batch_size=32, lr=3e-3, seed=5)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data():
    d = sample_paper_family(240, 20, rng=np.random.default_rng(11))
    # groups of 4 samples, standing in for trajectories
    return dataclasses.replace(d, group=np.arange(len(d)) // 4)


def weights(model) -> dict:
    return {k: v.clone() for k, v in model.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_split_is_by_group(data) -> None:
    t = Trainer(config=CFG, data=data, options=OPTS, progress=False)
    assert not set(t.train_data.group) & set(t.test_data.group)
    assert len(t.train_data) + len(t.test_data) == len(data)
    assert len(t.test_data) % 4 == 0 and len(t.test_data) > 0


def test_same_seed_same_weights_other_seed_other_weights(data) -> None:
    a = train(config=CFG, data=data, options=OPTS, progress=False)
    b = train(config=CFG, data=data, options=OPTS, progress=False)
    c = train(config=CFG, data=data, options=dataclasses.replace(OPTS, seed=6), progress=False)
    assert same(weights(a.model), weights(b.model))
    assert a.history == {**b.history, "seconds": a.history["seconds"]}
    assert not same(weights(a.model), weights(c.model))


def test_resume_continues_exactly(data, tmp_path) -> None:
    full = Trainer(config=CFG, data=data, options=OPTS, progress=False)
    full.fit()
    k = full.total_steps // 2 + 1  # mid-epoch
    part = Trainer(config=CFG, data=data, options=OPTS, progress=False)
    part.fit(k, checkpoint=tmp_path / "half.pt")
    assert part.step == k < full.total_steps
    resumed = Trainer.resume(tmp_path / "half.pt", data=data, progress=False)
    assert resumed.step == k
    resumed.fit()
    assert resumed.step == full.total_steps
    assert same(weights(resumed.model), weights(full.model))
    for key in ("epoch", "train", "test"):
        assert resumed.history[key] == full.history[key]
    # a fresh trainer without the optimizer state would not match: the check has teeth
    cold = Trainer(config=CFG, data=data, options=OPTS, progress=False)
    cold.model.load_state_dict(part.model.state_dict())
    cold.step = k
    cold.fit()
    assert not same(weights(cold.model), weights(full.model))


def test_training_lowers_the_error_below_the_mean_predictor(data, tmp_path) -> None:
    t = train(config=CFG, data=data, options=dataclasses.replace(OPTS, epochs=40),
              progress=False, plot=tmp_path / "loss.png")
    h = t.history
    assert h["test"][-1] < 0.2 * h["test"][0]
    err = gain_errors(t.model, t.test_data)
    y = np.concatenate([t.train_data.Ku1, t.train_data.Km1], axis=1).mean(0)
    yt = np.concatenate([t.test_data.Ku1, t.test_data.Km1], axis=1)
    mean_err = np.linalg.norm(yt - y, axis=1) / np.linalg.norm(yt, axis=1)
    assert np.median(err) < 0.1 * np.median(mean_err)
    png = (tmp_path / "loss.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_checkpoint_has_the_mode_of_any_file_the_user_writes(ckpt, tmp_path) -> None:
    """The atomic write (a temporary file renamed over the target) must not leave the
    checkpoint owner-only (mkstemp's 0600) when other outputs get the umask's mode."""
    import stat

    from hyperno.learn._train import _read, save_checkpoint

    out = save_checkpoint(_read(ckpt), tmp_path / "copy.pt")
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert stat.S_IMODE(out.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)


def test_checkpoint_rebuilds_the_model_from_the_file_alone(data, tmp_path) -> None:
    path = tmp_path / "m.pt"
    t = train(config=CFG, data=data, options=dataclasses.replace(OPTS, epochs=2),
              out=path, progress=False)
    ck = load_checkpoint(path, N=20, lam=1.0, mu=1.0)
    assert ck.config == CFG and ck.options.epochs == 2 and ck.step == t.total_steps
    assert ck.dataset_hash == t.data_hash and ck.dataset_hash.startswith("memory:")
    from hyperno import __version__

    assert ck.package_version == __version__
    c = torch.as_tensor(data.c[:7], dtype=torch.float32)
    r = torch.as_tensor(data.r[:7], dtype=torch.float32)
    t.model.eval()
    with torch.no_grad():
        assert torch.equal(ck.model.gains(c, r), t.model.gains(c, r))
    raw = torch.load(path, weights_only=True)
    assert json.loads(raw["config"])["preset"] == "gain"
    assert "c_std" in raw["model"] and "y_mean" in raw["model"]
    assert not list(tmp_path.glob("*.tmp"))


def test_a_dataset_with_a_content_hash_keeps_it(data, tmp_path) -> None:
    d = dataclasses.replace(data, meta={**data.meta, "content_hash": "sha256:abc"})
    train(config=CFG, data=d, options=dataclasses.replace(OPTS, epochs=1), out=tmp_path / "m.pt",
          progress=False)
    assert load_checkpoint(tmp_path / "m.pt").dataset_hash == "sha256:abc"
    with pytest.raises(TrainingError, match="sha256:abc"):
        Trainer.resume(tmp_path / "m.pt", data=data, progress=False)


def test_paper_preset_trains_and_round_trips(tmp_path) -> None:
    d = sample_paper_family(40, 20, rng=np.random.default_rng(2), full=True)
    cfg = PaperNetConfig(N=20, channels=(4, 8), fc=(32, 16), trunk_widths=(16, 16))
    t = train(config=cfg, data=d, options=TrainOptions(epochs=15, batch_size=16, lr=3e-3),
              out=tmp_path / "p.pt", progress=False)
    assert t.history["test"][-1] < 0.5 * t.history["test"][0]
    ck = load_checkpoint(tmp_path / "p.pt")
    assert ck.config == cfg
    c = torch.as_tensor(d.c[:3], dtype=torch.float32)
    r = torch.as_tensor(d.r[:3], dtype=torch.float32)
    with torch.no_grad():
        assert torch.equal(ck.model(c, r), t.model.eval()(c, r))


@pytest.fixture(scope="module")
def ckpt(data, tmp_path_factory):
    path = tmp_path_factory.mktemp("ck") / "m.pt"
    train(config=CFG, data=data, options=dataclasses.replace(OPTS, epochs=1), out=path,
          progress=False)
    return path


def test_missing_checkpoint(tmp_path) -> None:
    with pytest.raises(CheckpointError, match=r"nope\.pt does not exist"):
        load_checkpoint(tmp_path / "nope.pt")


def test_truncated_checkpoint(ckpt, tmp_path) -> None:
    raw = ckpt.read_bytes()
    bad = tmp_path / "cut.pt"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match=r"cut\.pt cannot be read.*truncated"):
        load_checkpoint(bad)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(junk)


def test_checkpoint_of_another_grid(ckpt) -> None:
    with pytest.raises(CheckpointError, match="grid with N = 20; asked for N = 40"):
        load_checkpoint(ckpt, N=40)
    with pytest.raises(CheckpointError, match="lam = 1.0; asked for lam = 2.0"):
        load_checkpoint(ckpt, lam=2.0)


def test_checkpoint_of_another_version(ckpt, tmp_path) -> None:
    raw = torch.load(ckpt, weights_only=True)
    old = tmp_path / "old.pt"
    torch.save({**raw, "package_version": "0.0.1"}, old)
    with pytest.raises(CheckpointError, match=r"written by hyperno 0\.0\.1"):
        load_checkpoint(old)
    assert load_checkpoint(old, check_version=False).package_version == "0.0.1"
    fmt = tmp_path / "fmt.pt"
    torch.save({**raw, "format_version": 99}, fmt)
    with pytest.raises(CheckpointError, match="format version 99"):
        load_checkpoint(fmt)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(CheckpointError, match="not a hyperno-deeponet checkpoint"):
        load_checkpoint(other)


def test_failed_save_leaves_the_old_checkpoint(ckpt, tmp_path, monkeypatch) -> None:
    import shutil

    from hyperno.learn import _train

    path = tmp_path / "keep.pt"
    shutil.copy(ckpt, path)
    before = path.read_bytes()

    def broken(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(_train.torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        _train.save_checkpoint({"x": 1}, path)
    assert path.read_bytes() == before
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("kwargs,fragment", [
    ({"epochs": 0}, "epochs = 0"), ({"lr": -1.0}, "lr = -1.0"),
    ({"test_fraction": 1.0}, "test_fraction = 1.0"),
    ({"batch_size": 2.5}, "batch_size must be an integer >= 1; got 2.5"),
    ({"loss": "mse"}, "loss = 'mse' is out of range; allowed: one of"),
    ({"norm_floor": 1.0}, "norm_floor = 1.0"),
    ({"schedule": "step"}, "schedule = 'step' is out of range; allowed: one of"),
])
def test_bad_options(kwargs: dict, fragment: str) -> None:
    with pytest.raises(TrainingError, match=fragment):
        TrainOptions(**kwargs)


def test_bad_device_and_grid(data) -> None:
    with pytest.raises(TrainingError, match="device = 'tpu' is out of range; allowed: one of"):
        Trainer(config=CFG, data=data, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(TrainingError, match="no CUDA GPU"):
            Trainer(config=CFG, data=data, device="cuda")
    with pytest.raises(TrainingError, match="N = 20 but the model config has N = 30"):
        Trainer(config=GainNetConfig(N=30), data=data)


def _train_parser():
    import argparse

    from hyperno.cli._train import add_subcommand

    p = argparse.ArgumentParser(prog="hyperno")
    add_subcommand(p.add_subparsers(dest="command", required=True))
    return p


def test_train_cli_trains_resumes_and_reports_bad_input(data, tmp_path, monkeypatch,
                                                        capsys) -> None:
    import hyperno.learn

    seen = []

    def fake_load(path):
        seen.append(path)
        return data

    monkeypatch.setattr(hyperno.learn, "load_dataset", fake_load, raising=False)
    (tmp_path / "ds").mkdir()
    ck = tmp_path / "m.pt"
    argv = ["train", "--data", str(tmp_path / "ds"), "--preset", "gain", "--out", str(ck),
            "--epochs", "2", "--seed", "3", "--no-progress"]
    args = _train_parser().parse_args(argv)
    assert args.func(args) == 0
    assert seen == [tmp_path / "ds"]
    first = load_checkpoint(ck)
    assert first.options.epochs == 2 and first.options.seed == 3
    assert (tmp_path / "m.loss.png").stat().st_size > 1000
    assert "wrote" in capsys.readouterr().out
    args = _train_parser().parse_args(argv[:7] + ["--epochs", "4", "--resume", "--no-progress"])
    assert args.func(args) == 0
    again = load_checkpoint(ck)
    assert again.step == 2 * first.step and again.options.epochs == 4
    assert f"resuming {ck} at step {first.step} of {again.step}" in capsys.readouterr().out
    # resuming a finished checkpoint says so and keeps it; a shorter schedule is refused
    args = _train_parser().parse_args(argv[:7] + ["--resume", "--no-progress"])
    png = tmp_path / "m.loss.png"
    before = [(f.read_bytes(), f.stat().st_mtime_ns) for f in (ck, png)]
    assert args.func(args) == 0 and load_checkpoint(ck).step == again.step
    # neither the checkpoint nor its figure is rewritten, and no "wrote" is claimed
    assert [(f.read_bytes(), f.stat().st_mtime_ns) for f in (ck, png)] == before
    said = capsys.readouterr().out
    assert "has finished its 4 epochs; nothing to train" in said and "wrote" not in said
    # bad input: one line naming the problem from the CLI's entry point, exit status 2
    from hyperno.cli import main

    def one_line(argv: list[str]) -> str:
        assert main(argv) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("hyperno: error: "), lines
        return lines[0]

    assert "none does not exist" in one_line(["train", "--data", str(tmp_path / "none"),
                                              "--out", str(ck), "--no-progress"])
    (tmp_path / "file.npz").write_text("x")
    assert "file.npz is a file; give the dataset directory" in one_line(
        ["train", "--data", str(tmp_path / "file.npz"), "--out", str(ck), "--no-progress"])
    # an existing checkpoint is never overwritten silently, nor resumed as another preset
    assert "--out" in (msg := one_line(argv)) and "exists; pass --resume" in msg
    assert "--preset paper differs from the checkpoint" in one_line(
        argv[:4] + ["paper"] + argv[5:7] + ["--resume"])
    # every option that differs from the checkpoint is refused, all named in one line
    msg = one_line(argv[:7] + ["--resume", "--lr", "0.5", "--batch-size", "16", "--seed", "3"])
    assert "--batch-size 16, --lr 0.5 differ from the checkpoint" in msg
    assert "(--batch-size 256, --lr 0.001)" in msg and "--overwrite" in msg
    assert "--width 7 differs from the checkpoint" in one_line(
        argv[:7] + ["--resume", "--width", "7"])
    # the checkpoint's own values are accepted
    args = _train_parser().parse_args(argv[:7] + ["--resume", "--lr", "0.001", "--seed", "3",
                                                  "--no-progress"])
    assert args.func(args) == 0
    capsys.readouterr()
    assert "has already trained 4 epochs" in one_line(argv[:7] + ["--epochs", "3",
                                                                  "--resume"])
    assert "exclude each other" in one_line(argv + ["--resume", "--overwrite"])
    assert load_checkpoint(ck).step == again.step  # none of these touched it
    args = _train_parser().parse_args(argv + ["--overwrite"])
    assert args.func(args) == 0 and load_checkpoint(ck).step == first.step
    capsys.readouterr()
    assert "missing.pt does not exist" in one_line(
        ["train", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "missing.pt"),
         "--resume", "--no-progress"])
    with pytest.raises(SystemExit):
        _train_parser().parse_args(["train", "--data", "d", "--out", "o", "--epochs", "0"])
    capsys.readouterr()  # argparse's own usage message of the bare parser above
    monkeypatch.delattr(hyperno.learn, "load_dataset")
    assert "no dataset reader" in one_line(argv + ["--overwrite"])


@pytest.mark.parametrize("schedule", ["cosine", "exponential"])
def test_learning_rate_schedules(data, schedule: str) -> None:
    t = Trainer(config=CFG, data=data, options=dataclasses.replace(
        OPTS, lr=1e-2, lr_final=1e-5, schedule=schedule, batch_size=64, epochs=5),
        progress=False)
    assert t.total_steps == 15  # 192 training samples, 3 steps per epoch
    lrs = np.array([t.lr_at(k) for k in range(t.total_steps)])
    assert lrs[0] == pytest.approx(1e-2) and lrs[-1] == pytest.approx(1e-5)
    assert np.all(np.diff(lrs) < 0)
    want = np.sqrt(1e-2 * 1e-5) if schedule == "exponential" else 0.5 * (1e-2 + 1e-5)
    assert lrs[7] == pytest.approx(want)  # half way


def test_normalization_statistics_come_from_the_training_split_only(data) -> None:
    # the planted bug of issue 17: statistics fitted on the whole dataset (train + test)
    t = Trainer(config=CFG, data=data, options=OPTS, progress=False)
    st = t.model.statistics()
    c_train = np.asarray(t.train_data.c, dtype=np.float64)
    r_train = np.asarray(t.train_data.r, dtype=np.float64)
    c_all = np.asarray(data.c, dtype=np.float64)
    # the whole dataset's mean differs from the training split's, so the check can fail
    assert np.max(np.abs(c_all.mean(axis=0) - c_train.mean(axis=0))) > 1e-3
    np.testing.assert_allclose(st["c_mean"], c_train.mean(axis=0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(st["r_stats"][0], r_train.mean(), rtol=1e-6)
    # the out-of-distribution box is the training split's: a held-out sample can lie outside
    np.testing.assert_allclose(st["c_min"], c_train.min(axis=0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(st["c_max"], c_train.max(axis=0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(st["r_stats"][2:], [r_train.min(), r_train.max()], rtol=1e-6)
    c_test = np.asarray(t.test_data.c, dtype=np.float64)
    assert np.any(c_test > c_train.max(axis=0) + 1e-9) or np.any(
        c_test < c_train.min(axis=0) - 1e-9)


def test_an_interrupted_train_says_what_was_saved(data, tmp_path, monkeypatch, capsys) -> None:
    """Ctrl-C during 'hyperno train': exit 130, and stderr says which step the checkpoint holds
    (the last finished epoch) and that --resume continues from there."""
    import hyperno.learn
    from hyperno.cli import main
    from hyperno.learn._train import Trainer

    monkeypatch.setattr(hyperno.learn, "load_dataset", lambda path: data, raising=False)
    (tmp_path / "ds").mkdir()
    ck = tmp_path / "m.pt"
    end_epoch, ends = Trainer._end_epoch, []

    def interrupt_in_the_second_epoch_end(self):  # Ctrl-C inside the loop, as a user's would
        ends.append(self.step)
        if len(ends) == 2:
            raise KeyboardInterrupt
        end_epoch(self)

    monkeypatch.setattr(Trainer, "_end_epoch", interrupt_in_the_second_epoch_end)
    argv = ["train", "--data", str(tmp_path / "ds"), "--preset", "gain", "--out", str(ck),
            "--epochs", "3", "--no-progress"]
    assert main(argv) == 130
    err = capsys.readouterr().err
    spe = load_checkpoint(ck).step  # the checkpoint holds the first epoch, not the second
    assert ends == [spe, 2 * spe]
    assert f"interrupted at step {2 * spe} of {3 * spe}; {ck} holds step {spe} (epoch 1)" in err
    assert "--resume" in err and "hyperno: interrupted" in err
