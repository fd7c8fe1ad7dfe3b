"""Command line: the standalone C export builds with gcc and matches Python; the kernel plot."""

import shutil
import subprocess
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from hyperno import paper_2x2_plant, solve_kernels
from hyperno._cli import main


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_codegen_example_matches_python(tmp_path: Path) -> None:
    out = tmp_path / "cg"
    assert main(["codegen", "--N", "60", "--out", str(out)]) == 0
    exe = tmp_path / "example"
    subprocess.run(["gcc", "-O2", *map(str, sorted(out.glob("*.c"))), "-lm", "-o", str(exe)],
                   check=True)
    printed = np.loadtxt(subprocess.run([str(exe)], check=True, capture_output=True,
                                        text=True).stdout.splitlines())
    sol = solve_kernels(paper_2x2_plant(), 60)
    assert printed.shape == (61, 3)
    assert np.abs(printed[:, 0] - sol.x).max() == 0.0
    scale = max(np.abs(sol.Ku[-1]).max(), np.abs(sol.Km[-1]).max())
    assert np.abs(printed[:, 1] - sol.Ku[-1]).max() <= 1e-12 * scale
    assert np.abs(printed[:, 2] - sol.Km[-1]).max() <= 1e-12 * scale
    assert "gcc -O2" in (out / "Makefile").read_text()


def test_kernel_command_writes_plot(tmp_path: Path, capsys: pytest.CaptureFixture,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """The figure holds the solution's kernels (colour scales = their ranges, computed here
    by a second solve) and the PNG has the figure's size and is not blank."""
    from hyperno import _plots

    figures = []
    build = _plots.kernel_figure

    def spy(sol, **kw):
        figures.append(build(sol, **kw))
        return figures[-1]

    monkeypatch.setattr(_plots, "kernel_figure", spy)
    png = tmp_path / "k.png"
    assert main(["kernel", "--N", "40", "--backend", "numpy", "--plot", str(png)]) == 0
    assert "Ku(1, 0)" in capsys.readouterr().out
    ref = solve_kernels(paper_2x2_plant(), 40, backend="numpy")
    (fig,) = figures
    surfaces = [ax.collections[0] for ax in fig.axes if hasattr(ax, "get_zlabel")]
    assert [s.get_clim() for s in surfaces] == [
        pytest.approx((np.nanmin(K), np.nanmax(K))) for K in (ref.Ku, ref.Km)]
    img = plt.imread(png)
    width, height = fig.get_size_inches() * 130
    assert img.shape[:2] == (round(height), round(width))
    rgb = img[..., :3]
    assert (rgb.min(axis=-1) < 0.9).mean() > 0.05  # a fair share of the pixels is drawn
    # both ends of the colour map (viridis: dark purple and yellow) appear, on the surfaces
    # and colour bars
    assert ((rgb[..., 0] > 0.8) & (rgb[..., 1] > 0.8) & (rgb[..., 2] < 0.3)).sum() > 100
    assert ((rgb[..., 0] > 0.2) & (rgb[..., 0] < 0.35) & (rgb[..., 2] > 0.3)
            & (rgb[..., 1] < 0.1)).sum() > 20


def test_cli_rejects_bad_grid() -> None:
    with pytest.raises(SystemExit):
        main(["kernel", "--N", "1"])
