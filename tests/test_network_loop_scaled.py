"""The ``scaled`` preset without a coarse prior inside the compiled adaptive step (issue 21,
section 1, for the shipped loop model ``paper-2x2-loop``): its spec equals the torch module,
its CasADi expression equals the spec, and the compiled loop equals the numpy loop with the
same network in float64, without a Python evaluation of the network."""

import logging

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from _loops import record_difference, run_network_loop  # noqa: E402

from hyperno import AdaptationOptions  # noqa: E402
from hyperno.discretize.compiled._compiled_loop import network_spec  # noqa: E402
from hyperno.learn import pretrained  # noqa: E402
from hyperno.learn._export import (  # noqa: E402
    ExportError,
    network_gain_function,
    scaled_spec,
    torch_gains64,
)
from hyperno.learn._presets import build_model, fit_statistics, make_config  # noqa: E402
from hyperno.learn._provider import NetworkKernels  # noqa: E402
from hyperno.learn._scaled import ScaledGainNet, sample_theorem_set  # noqa: E402
from hyperno.symbolic import ScaledMLPSpec, mlp_gain_function  # noqa: E402

N = 20
X = np.arange(N + 1) / N
BOX = ((1.5, 1.5, 3.0, 1.5), 6.0)  # the paper-2x2 projection box (the shipped model's)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data():
    return sample_theorem_set(60, N, rng=np.random.default_rng(2), c_bounds=BOX[0],
                              r_bound=BOX[1])


def _tiny(data, linear_prior: bool) -> ScaledGainNet:
    """A tiny untrained scaled model with random (nonzero) heads: the arithmetic, not the fit,
    is under test."""
    torch.manual_seed(4)
    cfg = make_config("scaled", N=N, width=12, depth=2, coarse_N=None,
                      linear_prior=linear_prior)
    model = build_model(cfg, fit_statistics(cfg, data)).eval()
    with torch.no_grad():
        for layer in (model.head, model.head_ell):
            layer.weight.normal_(0.0, 0.3)
            layer.bias.normal_(0.0, 0.3)
        model.bias.normal_(0.0, 0.3)
    return model


@pytest.fixture(scope="module")
def tiny(data):
    return _tiny(data, True)


@pytest.fixture(scope="module")
def shipped():
    return pretrained("paper-2x2-loop").model


def _inputs(rng: np.random.Generator, B: int = 7) -> tuple[np.ndarray, np.ndarray]:
    c = rng.uniform(-1.5, 1.5, size=(B, 4, N + 1))
    r = rng.uniform(-6.0, 6.0, size=B)
    c[0], r[0] = 0.0, 0.0  # zero estimates (t = 0 of an adaptive run)
    c[1], r[1] = 1e-5 * c[1], 1e-5 * r[1]  # small estimates: the linear prior dominates
    return c, r


@pytest.mark.parametrize("which", ["tiny", "tiny-no-linear-prior", "shipped"])
def test_scaled_spec_equals_the_module(which, data, tiny, shipped) -> None:
    """The float64 spec equals the module's forward in float64 (a copy of the module, its own
    code path: growth features, q clip, heads unfolded) on random inputs, zero estimates
    included; with the linear prior the zero estimates give gains of the floor's size only
    (exp(log 1e-30 + ell)), as the module does."""
    model = {"tiny": tiny, "shipped": shipped}.get(which) or _tiny(data, False)
    spec = scaled_spec(model)
    assert isinstance(spec, ScaledMLPSpec) and (spec.J is not None) == model.config.linear_prior
    c, r = _inputs(np.random.default_rng(5))
    ref = torch_gains64(model, c, r).reshape(len(r), -1)
    got = spec.evaluate(np.concatenate([c.reshape(len(r), -1), r[:, None]], axis=1))
    scale = np.abs(ref).max(axis=1)
    assert scale[2:].min() > 1e-3  # real gains, not zeros
    assert (np.abs(got - ref).max(axis=1) <= 1e-12 * scale).all()
    if model.config.linear_prior:
        assert np.abs(got[0]).max() < 1e-20
    one = spec.evaluate(np.concatenate([c[3].ravel(), [r[3]]]))  # one input, (n_in,)
    np.testing.assert_allclose(one, got[3], rtol=1e-13, atol=0)  # (BLAS order of sums)


@pytest.mark.parametrize("weights", ["constant", "input"])
def test_scaled_expression_equals_the_spec(weights, tiny) -> None:
    """The CasADi Function (weights as constants or read from the input) equals the spec's
    numpy evaluation, and the C export of the model is that Function."""
    spec = scaled_spec(tiny)
    f = mlp_gain_function(spec, N + 1, weights=weights)
    extra = [spec.weight_vector()] if weights == "input" else []
    c, r = _inputs(np.random.default_rng(6), 4)
    for b in range(len(r)):
        g = spec.evaluate(np.concatenate([c[b].ravel(), [r[b]]]))
        out = np.concatenate([np.asarray(v).ravel() for v in f(*c[b], r[b], *extra)])
        assert np.abs(out - g).max() <= 1e-13 * max(np.abs(g).max(), 1e-300)
    exported = network_gain_function(tiny)
    out = np.concatenate([np.asarray(v).ravel() for v in exported(*c[2], r[2])])
    np.testing.assert_allclose(out, spec.evaluate(np.concatenate([c[2].ravel(), [r[2]]])),
                               rtol=1e-13, atol=0)


def test_coarse_prior_has_no_network_spec(caplog) -> None:
    """A coarse-prior model needs a kernel solve per call: no spec (the compiled loop calls it
    from Python), said in the log and, for the export, in the error."""
    model = ScaledGainNet(make_config("scaled", N=N, width=8, depth=1, coarse_N=5)).eval()
    prov = NetworkKernels(model)
    with caplog.at_level(logging.INFO, logger="hyperno.learn._provider"):
        assert prov.gain_network() is None and network_spec(prov, N) is None
    assert "coarse prior" in caplog.text
    with pytest.raises(ExportError, match="coarse prior"):
        scaled_spec(model)
    with pytest.raises(ValueError, match="float64"):
        NetworkKernels(model, backend="float64")


def _run(model, backend: str, provider_backend: str = "torch", T: float = 2.0, **kw):
    opt = AdaptationOptions(c_bounds=BOX[0], r_bound=BOX[1])  # zero initial estimates
    return run_network_loop(model, backend, provider_backend, options=opt, T=T, N=N, box=BOX,
                            **kw)


def _no_python(monkeypatch) -> None:
    for name in ("_evaluate", "_evaluate_scaled"):
        monkeypatch.setattr(NetworkKernels, name, lambda *a: pytest.fail("called Python"))


def _check_equal(model, monkeypatch, T: float, calls: int) -> None:
    ref, p_ref = _run(model, "numpy", "float64", T=T, on_ood="count")
    _no_python(monkeypatch)
    got, p_got = _run(model, "compiled", T=T, on_ood="count")
    monkeypatch.undo()
    assert record_difference(ref, got) < 1e-10
    assert np.abs(got.Ku1).max() > 1.0  # a real feedback, not zeros
    assert np.abs(got.r_hat).max() > 0.5  # the estimates moved: the network saw new inputs
    assert p_got.calls == p_ref.calls == calls
    assert p_got.ood_count == p_ref.ood_count
    f32, _ = _run(model, "numpy", "numpy", T=T, on_ood="count")  # the trained float32 path
    assert 1e-12 < record_difference(f32, got) < 1e-2 * np.abs(got.Ku1).max()


def test_tiny_scaled_compiled_loop_equals_the_numpy_loop(tiny, monkeypatch) -> None:
    """A tiny linear-prior model in the compiled step: the numpy loop's samples to 1e-10,
    the same call and out-of-distribution counts, no Python evaluation of the network."""
    _check_equal(tiny, monkeypatch, 1.0, 101)  # t = 0 and every second step of 200


@pytest.mark.slow
def test_shipped_loop_model_compiled_loop_equals_the_numpy_loop(shipped, monkeypatch) -> None:
    """The shipped paper-2x2-loop in the compiled step (a fresh build of its step: ~20 s):
    the numpy loop with the same network in float64 to 1e-10, T = 3 s."""
    _check_equal(shipped, monkeypatch, 3.0, 301)


def test_fallback_calls_out_of_c(tiny) -> None:
    """on_ood='fallback' offers no network (some calls are the exact gains), so the compiled
    loop calls the provider from Python, as for the gain preset."""
    prov = NetworkKernels(tiny, on_ood="fallback", box=BOX)
    assert prov.gain_network() is None and network_spec(prov, N) is None
    assert network_spec(NetworkKernels(tiny), N) is not None
    assert network_spec(NetworkKernels(tiny), N + 1) is None
