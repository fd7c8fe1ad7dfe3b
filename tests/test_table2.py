"""Table 2's comparison (``benchmarks/table2.py``) in small: the ARZ network loop, with a tiny
gain model trained the paper's way (the ARZ set (a): exact adaptive runs of random tau, split by
run), against the exact-kernel loop on the same plant, initial state and scheme; and the MSE %
of the table against a closed form."""

from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno import (  # noqa: E402
    SCENARIOS,
    AdaptiveBackstepping,
    ExactKernels,
    ParameterError,
    simulate_arz,
)
from hyperno.cli._simulate_no import gain_errors_along, loop_mse_percent  # noqa: E402

N, T = 20, 60.0
pytestmark = pytest.mark.usefixtures("one_torch_thread")


class ZeroGains:
    """A provider whose gains are zero: the loop it gives is the open loop."""

    def gains(self, c, r):
        return np.zeros(N + 1), np.zeros(N + 1)


@pytest.fixture(scope="module")
def loops(tmp_path_factory):
    from hyperno.learn import (
        ArzSet,
        DatasetSpec,
        GainNetConfig,
        NetworkKernels,
        TrainOptions,
        generate_dataset,
        load_dataset,
        train,
    )

    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("table2")
    # two exact adaptive runs of tau ~ U(50, 70) s (seed 0: neither is the test's tau = 60 s)
    out = generate_dataset(tmp / "arz", DatasetSpec(generator=ArzSet(T=T, record_every=2), n=2,
                                                    N=N), workers=1, progress=False)
    data = load_dataset(out)
    taus = sorted(g["tau"] for g in data.meta["truth"].values())
    assert len(taus) == 2 and all(abs(t - 60.0) > 0.5 for t in taus), taus
    tr = train(config=GainNetConfig(N=N, width=32, depth=2, n_basis=8), data=data,
               options=TrainOptions(epochs=40, batch_size=32, lr=1e-2, lr_final=1e-4),
               out=tmp / "m.pt", progress=False)
    net = NetworkKernels(tr.model, on_ood="count")
    sc = SCENARIOS["paper-arz"]()
    assert sc.arz.tau == 60.0
    plant = sc.arz.to_plant2x2()
    exact = ExactKernels.for_grid(plant.lam, plant.mu, N)
    runs = {name: simulate_arz(sc.arz, AdaptiveBackstepping(provider=p, options=sc.adaptation),
                               T=T, dt=sc.dt, N=N, rho0=sc.rho0, v0=sc.v0,
                               fv_scheme=sc.fv_scheme)
            for name, p in (("exact", exact), ("network", net), ("zero", ZeroGains()))}
    return SimpleNamespace(sc=sc, net=net, kernels=exact, **runs)


def test_network_loop_is_bounded_and_close_to_the_exact_loop(loops) -> None:
    arz = loops.sc.arz
    d_ex, d_no, d_zero = (getattr(loops, k).deviation(arz) for k in ("exact", "network", "zero"))
    # bounded: the deviation first grows a little (6 % here) in both loops, never beyond
    assert np.isfinite(d_no).all() and d_no.max() <= 1.02 * d_ex.max()
    # the exact adaptive loop converges faster than the open loop by T = 60 s (3.8x here) ...
    assert d_ex[-1] < 0.5 * d_zero[-1]
    # ... and so does the network's, within 5 % of the exact one: zero gains fail this
    for d, ok in ((d_no, True), (d_zero, False)):
        assert bool(abs(d[-1] - d_ex[-1]) <= 0.05 * d_ex[-1]) is ok
    m_no = loop_mse_percent(loops.network, loops.exact, arz)
    m_zero = loop_mse_percent(loops.zero, loops.exact, arz)
    for k in ("rho", "v", "rho_dev", "v_dev"):
        assert m_no[k] < 1e-2 * m_zero[k], (k, m_no, m_zero)
    assert m_no["v_dev"] < 1.0  # percent of the exact loop's own deviation
    # in distribution all along, and a small gain error at its own estimates
    assert loops.net.ood_count == 0 and loops.net.calls == loops.network.t.size
    err = gain_errors_along(loops.network.loop, loops.net, loops.kernels)
    assert err["rel"].max() < 0.05


def test_loop_mse_percent_closed_form() -> None:
    arz = SCENARIOS["paper-arz"]().arz
    t = np.arange(4) * 0.1
    rs, vs = arz.rho_star, arz.v_star
    ref = SimpleNamespace(t=t, rho=np.full((4, 5), 1.1 * rs), v=np.full((4, 5), 0.9 * vs))
    run = SimpleNamespace(t=t, rho=ref.rho + 0.01 * rs, v=ref.v - 0.02 * vs)
    m = loop_mse_percent(run, ref, arz)
    assert m["rho"] == pytest.approx(100 * 0.01 ** 2 / 1.1 ** 2, rel=1e-12)
    assert m["v"] == pytest.approx(100 * 0.02 ** 2 / 0.9 ** 2, rel=1e-12)
    assert m["rho_dev"] == pytest.approx(100 * 0.01 ** 2 / 0.1 ** 2, rel=1e-9)
    assert m["v_dev"] == pytest.approx(100 * 0.02 ** 2 / 0.1 ** 2, rel=1e-9)
    assert all(val == 0.0 for val in loop_mse_percent(ref, ref, arz).values())
    short = SimpleNamespace(t=t[:3], rho=ref.rho[:3], v=ref.v[:3])
    with pytest.raises(ParameterError, match="recorded times and cells"):
        loop_mse_percent(short, ref, arz)


def test_arz_comparison_figure_axis_and_note(loops) -> None:
    """The loops' difference is zero at t = 0: its log panel must not reach down to 1e-300
    (it used to span 300 decades); the ERRATA 10 note (the open loop decays) is on the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hyperno.cli._simulate_no import states_arz_compare_figure

    fig = states_arz_compare_figure(loops.exact, loops.network, loops.sc.arz, title="t")
    try:
        ax = next(a for a in fig.axes if a.get_title() == "difference of the two closed loops")
        lo, hi = ax.get_ylim()
        assert 0 < lo and np.log10(hi / lo) < 20, (lo, hi)
        assert any("Open loop is stable here" in t.get_text() for t in fig.texts)
    finally:
        plt.close(fig)
