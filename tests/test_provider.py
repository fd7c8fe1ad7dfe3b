"""The network in the loop: cached-trunk gains, the adaptive loop with a trained gain model, and
the out-of-distribution counter."""

import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno import (  # noqa: E402
    AdaptationOptions,
    AdaptiveBackstepping,
    KernelProvider,
    KernelSolver,
    SimulationBlowUp,
    paper_2x2_plant,
    simulate,
)
from hyperno._scenarios import PAPER_SIGMA  # noqa: E402
from hyperno.learn._deeponet import GainNetConfig, PaperNetConfig  # noqa: E402
from hyperno.learn._provider import (  # noqa: E402
    NetworkKernels,
    OutOfDistributionError,
    OutOfDistributionWarning,
)
from hyperno.learn._train import (  # noqa: E402
    CheckpointError,
    TrainOptions,
    gain_errors,
    sample_paper_family,
    train,
)

N = 20
X = np.arange(N + 1) / N


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def r_model(tmp_path_factory):
    """A small gain model of the paper plant's coefficients, r in [-0.5, 6.5]: what an adaptive
    loop that estimates r visits."""
    torch.set_num_threads(1)
    data = sample_paper_family(400, N, rng=np.random.default_rng(0), r_range=(-0.5, 6.5),
                               sigma=PAPER_SIGMA)
    path = tmp_path_factory.mktemp("nk") / "r.pt"
    t = train(config=GainNetConfig(N=N, width=32, depth=2, n_basis=8), data=data,
              options=TrainOptions(epochs=25, batch_size=32, lr=1e-2, lr_final=1e-4),
              out=path, progress=False)
    return t, path


@pytest.fixture(scope="module")
def family_model():
    """A gain model of the paper family (a few steps: the OOD ranges do not need accuracy)."""
    data = sample_paper_family(300, N, rng=np.random.default_rng(1))
    t = train(config=GainNetConfig(N=N, width=16, depth=1), data=data,
              options=TrainOptions(epochs=2), progress=False)
    return t


def test_provider_gains_are_the_model_gains(r_model) -> None:
    t, _ = r_model
    d = t.test_data
    for backend in ("torch", "numpy"):
        p = NetworkKernels(t.model, backend=backend, on_ood="count")
        assert isinstance(p, KernelProvider)
        bu, bm = p.gains_batch(d.c[:5], d.r[:5])
        for k in range(5):
            gu, gm = p.gains(d.c[k], d.r[k])
            scale = np.abs(np.concatenate([bu[k], bm[k]])).max()
            np.testing.assert_allclose(gu, bu[k], atol=2e-5 * scale)
            np.testing.assert_allclose(gm, bm[k], atol=2e-5 * scale)
        assert p.calls == 5 and p.ood_count == 0


def test_paper_model_provider_uses_the_last_row(family_model) -> None:
    d = sample_paper_family(40, N, rng=np.random.default_rng(4), full=True)
    cfg = PaperNetConfig(N=N, channels=(4, 8), fc=(32, 16), trunk_widths=(16, 16))
    t = train(config=cfg, data=d, options=TrainOptions(epochs=2, batch_size=16), progress=False)
    p = NetworkKernels(t.model, on_ood="count")
    c = torch.as_tensor(d.c[:1], dtype=torch.float32)
    r = torch.as_tensor(d.r[:1], dtype=torch.float32)
    with torch.no_grad():
        tri = t.model.eval()(c, r)[0].double().numpy()  # (2, triangle points)
    gu, gm = p.gains(d.c[0], d.r[0])
    scale = np.abs(tri).max()
    np.testing.assert_allclose(gu, tri[0, -(N + 1):], atol=1e-5 * scale)
    np.testing.assert_allclose(gm, tri[1, -(N + 1):], atol=1e-5 * scale)
    with pytest.raises(ValueError, match="backend = 'numpy' supports the 'gain' preset"):
        NetworkKernels(t.model, backend="numpy")


def test_adaptive_loop_with_the_network_tracks_the_exact_loop(r_model) -> None:
    """The adaptive loop (r estimated, c known) with the trained network stays bounded and ends
    within a factor 2 of the exact-kernel run's norm; with zero gains it blows up."""
    t, path = r_model
    err = gain_errors(t.model, t.test_data)
    assert np.median(err) < 0.2  # a small model: a few percent
    plant = paper_2x2_plant()
    opt = AdaptationOptions(c_bounds=(3.0,) * 4, r_bound=6.0, c_hat0=tuple(plant.sample(X)),
                            adapt=(False,) * 4 + (True,))
    kw = dict(T=4.0, dt=0.005, N=N, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x,
              record_every=20)
    exact = simulate(plant, AdaptiveBackstepping(options=opt), **kw)
    p = NetworkKernels.from_checkpoint(path, N=N, on_ood="raise")
    net = simulate(plant, AdaptiveBackstepping(provider=p, options=opt), **kw)
    assert p.calls == 801 and p.ood_count == 0
    ne, nn = exact.norm(), net.norm()
    assert nn.max() < 2.0 * ne.max()
    assert 0.5 < nn[-1] / ne[-1] < 2.0
    assert nn[-1] < 0.2 * nn.max()  # it converges, not only stays bounded
    assert abs(net.r_hat[-1] - 4.0) < 1e-2

    class Zero:
        def gains(self, c, r):
            return np.zeros(N + 1), np.zeros(N + 1)

    with pytest.raises(SimulationBlowUp):
        simulate(plant, AdaptiveBackstepping(provider=Zero(), options=opt), **kw, blowup=50.0)


def random_smooth_inputs(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Set-(b)-like inputs: random Chebyshev series of degree 6 scaled to sup |c_i| in (0, 3]."""
    t = 2 * X - 1
    V = np.polynomial.chebyshev.chebvander(t, 6)  # (N+1, 7)
    coef = rng.normal(size=(n, 4, 7)) / (1 + np.arange(7)) ** 1.5
    c = coef @ V.T
    c *= rng.uniform(0.1, 3.0, size=(n, 4, 1)) / np.abs(c).max(axis=2, keepdims=True)
    return c, rng.uniform(-5, 5, size=n)


def test_ood_counter_catches_set_b_inputs_and_passes_the_family(family_model) -> None:
    p = NetworkKernels(family_model.model, on_ood="count")
    held = sample_paper_family(200, N, rng=np.random.default_rng(9))
    for k in range(len(held)):
        p.gains(held.c[k], held.r[k])
    assert p.ood_count == 0 and p.calls == 200
    c, r = random_smooth_inputs(300, np.random.default_rng(2))
    for k in range(300):
        p.gains(c[k], r[k])
    assert p.calls == 500
    assert p.ood_count >= 0.99 * 300
    # and those are inputs where the network is useless: its gains are far off
    exact = KernelSolver(1.0, 1.0, N)
    rel = []
    for k in range(20):
        gu, gm = exact.gain(c[k], r[k])
        nu, nm = p.gains(c[k], r[k])
        rel.append(np.linalg.norm(np.r_[nu - gu, nm - gm]) / np.linalg.norm(np.r_[gu, gm]))
    assert np.median(rel) > 0.1


def test_ood_warns_once_or_raises(family_model, caplog) -> None:
    c, r = random_smooth_inputs(5, np.random.default_rng(3))
    p = NetworkKernels(family_model.model)
    with pytest.warns(OutOfDistributionWarning, match="outside the training statistics") as rec:
        for k in range(5):
            p.gains(c[k], r[k])
    assert len([w for w in rec if w.category is OutOfDistributionWarning]) == 1
    # once in all: not a log record besides the warning (Python prints both when logging is
    # not configured, the two lines of issue 17)
    assert not [m for m in caplog.messages if "outside the training statistics" in m]
    assert p.ood_count == 5
    strict = NetworkKernels(family_model.model, on_ood="raise")
    with pytest.raises(OutOfDistributionError, match="call 1"):
        strict.gains(c[0], r[0])
    # an r outside its range alone is out of distribution too
    d = sample_paper_family(1, N, rng=np.random.default_rng(5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        strict.gains(d.c[0], d.r[0])
    with pytest.raises(OutOfDistributionError):
        strict.gains(d.c[0], 9.0)


def test_bad_inputs(r_model, family_model) -> None:
    t, path = r_model
    p = NetworkKernels(t.model)
    with pytest.raises(ValueError, match=r"grid of N = 20 intervals and takes shape \(4, 21\)"):
        p.gains(np.zeros((4, 41)), 1.0)
    with pytest.raises(CheckpointError, match="N = 20; asked for N = 40"):
        NetworkKernels.from_checkpoint(path, N=40)
    with pytest.raises(ValueError, match="on_ood = 'ignore' is out of range; allowed: one of"):
        NetworkKernels(t.model, on_ood="ignore")
    with pytest.raises(ValueError, match="margin = -1"):
        NetworkKernels(t.model, margin=-1)
    with pytest.raises(TypeError, match="KernelOperator"):
        NetworkKernels(object())
    assert "ood_count=0" in repr(p) and "N=20" in repr(p)


def test_import_hyperno_and_learn_stay_free_of_torch() -> None:
    import subprocess
    import sys

    code = ("import sys, hyperno, hyperno.learn; assert 'torch' not in sys.modules, 'eager'; "
            "hyperno.learn.NetworkKernels; assert 'torch' in sys.modules, 'lazy'; "
            "assert hyperno.learn.load_checkpoint.__module__ == 'hyperno.learn._train'")
    subprocess.run([sys.executable, "-c", code], check=True)
    import hyperno.learn

    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        hyperno.learn.Nope  # noqa: B018
    assert "NetworkKernels" in dir(hyperno.learn)


def test_input_pca_folds_into_the_first_layer(family_model) -> None:
    """With ``input_modes`` the model projects its normalized inputs on principal directions;
    the provider folds that into its first layer and must give the same gains."""
    data = sample_paper_family(200, N, rng=np.random.default_rng(6))
    t = train(config=GainNetConfig(N=N, width=16, depth=2, input_modes=12), data=data,
              options=TrainOptions(epochs=3), progress=False)
    st = t.model.statistics()
    np.testing.assert_allclose(st["in_basis"] @ st["in_basis"].T, np.eye(12), atol=1e-5)
    d = t.test_data
    for backend in ("torch", "numpy"):
        p = NetworkKernels(t.model, backend=backend, on_ood="count")
        bu, bm = p.gains_batch(d.c[:3], d.r[:3])
        for k in range(3):
            gu, gm = p.gains(d.c[k], d.r[k])
            scale = np.abs(np.concatenate([bu[k], bm[k]])).max()
            np.testing.assert_allclose(np.r_[gu, gm], np.r_[bu[k], bm[k]], atol=1e-4 * scale)
