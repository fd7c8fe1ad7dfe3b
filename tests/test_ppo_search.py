"""PPO made fair (issue 18): VecNormalize statistics saved beside the policy and frozen at
evaluation, the resumable hyperparameter search, and the comparison command's smoke mode."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from hyperno.rl import _search  # noqa: E402
from hyperno.rl._ppo import (  # noqa: E402
    VECNORMALIZE,
    PPOConfig,
    RLTrainingError,
    load_model,
    load_policy,
    train_seed,
)

TINY = dict(T=0.5, n_steps=32, batch_size=32, checkpoint_every=64, n_envs=4, normalize=True)
REPO = Path(__file__).resolve().parents[1]


def _observations(n: int = 6) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.normal(scale=2.0, size=(n, 42)).astype(np.float32)


@pytest.fixture(scope="module")
def normalized(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ppo_vn")
    s = train_seed(out, 0, PPOConfig(timesteps=256, **TINY))
    assert s.timesteps == 256
    return out / "seed0"


@pytest.mark.usefixtures("one_torch_thread")
def test_vecnormalize_statistics_round_trip_and_stay_frozen(normalized: Path) -> None:
    vn_file = normalized / VECNORMALIZE
    assert vn_file.exists()
    with vn_file.open("rb") as f:
        saved = pickle.load(f)
    mean, var = saved.obs_rms.mean.copy(), saved.obs_rms.var.copy()
    assert saved.obs_rms.count > 256  # every training observation went into the statistics
    assert np.ptp(mean) > 0 and not np.allclose(var, 1.0)

    obs = _observations()
    first = load_policy(normalized / "model.zip")
    again = load_policy(normalized / "model.zip")
    a1 = np.array([first(o) for o in obs])
    a2 = np.array([again(o) for o in obs])
    np.testing.assert_array_equal(a1, a2)  # a reloaded policy gives the same actions
    # the independent route: the saved statistics by hand, then the bare network
    model = load_model(normalized / "model.zip")
    by_hand = np.clip((obs - mean) / np.sqrt(var + saved.epsilon), -10.0, 10.0)
    ref = np.array([model.predict(o.astype(np.float32), deterministic=True)[0] for o in by_hand])
    np.testing.assert_allclose(a1, ref, rtol=0, atol=1e-6)
    # the statistics matter (raw observations give other actions) ...
    raw = np.array([model.predict(o, deterministic=True)[0] for o in obs])
    assert not np.allclose(raw, a1)
    # ... and evaluation does not move them
    vn = first.vecnormalize
    assert not vn.training and not vn.norm_reward
    np.testing.assert_array_equal(vn.obs_rms.mean, mean)
    assert vn.obs_rms.count == saved.obs_rms.count


@pytest.mark.usefixtures("one_torch_thread")
def test_resume_continues_the_saved_statistics(normalized: Path, tmp_path: Path) -> None:
    import shutil

    out = tmp_path / "run"
    shutil.copytree(normalized.parent, out)
    with (out / "seed0" / VECNORMALIZE).open("rb") as f:
        before = pickle.load(f).obs_rms.count
    train_seed(out, 0, PPOConfig(timesteps=384, **TINY), resume=True)
    with (out / "seed0" / VECNORMALIZE).open("rb") as f:
        after = pickle.load(f).obs_rms.count
    # continued, not restarted from zero: 128 steps and the n_envs observations of the reset
    # that starts the resumed rollout
    assert after == pytest.approx(before + 128 + TINY["n_envs"])
    (out / "seed0" / VECNORMALIZE).unlink()
    with pytest.raises(RLTrainingError, match="no normalization statistics"):
        load_policy(out / "seed0" / "model.zip")  # not silently the raw observations
    with pytest.raises(RLTrainingError, match="no normalization statistics"):
        train_seed(out, 0, PPOConfig(timesteps=512, **TINY), resume=True)


def _tiny_configs() -> list[PPOConfig]:
    return [dataclasses.replace(c, T=0.5, n_steps=32, batch_size=32, timesteps=256,
                                checkpoint_every=64)
            for c in _search.sample_configs(1, seed=0)]


@pytest.mark.usefixtures("one_torch_thread")
def test_search_resumes_without_redoing_a_finished_config(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    configs = _tiny_configs()
    assert [c.normalize for c in configs] == [False, True]  # the untuned row, then sampled
    first = _search.run_search(tmp_path, configs, max_seconds=60.0)
    assert [r["config"] for r in first] == [0, 1]
    assert all(r["timesteps"] == 256 and len(r["episodes"]) == 3 for r in first)
    done0 = _search.result_path(tmp_path, 0).read_text()
    # a search killed during configuration 1 (its result file not yet written)
    _search.result_path(tmp_path, 1).unlink()
    trained = []
    real = _search.train_seed

    def counting(out, seed, config, **kw):  # noqa: ANN001, ANN202
        trained.append((seed, kw["resume"]))
        return real(out, seed, config, **kw)

    monkeypatch.setattr(_search, "train_seed", counting)
    again = _search.run_search(tmp_path, configs, max_seconds=60.0)
    assert trained == [(_search.SEARCH_SEED0 + 1, True)]  # only config 1, from its checkpoint
    assert _search.result_path(tmp_path, 0).read_text() == done0
    assert again[0] == first[0] and again[1]["score"] == pytest.approx(first[1]["score"])
    k, best = _search.best_config(again)
    assert best == configs[k].__class__.from_fields(again[k]["fields"])
    # another search in the same folder is refused
    other = [dataclasses.replace(c, learning_rate=1e-3) for c in configs]
    with pytest.raises(RLTrainingError, match="other configurations"):
        _search.run_search(tmp_path, other, max_seconds=60.0)
    assert "| 1 | True | 8 |" in _search.search_table(again)


def test_sampled_configs_are_reproducible_and_valid() -> None:
    a = _search.sample_configs(8, seed=0)
    b = _search.sample_configs(8, seed=0)
    assert a == b and len(a) == 9 and len({dataclasses.astuple(c) for c in a}) == 9
    lo, hi = _search.SPACE["learning_rate"]
    for c in a[1:]:
        assert c.normalize and c.n_envs == 8 and lo <= c.learning_rate <= hi
        assert c.rollout % c.batch_size == 0


def _load_benchmark(name: str):  # noqa: ANN202
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.usefixtures("one_torch_thread")
def test_comparison_smoke_runs(capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("torch")
    assert _load_benchmark("ppo_compare").main(["--smoke"]) == 0
    out = capsys.readouterr().out
    for label in ("adaptive, exact kernels", "adaptive, network paper-2x2-loop", "PPO (smoke)"):
        assert out.count(f"| {label} |") == 2  # omega0 = 2 and 10
    assert "0 of 101" in out  # the network's out-of-distribution count, 101 calls at T = 0.5
    # the caption gives the T of "final norm at T", with dt and N
    assert "paper-2x2, final norm at T = 0.5 s, dt = 0.005 s, N = 20:" in out
    # the budget column of a PPO row: steps, training CPU minutes and wall minutes
    import re

    assert len(re.findall(r"\| PPO \(smoke\) .*\| 256 steps, \d+\.\d CPU-min "
                          r"\(\d+\.\d min wall\) \|$", out, flags=re.M)) == 2


def test_comparison_budget_states_cpu_minutes_and_steps() -> None:
    note = _load_benchmark("ppo_compare").budget_note
    state = {"timesteps": 4096, "seconds": 150.0, "cpu_seconds": 90.0}
    assert note(state) == "4096 steps, 1.5 CPU-min (2.5 min wall)"
    del state["cpu_seconds"]  # a run trained before CPU time was recorded says so
    assert note(state) == "4096 steps, 2.5 min wall (CPU time not recorded)"


def test_comparison_rows_against_the_environment(tmp_path: Path) -> None:
    """The effort and norms of a row are the run's own: the exact adaptive row's final norm
    equals an independent :func:`hyperno.simulate` of the same loop."""
    from hyperno import AdaptiveBackstepping, simulate
    from hyperno._scenarios import paper_2x2_scenario
    from hyperno.rl._compare import compare, table

    rows = compare(model=None, ppo=[], omegas=(2.0,), T=0.25)
    assert [r.label for r in rows] == ["adaptive, exact kernels"]
    sc = paper_2x2_scenario()
    ref = simulate(sc.plant, AdaptiveBackstepping(options=sc.adaptation), T=0.25, dt=0.005,
                   N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    n = rows[0].numbers()
    assert n["final_norm"] == pytest.approx(ref.norm()[-1], rel=1e-12)
    assert n["effort"] == pytest.approx(np.sqrt(np.trapezoid(ref.U ** 2, ref.t)), rel=1e-12)
    assert n["effort"] > 0 and n["blowup_t"] is None
    text = table(rows)
    assert "| 2 | adaptive, exact kernels |" in text
    assert text.splitlines()[0] == "paper-2x2, final norm at T = 0.25 s, dt = 0.005 s, N = 20:"
    json.dumps(n)


@pytest.mark.usefixtures("one_torch_thread")
def test_rl_train_takes_a_search_config(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from hyperno.cli import main

    cfg = dataclasses.replace(_tiny_configs()[1], timesteps=256)
    good = tmp_path / "best.json"
    good.write_text(json.dumps({"config": 1, "fields": dataclasses.asdict(cfg)}))
    assert main(["rl", "train", "--out", str(tmp_path / "rl"), "--seeds", "0", "--config",
                 str(good), "--timesteps", "256"]) == 0
    d = tmp_path / "rl" / "seed0"
    assert (d / VECNORMALIZE).exists()
    saved = json.loads((d / "state.json").read_text())["config"]
    assert saved["normalize"] and saved["n_envs"] == 8 and saved["T"] == 0.5
    assert saved["learning_rate"] == cfg.learning_rate
    capsys.readouterr()
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["rl", "train", "--out", str(tmp_path / "rl2"), "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--config" in err[0] and "fields" in err[0]


@pytest.mark.parametrize("name", ["ppo_compare", "ppo_search"])
@pytest.mark.parametrize("missing", ["gymnasium", "stable_baselines3"])
def test_benchmark_without_the_rl_extra_says_so_in_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, name: str,
        missing: str) -> None:
    """Without gymnasium or stable-baselines3 (an import that fails): exit 2, one line on
    stderr naming the extra, nothing on stdout (no table header, no traceback)."""
    monkeypatch.setitem(sys.modules, missing, None)  # `import missing` raises ImportError
    assert _load_benchmark(name).main(["--smoke"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith(f"{name}: benchmarks/{name}.py needs")
    assert "pip install -e '.[rl]'" in err and missing in err and "Traceback" not in err


@pytest.mark.parametrize("command", [["train"], ["evaluate"]])
def test_hyperno_rl_without_the_extra_says_so_in_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, tmp_path: Path,
        command: list[str]) -> None:
    """``hyperno rl`` uses the same check (:func:`hyperno.rl.require_rl`): exit 2 (an input
    error, not the internal error's 3), one line, before --out is touched."""
    from hyperno.cli import main

    monkeypatch.setitem(sys.modules, "gymnasium", None)
    out = tmp_path / "rl"
    assert main(["rl", *command, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"hyperno rl {command[0]} needs the optional extra 'rl'" \
        in err and "pip install -e '.[rl]'" in err
    assert not out.exists()
