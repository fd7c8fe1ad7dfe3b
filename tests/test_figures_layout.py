"""Figures whose text ran together (issue 17, section 4): the symmetric-log colour bars of the
2x2 ``adaptive-no`` states figure stacked "0", "1e-7" and "-1e-7"; ``rl evaluate``'s
comparison.png had adjacent panel titles running into each other at 910 x 476 px. Checked on
the drawn figures: no two tick labels of a colour bar, and no two titles of a row, overlap."""

from __future__ import annotations

import numpy as np
import pytest

from hyperno._plots import _heat, _plt


def _overlaps(boxes) -> list[tuple[int, int]]:
    return [(a, b) for a in range(len(boxes)) for b in range(a + 1, len(boxes))
            if boxes[a].overlaps(boxes[b])]


def test_symlog_colour_bar_tick_labels_do_not_overlap() -> None:
    plt = _plt()
    fig, axs = plt.subplots(2, 2, figsize=(11, 7.5))  # the adaptive-no states figure's size
    x = np.linspace(0, 1, 21)
    t = np.linspace(0, 10, 501)
    # an error that grows from 1e-7 to 10: the regime of u_NO - u_exact
    Z = 1e-7 * np.exp(np.log(1e8) * t / 10)[:, None] * np.sin(2 * np.pi * x)[None, :]
    for ax in axs.flat:
        im = _heat(ax, x, t, Z, "error", label="error")
    assert "SymLogNorm" in type(im.norm).__name__  # the case of the issue
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    for ax in axs.flat:
        cax = ax.images[0].colorbar.ax if ax.images else ax.collections[0].colorbar.ax
        labels = [lb for lb in cax.get_yticklabels() if lb.get_text()
                  and cax.get_ylim()[0] <= lb.get_position()[1] <= cax.get_ylim()[1]]
        assert len(labels) >= 3 and "0" in [lb.get_text() for lb in labels]
        assert _overlaps([lb.get_window_extent(r) for lb in labels]) == []
    plt.close(fig)


def test_rl_comparison_titles_do_not_overlap_and_the_figure_is_large(tmp_path,
                                                                     monkeypatch) -> None:
    pytest.importorskip("gymnasium")
    from hyperno import OpenLoop, paper_2x2_plant, simulate
    from hyperno.envs import Hyperbolic2x2Options
    from hyperno.rl import _ppo

    res = simulate(paper_2x2_plant(), OpenLoop(), T=0.5, dt=0.005, N=20,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    opts = Hyperbolic2x2Options()
    runs = [_ppo.Run(controller=c, omega0=w, seed=s, result=res, blowup_t=b, options=opts)
            for w in (2.0, 10.0)
            for c, s, b in (("adaptive", None, None), ("open-loop", None, 3.39),
                            ("ppo", 0, 6.31), ("ppo", 1, 6.18))]
    import hyperno._plots as plots

    real_save = plots._save
    seen: dict = {}

    def keep(fig, path, dpi=120):
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        rows: dict[float, list] = {}
        for ax in fig.axes:
            if ax.get_title():  # the panels (the colour bars have none)
                rows.setdefault(round(ax.get_position().y1, 2), []).append(
                    ax.title.get_window_extent(r))
        seen.update(rows=rows, dpi=dpi)
        return real_save(fig, path, dpi)

    monkeypatch.setattr(plots, "_save", keep)
    fig_path = _ppo.plot_comparison(runs, tmp_path / "comparison.png")
    from matplotlib.image import imread

    h, w = imread(fig_path).shape[:2]
    assert w >= 1400 and seen["dpi"] >= 100, (w, h, seen["dpi"])
    rows = seen["rows"]
    assert len(rows) == 2 and all(len(v) == 3 for v in rows.values()), rows
    for boxes in rows.values():  # titles of panels in one row must not overlap
        assert _overlaps(boxes) == []
