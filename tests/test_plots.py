"""Figures show the data they claim: kernels with colour scales, centred state maps, estimate
histories at times where the estimates change, labelled ARZ panels."""

import numpy as np
import pytest

from hyperno import (
    AdaptationOptions,
    AdaptiveBackstepping,
    ExactKernels,
    paper_2x2_plant,
    simulate,
    simulate_arz,
    solve_kernels,
)
from hyperno import _plots as plots
from hyperno.discretize import arz_adaptation
from hyperno.symbolic import paper_arz

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _trap(f: np.ndarray, dx: float) -> np.ndarray:
    """Trapezoidal rule over the last axis (numpy's own needs numpy >= 2)."""
    return dx * (f.sum(axis=-1) - 0.5 * (f[..., 0] + f[..., -1]))


def _l2(f: np.ndarray, dx: float) -> np.ndarray:
    return np.sqrt(_trap(f**2, dx))


@pytest.fixture(scope="module")
def adaptive_2x2():
    plant = paper_2x2_plant()
    N = 20
    ctrl = AdaptiveBackstepping(
        provider=ExactKernels.for_grid(1.0, 1.0, N, backend="numpy"),
        options=AdaptationOptions(c_bounds=(3.0, 3.0, 3.0, 3.0), r_bound=6.0))
    res = simulate(plant, ctrl, T=2.0, dt=0.005, N=N, u0=lambda x: np.sin(2 * np.pi * x),
                   m0=lambda x: x, record_every=4)
    return plant, res


@pytest.fixture(scope="module")
def adaptive_arz():
    a = paper_arz()
    N = 50
    ctrl = AdaptiveBackstepping(provider=ExactKernels.for_grid(a.lam / a.length, a.mu / a.length,
                                                               N, backend="numpy"),
                                options=arz_adaptation(a, 50.0))
    res = simulate_arz(a, ctrl, T=60.0, dt=0.4, N=N,
                       rho0=lambda s: a.rho_star * (1 + 0.1 * np.sin(3 * np.pi * s)),
                       v0=lambda s: a.v_star * (1 - 0.01 * np.sin(3 * np.pi * s)),
                       record_every=2)
    return a, res


def test_kernel_figure_has_labels_and_colour_scales_of_the_solution() -> None:
    sol = solve_kernels(paper_2x2_plant(), 30, backend="numpy")
    fig = plots.kernel_figure(sol)
    axes3d = [ax for ax in fig.axes if hasattr(ax, "get_zlabel")]
    assert len(axes3d) == 2
    for ax, name, K in zip(axes3d, ("K^u", "K^m"), (sol.Ku, sol.Km), strict=True):
        assert name in ax.get_zlabel()
        (surf,) = ax.collections
        assert surf.get_clim() == pytest.approx((np.nanmin(K), np.nanmax(K)))
        # face values are the kernel's (averaged over faces): inside its range, spanning most
        faces = np.asarray(surf.get_array())
        span = np.nanmax(K) - np.nanmin(K)
        assert faces.min() >= np.nanmin(K) - 1e-12 and faces.max() <= np.nanmax(K) + 1e-12
        assert faces.max() - faces.min() > 0.8 * span
    colourbars = [ax for ax in fig.axes if ax not in axes3d]
    assert len(colourbars) == 2 and all(cb.get_ylabel() for cb in colourbars)


def test_state_maps_are_centred_on_zero(adaptive_2x2) -> None:
    _, res = adaptive_2x2
    fig = plots.states_2x2_figure(res, title="t")
    for ax, Z in zip(fig.axes[:2], (res.u, res.m), strict=False):
        (mesh,) = ax.collections
        lo, hi = mesh.get_clim()
        assert lo == pytest.approx(-hi) and hi == pytest.approx(np.abs(Z).max())
        assert np.array_equal(np.asarray(mesh.get_array()).reshape(Z.shape), Z)
    assert "L^2" in fig.axes[2].get_ylabel()  # the norm panel


def test_change_times_crowd_where_the_history_moves() -> None:
    t = np.linspace(0.0, 100.0, 1001)
    h = np.minimum(t, 1.0)[:, None] * np.ones((1, 3))  # moves on [0, 1] only
    idx = plots.change_times(t, h, 6)
    assert idx[0] == 0 and idx[-1] == t.size - 1
    assert np.all(t[idx[1:-1]] <= 1.0) and idx.size >= 6
    assert list(plots.change_times(t, np.zeros((t.size, 2)), 6)) == [0, t.size - 1]


def test_estimates_figure_shows_the_history(adaptive_2x2) -> None:
    plant, res = adaptive_2x2
    c = plant.sample(res.x)
    fig = plots.estimates_2x2_figure(res, c, plant.r)
    idx = plots.change_times(res.t, np.concatenate([res.c_hat.reshape(res.t.size, -1),
                                                    res.r_hat[:, None]], axis=1), 6)
    assert idx.size >= 5
    for i in range(4):
        lines = fig.axes[i].get_lines()
        assert np.array_equal(lines[0].get_ydata(), c[i])
        assert len(lines) == 1 + idx.size
        for line, k in zip(lines[1:], idx, strict=True):
            assert np.array_equal(line.get_ydata(), res.c_hat[k, i])
    dx = res.x[1] - res.x[0]
    err_lines = fig.axes[5].get_lines()
    for i in range(4):
        expected = _l2(c[i] - res.c_hat[:, i], dx) / _l2(c[i], dx)
        assert np.allclose(err_lines[i].get_ydata(), np.maximum(expected, 1e-8), rtol=1e-12)
    assert fig.axes[5].get_ylabel()


def test_arz_figures_label_and_explain(adaptive_arz) -> None:
    a, res = adaptive_arz
    assert plots.arz_open_loop_gain(a) == pytest.approx(1 - np.exp(-1.0))  # ERRATA 10: 0.63
    fig = plots.arz_states_figure(res, a, title="t")
    dev_ax = fig.axes[2]
    assert "deviation" in dev_ax.get_ylabel() and "rms" in dev_ax.get_title()
    assert np.array_equal(dev_ax.get_lines()[0].get_ydata(), res.deviation(a))
    assert any("loop gain" in t.get_text() and "0.63" in t.get_text() for t in fig.texts)

    fig = plots.arz_estimate_figure(res, a)
    lp = res.loop
    idx = plots.change_times(lp.t, lp.c_hat[:, 2], 6)
    lines = fig.axes[0].get_lines()[1:]
    assert len(lines) == idx.size
    for line, k in zip(lines, idx, strict=True):
        assert np.array_equal(line.get_ydata(), lp.c_hat[k, 2])
    hist = plots.arz_estimate_history(res, a)
    c = a.to_plant2x2().sample(lp.x)[2]
    assert np.allclose(hist["error"], _l2(c - lp.c_hat[:, 2], lp.x[1] - lp.x[0]), rtol=1e-12)
    assert np.allclose(fig.axes[2].get_lines()[0].get_ydata(), hist["error"] / hist["error"][0])
    assert any("persistent excitation" in t.get_text() for t in fig.texts)


def test_plot_functions_write_pngs(tmp_path, adaptive_2x2, adaptive_arz) -> None:
    """The path-writing wrappers the CLI uses keep their signatures and write non-blank PNGs
    (plot_kernels is covered by the CLI test)."""
    plant, res = adaptive_2x2
    a, ares = adaptive_arz
    written = [
        plots.plot_estimates_2x2(res, plant.sample(res.x), plant.r, tmp_path / "e.png"),
        plots.plot_arz_states(ares, a, tmp_path / "as.png", title="a"),
        plots.plot_arz_estimate(ares, a, tmp_path / "ae.png"),
    ]
    for path in written:
        img = plt.imread(path)
        assert img.ndim == 3 and img.shape[0] > 300 and img[..., :3].std() > 0.05, path
