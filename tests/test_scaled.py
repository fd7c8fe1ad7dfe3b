"""The ``scaled`` preset (set (b): gains over orders of magnitude): it builds, trains with a
falling loss, round-trips through a checkpoint, runs in the loop, and its predicted scale follows
the input's."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno import KernelSolver  # noqa: E402
from hyperno.cli import main  # noqa: E402
from hyperno.learn._deeponet import (  # noqa: E402
    ModelConfigError,
    config_to_dict,
    relative_l2,
)
from hyperno.learn._presets import build_model, config_from_dict, make_config  # noqa: E402
from hyperno.learn._provider import NetworkKernels  # noqa: E402
from hyperno.learn._scaled import (  # noqa: E402
    CoarsePrior,
    ScaledGainNet,
    ScaledNetConfig,
    sample_theorem_set,
)
from hyperno.learn._train import (  # noqa: E402
    Trainer,
    TrainOptions,
    load_checkpoint,
)

N = 20
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data():
    """Set-(b) draws, |c_i| <= 3, |r| <= 5: gains over several orders of magnitude."""
    d = sample_theorem_set(300, N, rng=np.random.default_rng(0))
    norms = np.hypot(np.linalg.norm(d.Ku1, axis=1), np.linalg.norm(d.Km1, axis=1))
    assert norms.max() / norms.min() > 1e3  # the regime this preset is for
    return d


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    torch.set_num_threads(1)
    cfg = ScaledNetConfig(N=N, width=64, depth=2, coarse_N=10)
    t = Trainer(config=cfg, data=data, progress=False,
                options=TrainOptions(epochs=20, batch_size=32, lr=3e-3, lr_final=1e-4,
                                     test_fraction=0.2))
    path = tmp_path_factory.mktemp("scaled") / "scaled.pt"
    t.fit(checkpoint=path)
    return t, path


def test_config_validates_and_round_trips() -> None:
    cfg = make_config("scaled", N=N, coarse_N=5, width=32)
    assert isinstance(cfg, ScaledNetConfig) and cfg.n_basis == N + 1
    assert config_from_dict(config_to_dict(cfg)) == cfg
    for bad, field in ((dict(coarse_N=N + 1), "coarse_N"), (dict(coarse_N=1), "coarse_N"),
                       (dict(n_basis=N + 2), "n_basis"), (dict(lam=0.0), "lam"),
                       (dict(activation="cube"), "activation"), (dict(width=0), "width")):
        with pytest.raises(ModelConfigError, match=field):
            make_config("scaled", N=N, **bad)


def test_statistics_refuse_another_speed(data) -> None:
    from dataclasses import replace

    with pytest.raises(ModelConfigError, match="mu"):
        Trainer(config=ScaledNetConfig(N=N, coarse_N=5, mu=2.0), data=data, progress=False)
    # without a prior the speeds do not enter
    Trainer(config=replace(ScaledNetConfig(N=N, coarse_N=None, width=8, depth=1), mu=2.0),
            data=data, progress=False)


def test_coarse_prior_is_the_exact_coarse_solve(data) -> None:
    """The prior equals the compiled solver's gains on the coarse grid, interpolated."""
    prior = CoarsePrior(N=N, coarse_N=5, lam=1.0, mu=1.0)
    ell0, u0 = prior(data.c[:3], data.r[:3])
    s, xc, x = KernelSolver(1.0, 1.0, 5), np.arange(6) / 5, np.arange(N + 1) / N
    for b in range(3):
        cc = np.stack([np.interp(xc, x, data.c[b, k]) for k in range(4)])
        y0 = np.stack([np.interp(x, xc, g) for g in s.gain(cc, data.r[b])])
        assert ell0[b] == pytest.approx(np.log(np.linalg.norm(y0)), abs=1e-12)
        np.testing.assert_allclose(u0[b], y0 / np.linalg.norm(y0), atol=1e-12)


def test_coarse_prior_runs_the_c_march_and_equals_the_numpy_scheme(data, monkeypatch) -> None:
    """The prior's coarse solves are the C march (no KernelSolver.gain call), equal to the
    plain-numpy scheme's gains on the coarse grid (an independent implementation) to round-off;
    non-finite coarse gains go through KernelSolver.gain, which raises."""
    from hyperno.discretize.kernels._solver import KernelOverflowError

    prior = CoarsePrior(N=N, coarse_N=10, lam=1.0, mu=1.0)
    prior(data.c[:1], data.r[:1])  # builds the solver
    calls = []
    monkeypatch.setattr(type(prior._solver), "gain",
                        lambda self, *a, **k: calls.append(a) or (_ for _ in ()).throw(
                            AssertionError("the CasADi gains were called")))
    ell0, u0 = prior(data.c[:20], data.r[:20])
    assert not calls
    monkeypatch.undo()
    ref = CoarsePrior(N=N, coarse_N=10, lam=1.0, mu=1.0)
    ref._solver = KernelSolver(1.0, 1.0, 10, backend="numpy")
    monkeypatch.setattr("hyperno.discretize.kernels._march.march_c", lambda *a, **k: None)
    ell1, u1 = ref(data.c[:20], data.r[:20])
    np.testing.assert_allclose(ell0, ell1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u0, u1, rtol=0, atol=1e-12)
    assert np.ptp(ell0) > 2.0  # gains over orders of magnitude: not a trivial comparison
    monkeypatch.undo()
    with pytest.raises(KernelOverflowError):
        prior(1e200 * np.ones((1, 4, N + 1)), np.array([5.0]))


def test_training_loss_falls(trained, data) -> None:
    """With the prior the training loss falls; without it (the network must learn the
    magnitudes from the mean log-norm up) the held-out error falls too."""
    t, _ = trained
    assert t.history["train"][-1] < 0.85 * t.history["train"][0], t.history["train"]
    t = Trainer(config=ScaledNetConfig(N=N, width=64, depth=2, coarse_N=None), data=data,
                progress=False, options=TrainOptions(epochs=15, batch_size=32, lr=3e-3,
                                                     lr_final=1e-4))
    h = t.fit()
    assert h["train"][-1] < 0.75 * h["train"][0], h["train"]
    assert h["test"][-1] < 0.8 * h["test"][0], h["test"]


def test_loss_is_the_relative_error_to_first_order(trained, data) -> None:
    """The log-relative training error equals the relative L2 error for small errors and is
    symmetric in the log-magnitude where the relative error saturates at 1."""
    t, _ = trained
    m = t.model.eval()
    c = torch.as_tensor(data.c[:64], dtype=torch.float64)
    r = torch.as_tensor(data.r[:64], dtype=torch.float64)
    m64 = build_model(t.config)
    m64.load_state_dict(m.state_dict())
    m64 = m64.double().eval()
    pred = m64(c, r).detach()
    for eps in (1e-3, -1e-3):  # y = pred * exp(-eps): a pure magnitude error of eps
        y = pred * np.exp(-eps)
        e = m64.training_errors(c, r, y, 1e-12).detach()
        np.testing.assert_allclose(e.numpy(), abs(eps), rtol=1e-6)
        np.testing.assert_allclose(relative_l2(pred, y).numpy(), np.expm1(abs(eps)) if eps > 0
                                   else -np.expm1(eps), rtol=1e-6)
    y = pred * np.exp(5.0)  # under-predicted by e^5: relative error ~1, log error 5
    assert relative_l2(pred, y).max() < 1.0
    np.testing.assert_allclose(m64.training_errors(c, r, y, 1e-12).detach().numpy(), 5.0,
                               rtol=1e-9)


def test_checkpoint_round_trip(trained, data) -> None:
    t, path = trained
    ck = load_checkpoint(path, N=N)
    assert isinstance(ck.model, ScaledGainNet) and ck.config == t.config
    c = torch.as_tensor(data.c[:20], dtype=torch.float32)
    r = torch.as_tensor(data.r[:20], dtype=torch.float32)
    t.model.eval()
    with torch.no_grad():
        assert torch.equal(ck.model(c, r), t.model(c, r))


def test_output_scale_follows_the_input(trained) -> None:
    """Mechanism: the prediction is exp(log-norm) times a unit shape, and on fresh draws the
    predicted log-norm tracks the exact one, including its change when r is doubled (at
    |r| <= 2.5, so 2 r stays in the training range)."""
    t, _ = trained
    m = t.model.eval()
    d = sample_theorem_set(60, N, rng=np.random.default_rng(7), r_bound=2.5)
    c = torch.as_tensor(d.c, dtype=torch.float32)
    s = KernelSolver(1.0, 1.0, N)
    out = {}
    for k, scale in ((0, 1.0), (1, 2.0)):
        r = torch.as_tensor(scale * d.r, dtype=torch.float32)
        with torch.no_grad():
            ell = m.log_norm(c, r).double().numpy()
            g = m(c, r).double().numpy()
        np.testing.assert_allclose(np.linalg.norm(g.reshape(len(g), -1), axis=1),
                                   np.exp(ell), rtol=1e-5)
        exact = np.log([np.linalg.norm(np.stack(s.gain(d.c[b], scale * d.r[b])))
                        for b in range(len(d.r))])
        out[k] = ell, exact
    d_pred = out[1][0] - out[0][0]
    d_exact = out[1][1] - out[0][1]
    assert np.ptp(out[0][1]) > 3.0  # the draws span more than a factor e^3
    assert np.median(np.abs(out[0][0] - out[0][1])) < 0.05
    assert np.corrcoef(d_pred, d_exact)[0, 1] > 0.95
    assert np.median(np.abs(d_pred - d_exact)) < 0.05


def test_in_the_loop_and_out_of_distribution(trained, data) -> None:
    t, path = trained
    p = NetworkKernels.from_checkpoint(path, N=N, on_ood="count")
    c, r = data.c[0], float(data.r[0])
    ku, km = p.gains(c, r)
    with torch.no_grad():
        g = t.model.eval()(torch.as_tensor(c[None], dtype=torch.float32),
                           torch.tensor([r], dtype=torch.float32))[0].double().numpy()
    np.testing.assert_allclose(np.concatenate([ku, km]), g.ravel(), rtol=1e-6)
    assert p.ood_count == 0
    p.gains(c, 50.0)
    assert p.ood_count == 1 and p.calls == 2


def test_train_cli_preset_scaled(tmp_path, capsys) -> None:
    ds, ckpt = tmp_path / "ds", tmp_path / "s.pt"
    assert main(["dataset", "--set", "theorem", "--n", "40", "--N", str(N), "--out", str(ds),
                 "--workers", "1", "--r-bound", "5"]) == 0
    assert main(["train", "--data", str(ds), "--preset", "scaled", "--out", str(ckpt),
                 "--epochs", "3", "--no-progress"]) == 0
    assert "trained 'scaled'" in capsys.readouterr().out
    assert isinstance(load_checkpoint(ckpt, N=N).model, ScaledGainNet)


def test_train_cli_preset_scaled_takes_the_datasets_speeds(tmp_path, capsys) -> None:
    """issue 17: on a dataset of other speeds the CLI said 'Pass lam=... to the config', which
    no option of the CLI can do; the CLI now builds the prior at the dataset's speeds."""
    ds, ckpt = tmp_path / "ds", tmp_path / "s.pt"
    assert main(["dataset", "--set", "theorem", "--n", "24", "--N", "10", "--out", str(ds),
                 "--workers", "1", "--lam", "2", "--no-progress"]) == 0
    assert main(["train", "--data", str(ds), "--preset", "scaled", "--out", str(ckpt),
                 "--epochs", "1", "--no-progress"]) == 0
    assert "trained 'scaled'" in capsys.readouterr().out
    cfg = load_checkpoint(ckpt, N=10).config
    assert (cfg.lam, cfg.mu) == (2.0, 1.0) and cfg.coarse_N is not None


def test_trainer_minimizes_the_models_training_errors(data, monkeypatch) -> None:
    """The Trainer's loss is the model's ``training_errors`` (the log-relative error here), not
    the plain relative error, which stalls for gains over orders of magnitude."""
    seen = []
    original = ScaledGainNet.training_errors

    def spy(self, c, r, y, floor):
        e = original(self, c, r, y, floor)
        seen.append(float(e.detach().mean()))
        return e

    monkeypatch.setattr(ScaledGainNet, "training_errors", spy)
    t = Trainer(config=ScaledNetConfig(N=N, width=8, depth=1, coarse_N=None), data=data,
                progress=False, options=TrainOptions(epochs=1, batch_size=len(data)))
    t.fit()
    assert len(seen) == 1 and t.history["train"] == pytest.approx(seen)


def test_adaptive_loop_runs_with_the_scaled_model(trained) -> None:
    """The checkpoint as the loop's kernel provider: a short adaptive run of the paper plant
    calls it every step and stays finite and bounded (its gains are set-(b) gains)."""
    from hyperno import SCENARIOS, AdaptiveBackstepping, paper_2x2_plant, simulate

    _, path = trained
    p = NetworkKernels.from_checkpoint(path, N=N, on_ood="count")
    opts = SCENARIOS["paper-2x2"]().adaptation
    res = simulate(paper_2x2_plant(), AdaptiveBackstepping(provider=p, options=opts), T=0.5,
                   dt=0.005, N=N, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    assert p.calls == 101
    norm = res.norm()
    assert np.all(np.isfinite(norm)) and norm.max() < 10 * norm[0]
