"""The accuracy options of issue 10: the worst-sample loss and the widened training box."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno._validation import ParameterError  # noqa: E402
from hyperno.learn._deeponet import GainNetConfig  # noqa: E402
from hyperno.learn._train import (  # noqa: E402
    PAPER_RANGES,
    Trainer,
    TrainingError,
    TrainOptions,
    batch_loss,
    sample_paper_family,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

E = np.array([1e-4, 3e-4, 2e-3, 5e-5, 8e-4])


@pytest.mark.parametrize("p", [1.0, 2.0, 4.0, 8.0])
def test_lp_loss_is_the_power_mean_of_the_errors(p: float) -> None:
    got = float(batch_loss(torch.as_tensor(E, dtype=torch.float64), "relative_lp", p))
    assert got == pytest.approx(np.mean(E**p) ** (1 / p), rel=1e-12)


def test_lp_loss_tends_to_the_worst_sample_and_weights_it() -> None:
    e = torch.as_tensor(E, dtype=torch.float64)
    assert float(batch_loss(e, "relative_lp", 1.0)) == pytest.approx(float(e.mean()))
    assert float(batch_loss(e, "relative_l2", 4.0)) == pytest.approx(float(e.mean()))
    assert float(batch_loss(e, "relative_l2_squared")) == pytest.approx(float((e**2).mean()))
    # large p: the power mean approaches the maximum (B^(-1/p) max <= L_p <= max), no underflow
    big = float(batch_loss(e, "relative_lp", 64.0))
    assert len(E) ** (-1 / 64) * E.max() <= big <= E.max()
    assert big > 0.97 * E.max()
    # the gradient of sample b is proportional to e_b^(p-1): the worst sample dominates
    for p in (1.0, 4.0):
        x = e.clone().requires_grad_(True)
        batch_loss(x, "relative_lp", p).backward()
        g = x.grad.numpy()
        np.testing.assert_allclose(g / g.max(), (E / E.max()) ** (p - 1), rtol=1e-10)


def test_trainer_minimizes_the_chosen_loss() -> None:
    """One step from the same weights: the lp run's update is the gradient of the lp loss, so the
    first steps of the two losses differ, and each run's loss curve is the mean relative error."""
    data = sample_paper_family(64, 20, rng=np.random.default_rng(3))
    cfg = GainNetConfig(N=20, width=16, depth=1, n_basis=6)
    runs = {}
    for loss in ("relative_l2", "relative_lp"):
        t = Trainer(config=cfg, data=data, progress=False,
                    options=TrainOptions(epochs=1, batch_size=16, seed=2, loss=loss,
                                         loss_power=8.0))
        w0 = [p.detach().clone() for p in t.model.parameters()]
        idx = t._batch(0)
        c, r, y = t._train
        from hyperno.learn._deeponet import relative_l2

        rel = relative_l2(t.model(c[idx], r[idx]), y[idx], t.floor)
        grads = torch.autograd.grad(batch_loss(rel, loss, 8.0), list(t.model.parameters()))
        t.fit(steps=1)
        # Adam's first step is -lr * sign(g) (up to eps): the update follows this loss's gradient
        for p, p0, g in zip(t.model.parameters(), w0, grads, strict=True):
            moved = (p.detach() - p0)[g.abs() > 1e-6]
            assert torch.all(torch.sign(moved) == -torch.sign(g[g.abs() > 1e-6]))
        runs[loss] = grads
    assert not all(torch.allclose(a, b) for a, b in zip(*runs.values(), strict=True))


@pytest.mark.parametrize("kwargs,fragment", [
    ({"loss": "relative_lp", "loss_power": 0.5}, "loss_power = 0.5"),
    ({"loss_power": float("nan")}, "loss_power"),
])
def test_bad_loss_power(kwargs: dict, fragment: str) -> None:
    with pytest.raises(TrainingError, match=fragment):
        TrainOptions(**kwargs)


def test_margin_widens_every_range_and_only_the_training_draws() -> None:
    lo = np.array([v[0] for v in PAPER_RANGES.values()])
    hi = np.array([v[1] for v in PAPER_RANGES.values()])
    d = sample_paper_family(400, 8, rng=np.random.default_rng(0), margin=0.2)
    p = d.meta["draws"]
    assert np.all(p >= lo - 0.2 * (hi - lo)) and np.all(p <= hi + 0.2 * (hi - lo))
    # about a third of the widened width lies outside the box, so each coordinate leaves it
    assert np.all((p < lo).any(axis=0)) and np.all((p > hi).any(axis=0))
    np.testing.assert_allclose(d.r, p[:, 4])
    d0 = sample_paper_family(400, 8, rng=np.random.default_rng(0))
    assert np.all(d0.meta["draws"] >= lo) and np.all(d0.meta["draws"] <= hi)
    assert d.meta["ranges"]["r"] == pytest.approx((2.0 - 0.6, 5.0 + 0.6))


@pytest.mark.parametrize("margin", [-0.1, 1.5, float("nan")])
def test_bad_margin(margin: float) -> None:
    with pytest.raises(ParameterError, match="margin"):
        sample_paper_family(4, 8, rng=np.random.default_rng(0), margin=margin)
