"""The gain network inside the compiled adaptive step (issue 21, section 1): the same run as the
numpy loop with the same network, without a single Python evaluation of the network."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from _loops import record_difference, run_network_loop  # noqa: E402

from hyperno import AdaptationOptions, paper_2x2_plant  # noqa: E402
from hyperno._scenarios import PAPER_SIGMA  # noqa: E402
from hyperno.discretize.compiled._compiled_loop import (  # noqa: E402
    CHUNKS,
    loop_functions,
    network_spec,
)
from hyperno.learn._deeponet import GainNetConfig  # noqa: E402
from hyperno.learn._export import network_gain_function  # noqa: E402
from hyperno.learn._provider import NetworkKernels, OutOfDistributionError  # noqa: E402
from hyperno.learn._train import TrainOptions, sample_paper_family, train  # noqa: E402

N = 20
X = np.arange(N + 1) / N

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def gain_model():
    """A small gain model of the paper plant, r in [-0.5, 6.5] (as in test_provider.py)."""
    torch.set_num_threads(1)
    data = sample_paper_family(300, N, rng=np.random.default_rng(0), r_range=(-0.5, 6.5),
                               sigma=PAPER_SIGMA)
    return train(config=GainNetConfig(N=N, width=32, depth=2, n_basis=8), data=data,
                 options=TrainOptions(epochs=15, batch_size=32, lr=1e-2, lr_final=1e-4),
                 progress=False).model


def _run(model, backend: str, provider_backend: str = "torch", T: float = 2.0, **kw):
    plant = paper_2x2_plant()
    opt = AdaptationOptions(c_bounds=(3.0,) * 4, r_bound=6.0, c_hat0=tuple(plant.sample(X)),
                            adapt=(False,) * 4 + (True,))
    return run_network_loop(model, backend, provider_backend, options=opt, T=T, N=N, **kw)


def test_network_compiled_loop_equals_the_numpy_loop(gain_model, monkeypatch) -> None:
    """The compiled loop with the network in its step equals the numpy loop with the same
    network in float64 to round-off (1e-10), counts the same calls, and evaluates the network
    in Python not once; against the float32 provider the gains differ by float32 rounding."""
    ref, p_ref = _run(gain_model, "numpy", "float64")
    monkeypatch.setattr(NetworkKernels, "_evaluate", lambda *a: pytest.fail("called Python"))
    got, p_got = _run(gain_model, "compiled")
    monkeypatch.undo()
    assert record_difference(ref, got) < 1e-10
    assert np.abs(got.Ku1).max() > 1.0  # a real feedback, not zeros
    assert p_got.calls == p_ref.calls == 201  # t = 0 and every second step of 400
    assert p_got.ood_count == p_ref.ood_count
    f32, _ = _run(gain_model, "numpy", "torch")
    assert 1e-9 < record_difference(f32, got) < 1e-2 * np.abs(got.Ku1).max()


def test_network_spec_is_the_exported_function(gain_model) -> None:
    """The spec the loop builds from is the C export's network (same values as its Function)
    and is offered only for the provider's own grid."""
    prov = NetworkKernels(gain_model)
    spec = network_spec(prov, N)
    assert spec is not None and network_spec(prov, N + 1) is None
    assert network_spec(object(), N) is None
    # exact gains for out-of-distribution inputs: not the network alone, so no spec (call-out)
    assert network_spec(NetworkKernels(gain_model, on_ood="fallback"), N) is None
    rng = np.random.default_rng(3)
    c = paper_2x2_plant().sample(X) + 0.1 * rng.normal(size=(4, N + 1))
    f = network_gain_function(gain_model)
    Ku, Km = (np.asarray(v).ravel() for v in f(*c, 3.5))
    g = spec.evaluate(np.concatenate([c.ravel(), [3.5]]))
    assert np.abs(g - np.concatenate([Ku, Km])).max() < 1e-12 * max(1.0, np.abs(g).max())


def test_network_compiled_loop_counts_and_raises_out_of_distribution(gain_model) -> None:
    """With no margin the run leaves the training ranges: the compiled loop counts the same
    out-of-distribution calls as the numpy loop, and on_ood='raise' stops both."""
    ref, p_ref = _run(gain_model, "numpy", "float64", margin=0.0, on_ood="count")
    got, p_got = _run(gain_model, "compiled", margin=0.0, on_ood="count")
    assert p_got.ood_count == p_ref.ood_count > 0
    for backend in ("numpy", "compiled"):
        with pytest.raises(OutOfDistributionError):
            _run(gain_model, backend, "float64", margin=0.0, on_ood="raise")


@pytest.mark.slow
def test_network_weights_as_input_equal_weights_as_constants(gain_model) -> None:
    """The step with the weights read from the parameter vector equals the step with them as
    constants (one library per architecture against one per network)."""
    from hyperno.discretize import PassiveIdentifier, adaptive_parameters
    from hyperno.discretize.plants._transport import get_scheme

    spec = NetworkKernels(gain_model).gain_network()
    plant = paper_2x2_plant()
    ident = PassiveIdentifier(1.0, 1.0, X, get_scheme("upwind2"), AdaptationOptions())
    P = adaptive_parameters(plant.sample(X), plant.r, ident)
    K = CHUNKS[-2]
    outs = []
    for weights, PP in (("constant", P), ("input", np.concatenate([P, spec.weight_vector()]))):
        chunk = loop_functions(1.0, 1.0, N, kind="adaptive-network", network=spec,
                               weights=weights)[K]
        X0 = np.zeros(chunk.X.size)
        X0[:N + 1], X0[4 * (N + 1):8 * (N + 1)] = np.sin(2 * np.pi * X), plant.sample(X).ravel()
        S = np.vstack([np.ones(K), np.full(K, 0.005)])
        outs.append(chunk(X0, S, PP, np.array([0.005])))
    assert np.abs(outs[0][1] - outs[1][1]).max() < 1e-12 * np.abs(outs[0][1]).max()
