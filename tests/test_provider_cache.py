"""NetworkKernels' cached inference state (issue 18, section 3: the call cost): the cached batch-1
path gives the module's gains to float32 round-off (the shipped loop model on estimates of an
exact adaptive run from the held-out initial-state band, zero estimates, the gain preset), its
outputs are new arrays, and the cache follows the model: an optimizer step, load_state_dict,
set_statistics and a switch to training mode are seen by the next call."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno import SCENARIOS, AdaptiveBackstepping, paper_2x2_plant, simulate  # noqa: E402
from hyperno.learn import pretrained  # noqa: E402
from hyperno.learn._export import torch_gains64  # noqa: E402
from hyperno.learn._presets import build_model, fit_statistics, make_config  # noqa: E402
from hyperno.learn._provider import NetworkKernels  # noqa: E402
from hyperno.learn._scaled import sample_theorem_set  # noqa: E402
from hyperno.learn._train import sample_paper_family  # noqa: E402

N = 20
X = np.arange(N + 1) / N
EPS32 = float(np.finfo(np.float32).eps)
ADAPT = SCENARIOS["paper-2x2"]().adaptation
BOX = (ADAPT.c_bounds, ADAPT.r_bound)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def loop_estimates():
    """Estimates of an exact adaptive run of paper-2x2 from u0 = sin(6 pi x): an initial state of
    the band [5, 7] the shipped loop model's training held out (T = 2 s, about 1 s to run)."""
    res = simulate(paper_2x2_plant(), AdaptiveBackstepping(options=ADAPT), T=2.0, dt=0.005,
                   N=N, u0=np.sin(6 * np.pi * X), m0=X, record_every=10)
    return res.c_hat, res.r_hat


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Joint relative difference of two gain vectors, ||a - b|| / ||b||."""
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_shipped_loop_model_cached_path_is_the_module_to_float32_round_off(loop_estimates):
    """The torch path against two independent references: the module's forward in float64
    (a float64 copy, its own unfolded code) and the numpy backend (the same float32 weights,
    numpy's products): within 64 float32 epsilons of the joint norm, on every estimate; the
    zero estimates of t = 0 give the floor-size gains of the module (|K| < 1e-20)."""
    c, r = loop_estimates
    net = pretrained("paper-2x2-loop", on_ood="count", box=BOX)
    assert net._scaled is not None and net._scaled["linear"] is not None  # the cached path
    ref64 = torch_gains64(net.model, c, r).reshape(len(r), -1)
    net_np = pretrained("paper-2x2-loop", on_ood="count", box=BOX, backend="numpy")
    assert np.abs(c[0]).max() == 0 and r[0] == 0  # t = 0: zero estimates
    zero = np.concatenate(net.gains(c[0], float(r[0])))
    assert np.abs(zero).max() < 1e-20 and np.abs(ref64[0]).max() < 1e-20
    worst = 0.0
    for k in range(1, len(r)):
        got = np.concatenate(net.gains(c[k], float(r[k])))
        worst = max(worst, _rel(got, ref64[k]))
        assert _rel(got, np.concatenate(net_np.gains(c[k], float(r[k])))) <= 64 * EPS32
    assert 0 < worst <= 64 * EPS32  # float32 arithmetic, at float32 round-off
    assert net.ood_count == 0 and net.calls == len(r)
    assert np.abs(ref64[1:]).max() > 1.0  # real gains


def test_gain_preset_cached_path_is_the_module_to_float32_round_off():
    data = sample_paper_family(24, N, rng=np.random.default_rng(0))
    cfg = make_config("gain", N=N, width=32, depth=3)
    torch.manual_seed(1)
    model = build_model(cfg, fit_statistics(cfg, data)).eval()
    net = NetworkKernels(model, on_ood="count")
    ref64 = torch_gains64(model, data.c, data.r).reshape(len(data), -1)
    with torch.no_grad():
        ref32 = model.gains(torch.as_tensor(data.c, dtype=torch.float32),
                            torch.as_tensor(data.r, dtype=torch.float32)).numpy()
    for k in range(len(data)):
        got = np.concatenate(net.gains(data.c[k], float(data.r[k])))
        assert got.dtype == np.float64 and got.shape == (2 * (N + 1),)
        assert _rel(got, ref64[k]) <= 64 * EPS32
        assert _rel(got, ref32[k].ravel().astype(float)) <= 64 * EPS32
    assert net.ood_count == 0


def test_outputs_are_new_arrays(loop_estimates):
    """The cached path writes into kept buffers; what it returns must not be one of them."""
    c, r = loop_estimates
    net = pretrained("paper-2x2-loop", on_ood="count", box=BOX)
    first = net.gains(c[5], float(r[5]))
    keep = [a.copy() for a in first]
    net.gains(c[30], float(r[30]))
    for a, b in zip(first, keep, strict=True):
        np.testing.assert_array_equal(a, b)


def _tiny_scaled(seed: int) -> torch.nn.Module:
    data = sample_theorem_set(40, N, rng=np.random.default_rng(2), c_bounds=BOX[0],
                              r_bound=BOX[1])
    torch.manual_seed(seed)
    cfg = make_config("scaled", N=N, width=12, depth=2, coarse_N=None, linear_prior=True)
    model = build_model(cfg, fit_statistics(cfg, data)).eval()
    with torch.no_grad():  # nonzero heads (they start at zero): the arithmetic is under test
        for layer in (model.head, model.head_ell):
            layer.weight.normal_(0.0, 0.3)
            layer.bias.normal_(0.0, 0.3)
    return model, data


def _module_gains(model, c, r) -> np.ndarray:
    with torch.no_grad():
        return model.gains(torch.as_tensor(c[None], dtype=torch.float32),
                           torch.as_tensor([r], dtype=torch.float32))[0].double().numpy().ravel()


def test_cache_follows_optimizer_steps_state_dicts_and_training_mode():
    """Each change of the model is seen by the next call (the old cache, built once in
    __init__, kept the first weights): the gains equal the changed module's to float32
    round-off, and the original weights give back the first gains bit for bit."""
    model, data = _tiny_scaled(0)
    net = NetworkKernels(model, on_ood="count", box=BOX)
    c, r = data.c[3], float(data.r[3])
    g0 = np.concatenate(net.gains(c, r))
    assert _rel(g0, _module_gains(model, c, r)) <= 64 * EPS32
    saved = {k: v.clone() for k, v in model.state_dict().items()}
    # an optimizer step (in place, under autograd)
    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    loss = model(torch.as_tensor(data.c[:8], dtype=torch.float32),
                 torch.as_tensor(data.r[:8], dtype=torch.float32)).square().mean()
    loss.backward()
    opt.step()
    g1 = np.concatenate(net.gains(c, r))
    assert _rel(g1, g0) > 1e-3  # the step moved the gains
    assert _rel(g1, _module_gains(model, c, r)) <= 64 * EPS32
    # back to the saved weights: the first gains exactly
    model.load_state_dict(saved)
    np.testing.assert_array_equal(np.concatenate(net.gains(c, r)), g0)
    # training mode: the module's own gains, nothing cached; eval again: the cache
    model.train()
    np.testing.assert_array_equal(np.concatenate(net.gains(c, r)), _module_gains(model, c, r))
    assert net._scaled is None
    model.eval()
    np.testing.assert_array_equal(np.concatenate(net.gains(c, r)), g0)
    assert net._scaled is not None


def test_cache_follows_the_statistics_and_refresh_sees_data_writes():
    """set_statistics moves the out-of-distribution ranges with it; a write through .data
    (no version counter) is seen after refresh()."""
    model, data = _tiny_scaled(1)
    net = NetworkKernels(model, on_ood="count")
    c, r = data.c[0], float(data.r[0])
    assert not net.is_out_of_distribution(c, r)
    st = model.statistics()
    st["c_max"][0] = st["c_min"][0] = c[0] + 10.0  # channel 1 trained far above this input
    model.set_statistics({"c_max": st["c_max"], "c_min": st["c_min"]})
    assert net.is_out_of_distribution(c, r)
    net.gains(c, r)
    assert net.ood_count == 1
    g0 = np.concatenate(net.gains(data.c[2], float(data.r[2])))
    model.head_ell.bias.data += 0.5  # invisible to the version counters
    np.testing.assert_array_equal(np.concatenate(net.gains(data.c[2], float(data.r[2]))), g0)
    net.refresh()
    g1 = np.concatenate(net.gains(data.c[2], float(data.r[2])))
    assert _rel(g1, _module_gains(model, data.c[2], float(data.r[2]))) <= 64 * EPS32
    assert _rel(g1, g0) > 1e-2
