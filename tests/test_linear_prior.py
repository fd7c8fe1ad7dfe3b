"""The ``scaled`` preset's exact linear prior (``linear_prior=True``): the Jacobian of the gains
at zero estimates, exact to first order, kept through a checkpoint, and the provider's cached
evaluation equal to the module's."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno import KernelSolver  # noqa: E402
from hyperno.learn._deeponet import ModelConfigError  # noqa: E402
from hyperno.learn._presets import build_model, fit_statistics, make_config  # noqa: E402
from hyperno.learn._provider import NetworkKernels  # noqa: E402
from hyperno.learn._scaled import linear_prior_matrix, sample_theorem_set  # noqa: E402
from hyperno.learn._train import Trainer, TrainOptions, load_checkpoint  # noqa: E402

N = 10
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _exact(solver: KernelSolver, x: np.ndarray) -> np.ndarray:
    return np.concatenate(solver.gain(x[:-1].reshape(4, N + 1), float(x[-1])))


def test_jacobian_equals_casadi_automatic_derivative() -> None:
    """The central differences against CasADi's derivative of the same compiled gain Function
    (an independent method), and the gains vanish at zero estimates."""
    import casadi as ca

    from hyperno.discretize.kernels._compiled import _kernel_functions

    solver = KernelSolver(1.0, 1.0, N)
    J = linear_prior_matrix(N)
    assert J.shape == (2 * (N + 1), 4 * (N + 1) + 1)
    _, _, gain = _kernel_functions(solver.scheme, False, None)
    ins = [ca.MX.sym(f"c{k}", N + 1) for k in range(4)] + [ca.MX.sym("r")]
    jac = ca.Function("dgain", ins, [ca.jacobian(ca.vertcat(*gain.call(ins)), ca.vertcat(*ins))])
    J_ad = np.array(jac(*([np.zeros(N + 1)] * 4 + [0.0])))
    assert np.abs(J_ad).max() > 0.1  # not trivially zero
    np.testing.assert_allclose(J, J_ad, rtol=0, atol=1e-8)
    assert np.abs(_exact(solver, np.zeros(4 * (N + 1) + 1))).max() == 0.0


@pytest.fixture(scope="module")
def data():
    d = sample_theorem_set(120, N, rng=np.random.default_rng(1), c_bounds=(1.0,) * 4,
                           r_bound=2.0)
    # zero estimates (the t = 0 sample of an adaptive run) among the training samples
    zero = d.subset(np.arange(2))
    zero.c[:] = 0.0
    zero.r[:] = 0.0
    zero.Ku1[:] = 0.0
    zero.Km1[:] = 0.0
    from hyperno.learn._data import KernelData

    return KernelData(x=d.x, lam=d.lam, mu=d.mu, c=np.concatenate([zero.c, d.c]),
                      r=np.concatenate([zero.r, d.r]), Ku1=np.concatenate([zero.Ku1, d.Ku1]),
                      Km1=np.concatenate([zero.Km1, d.Km1]),
                      group=np.concatenate([[-2, -1], d.group]), meta=d.meta)


def test_prior_is_exact_to_first_order(data) -> None:
    """For estimates s x the model's prior-only output (untrained residual head) differs from
    the exact gains by O(s^2): halving s divides the error by ~4, and the relative error falls
    with s (the residual's floor does not spoil it)."""
    cfg = make_config("scaled", N=N, width=16, depth=1, coarse_N=None, linear_prior=True)
    model = build_model(cfg, fit_statistics(cfg, data)).eval()
    solver = KernelSolver(1.0, 1.0, N)
    rng = np.random.default_rng(3)
    x0 = rng.standard_normal(4 * (N + 1) + 1)
    errs, rels = [], []
    for s in (2e-2, 1e-2):
        x = s * x0
        with torch.no_grad():
            lin = model.linear_part(torch.tensor(x[None, :-1].reshape(1, 4, N + 1)).float(),
                                    torch.tensor(x[None, -1]).float())[0].flatten().numpy()
        ref = _exact(solver, x)
        errs.append(np.linalg.norm(lin - ref))
        rels.append(errs[-1] / np.linalg.norm(ref))
    assert 3.5 < errs[0] / errs[1] < 4.5, errs
    assert rels[1] < 0.6 * rels[0]
    # the untrained model at zero estimates: exactly zero gains (up to exp of the floor)
    with torch.no_grad():
        g0 = model(torch.zeros(1, 4, N + 1), torch.zeros(1))
    assert float(g0.abs().max()) < 1e-20


def test_config_needs_no_coarse_prior() -> None:
    with pytest.raises(ModelConfigError, match="coarse_N"):
        make_config("scaled", N=N, linear_prior=True)  # coarse_N defaults to 10
    with pytest.raises(ModelConfigError, match="linear_prior"):
        make_config("scaled", N=N, coarse_N=None, linear_prior=1)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    cfg = make_config("scaled", N=N, width=32, depth=2, coarse_N=None, linear_prior=True)
    t = Trainer(config=cfg, data=data, progress=False,
                options=TrainOptions(epochs=20, batch_size=16, lr=1e-2, lr_final=1e-4,
                                     test_fraction=0.2))
    path = tmp_path_factory.mktemp("linear") / "lin.pt"
    t.fit(checkpoint=path)
    return t, path


def test_training_falls_and_checkpoint_round_trips(trained, data) -> None:
    t, path = trained
    h = t.history
    assert h["train"][-1] < 0.7 * h["train"][0], h["train"]
    ck = load_checkpoint(path, N=N)
    assert ck.config.linear_prior and ck.config.coarse_N is None
    np.testing.assert_array_equal(ck.model.J.numpy(), t.model.J.detach().cpu().numpy())
    np.testing.assert_allclose(ck.model.J.double().numpy(), linear_prior_matrix(N), atol=1e-6)
    c = torch.as_tensor(data.c[:8], dtype=torch.float32)
    r = torch.as_tensor(data.r[:8], dtype=torch.float32)
    with torch.no_grad():
        np.testing.assert_array_equal(ck.model.eval()(c, r).numpy(), t.model.eval()(c, r).numpy())


def test_provider_cached_path_equals_the_module(trained, data) -> None:
    """NetworkKernels' folded evaluation (J x in float64, the q input) against the module's
    float32 forward, and zero estimates give zero gains."""
    t, _ = trained
    model = t.model.eval()
    net = NetworkKernels(model, on_ood="count")
    assert net._scaled is not None and net._scaled["linear"] is not None  # the fast path is used
    for i in (0, 5, 50, 100):
        ku, km = net.gains(data.c[i], float(data.r[i]))
        with torch.no_grad():
            ref = model(torch.as_tensor(data.c[i:i + 1], dtype=torch.float32),
                        torch.as_tensor(data.r[i:i + 1], dtype=torch.float32))[0].double().numpy()
        scale = max(float(np.abs(ref).max()), 1e-30)
        assert np.abs(np.concatenate([ku, km]) - ref.ravel()).max() <= 1e-4 * scale + 1e-30
    ku, km = net.gains(np.zeros((4, N + 1)), 0.0)
    assert max(np.abs(ku).max(), np.abs(km).max()) < 1e-20
    assert net.ood_count == 0
    # the numpy backend: the same float32 weights, the same numbers to float32 round-off
    net_np = NetworkKernels(model, on_ood="count", backend="numpy")
    for i in (0, 5, 50, 100):
        a = np.concatenate(net.gains(data.c[i], float(data.r[i])))
        b = np.concatenate(net_np.gains(data.c[i], float(data.r[i])))
        assert np.abs(a - b).max() <= 1e-5 * max(float(np.abs(a).max()), 1e-30) + 1e-30


def test_per_call_ood_check_is_the_batch_rule(trained, data) -> None:
    """The per-call check of gains() (one precomputed range: statistics and box intersected)
    flags exactly the inputs the batch rule flags, inside, just outside the box, and outside
    the statistics."""
    t, _ = trained
    net = NetworkKernels(t.model.eval(), on_ood="count", box=((1.0,) * 4, 2.0), margin=0.0)
    cases = [(data.c[i], float(data.r[i])) for i in range(0, 100, 7)]
    c = data.c[3].copy()
    c[2, 4] = 1.0 + 1e-6  # just outside the box
    cases.append((c, float(data.r[3])))
    cases.append((data.c[3], 2.0 + 1e-6))
    c = data.c[3].copy()
    c[0, 0] = net._hi[0, 0] + 1e-3  # outside the statistics (inside the box if they are)
    cases.append((c, float(data.r[3])))
    flags = [net._ood_one(ci, ri) for ci, ri in cases]
    assert flags == [bool(net._ood_mask(ci[None], np.array([ri]))[0]) for ci, ri in cases]
    assert flags[-3] and flags[-2] and flags[-1] and not all(flags)
    before = net.ood_count
    for ci, ri in cases:
        net.gains(ci, ri)
    assert net.ood_count - before == sum(flags) and net.calls == len(cases)
