"""The DeepONet presets: configs, shapes, normalization, the readout structure."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno.learn._deeponet import (  # noqa: E402
    GainNetConfig,
    ModelConfigError,
    PaperNetConfig,
    config_to_dict,
    kernel_targets,
    relative_l2,
    triangle_index,
)
from hyperno.learn._presets import (  # noqa: E402
    build_model,
    config_from_dict,
    fit_statistics,
    make_config,
)
from hyperno.learn._train import sample_paper_family  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data():
    return sample_paper_family(60, 20, rng=np.random.default_rng(3), full=True)


@pytest.mark.parametrize("kwargs,fragment", [
    ({"preset": "gain", "N": 1}, "N = 1 is out of range"),
    ({"preset": "gain", "N": 20, "width": 0}, "width = 0"),
    ({"preset": "gain", "N": 20, "activation": "sine"},
     "activation = 'sine' is out of range; allowed: one of 'relu'"),
    ({"preset": "gain", "N": 20, "trunk": "fourier"},
     "trunk = 'fourier' is out of range; allowed: one of 'pod', 'mlp'"),
    ({"preset": "gain", "N": 20, "n_basis": 22}, "n_basis = 22 is out of range"),
    ({"preset": "paper", "N": 10}, "N = 10 is out of range"),
    ({"preset": "paper", "N": 20, "trunk_widths": (64, 128)}, "must equal fc[1] = 256"),
    ({"preset": "cnn", "N": 20}, "preset = 'cnn' is out of range; allowed: one of 'gain', 'paper'"),
])
def test_bad_configs_name_the_field(kwargs: dict, fragment: str) -> None:
    with pytest.raises(ModelConfigError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        make_config(kwargs.pop("preset"), **kwargs)


@pytest.mark.parametrize("config", [GainNetConfig(N=20), GainNetConfig(N=20, trunk="mlp"),
                                    PaperNetConfig(N=20, channels=(4, 8))])
def test_config_json_round_trip(config) -> None:
    import json

    d = json.loads(json.dumps(config_to_dict(config)))
    assert config_from_dict(d) == config
    with pytest.raises(ModelConfigError, match="unknown fields"):
        config_from_dict({**d, "depthh": 3})


def test_paper_gains_are_the_last_row_of_the_triangle(data) -> None:
    cfg = PaperNetConfig(N=20, channels=(4, 8), fc=(32, 16), trunk_widths=(16, 16))
    model = build_model(cfg, fit_statistics(cfg, data))
    c = torch.as_tensor(data.c[:5], dtype=torch.float32)
    r = torch.as_tensor(data.r[:5], dtype=torch.float32)
    with torch.no_grad():
        tri = model(c, r)
        g = model.gains(c, r)
    assert tri.shape == (5, 2, 21 * 22 // 2) and g.shape == (5, 2, 21)
    torch.testing.assert_close(tri[:, :, -21:], g, rtol=1e-6, atol=1e-6)
    i, j = triangle_index(20)
    assert np.all(i[-21:] == 20) and np.array_equal(j[-21:], np.arange(21))
    # the targets' last row is the dataset's gains
    y = kernel_targets(cfg, data)
    np.testing.assert_array_equal(y[:, 0, -21:], data.Ku1)
    np.testing.assert_array_equal(y[:, 1, -21:], data.Km1)


def test_paper_branch_sees_the_coefficients_not_only_r(data) -> None:
    cfg = PaperNetConfig(N=20, channels=(4, 8), fc=(32, 16), trunk_widths=(16, 16))
    model = build_model(cfg, fit_statistics(cfg, data))
    c = torch.as_tensor(data.c[:2], dtype=torch.float32)
    r = torch.full((2,), float(data.r[0]))
    with torch.no_grad():
        out = model(c, r)
    assert not torch.allclose(out[0], out[1])


def test_paper_preset_needs_full_kernels() -> None:
    gains_only = sample_paper_family(4, 20, rng=np.random.default_rng(0))
    with pytest.raises(ModelConfigError, match="only the gains"):
        fit_statistics(PaperNetConfig(N=20), gains_only)


def test_statistics_normalize_and_travel_in_the_state_dict(data) -> None:
    cfg = GainNetConfig(N=20, width=16, depth=1)
    st = fit_statistics(cfg, data)
    model = build_model(cfg, st)
    cn, rn = model.normalize_inputs(torch.as_tensor(data.c, dtype=torch.float32),
                                    torch.as_tensor(data.r, dtype=torch.float32))
    assert abs(float(rn.mean())) < 1e-5 and abs(float(rn.std(unbiased=False)) - 1) < 1e-5
    assert float(cn.mean(0).abs().max()) < 1e-4
    # c1(1) = c2(1) = 1 for the whole family: no spread there, so the spread is floored
    assert np.ptp(data.c[:, 0, -1]) < 1e-12
    assert st["c_std"][0, -1] >= 0.05 * np.sqrt(np.mean(data.c[:, 0].std(0) ** 2)) * (1 - 1e-12)
    assert float(cn.abs().max()) < 1e3
    sd = model.state_dict()
    for name in ("c_mean", "c_std", "c_min", "c_max", "r_stats", "y_mean", "y_std", "basis"):
        assert name in sd
    fresh = build_model(cfg)
    fresh.load_state_dict(sd)
    np.testing.assert_array_equal(fresh.statistics()["y_mean"], model.statistics()["y_mean"])


def test_pod_trunk_spans_the_training_gains(data) -> None:
    """With all N + 1 modes the readout represents every training target (least squares); with
    3 modes the basis is the leading singular subspace: its residual is the SVD tail."""
    y = kernel_targets(GainNetConfig(N=20), data)
    for p in (21, 3):
        cfg = GainNetConfig(N=20, n_basis=p)
        st = fit_statistics(cfg, data)
        B = st["basis"]
        for k in range(2):
            np.testing.assert_allclose(B[k] @ B[k].T, np.eye(p), atol=1e-10)
            z = (y[:, k] - st["y_mean"][k]) / st["y_std"][k]
            s = np.linalg.svd(z, compute_uv=False)
            rel = np.linalg.norm(z - z @ B[k].T @ B[k]) / np.linalg.norm(z)
            np.testing.assert_allclose(rel, np.sqrt(np.sum(s[p:] ** 2) / np.sum(s ** 2)),
                                       atol=1e-9)
        if p == 21:
            model = build_model(cfg, st)
            W, w0 = (t.detach().double().numpy() for t in model.readout())
            for k in range(2):
                coef, *_ = np.linalg.lstsq(W[k].T, (y[:, k] - w0[k]).T, rcond=None)
                err = np.linalg.norm(coef.T @ W[k] + w0[k] - y[:, k]) / np.linalg.norm(y[:, k])
                assert err < 1e-5  # float32 basis


def test_relative_l2_matches_numpy() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(6, 2, 5)), rng.normal(size=(6, 2, 5))
    want = np.linalg.norm((a - b).reshape(6, -1), axis=1) / np.linalg.norm(b.reshape(6, -1),
                                                                             axis=1)
    got = relative_l2(torch.as_tensor(a), torch.as_tensor(b)).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_models_are_float32_and_differentiable(data) -> None:
    for cfg in (GainNetConfig(N=20, width=8, depth=1),
                GainNetConfig(N=20, width=8, depth=1, trunk="mlp"),
                PaperNetConfig(N=20, channels=(2, 2), fc=(8, 4), trunk_widths=(4,))):
        model = build_model(cfg, fit_statistics(cfg, data))
        out = model(torch.as_tensor(data.c[:3], dtype=torch.float32),
                    torch.as_tensor(data.r[:3], dtype=torch.float32))
        out.square().sum().backward()
        grads = [p.grad for p in model.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads)
        assert any(float(g.abs().max()) > 0 for g in grads)
