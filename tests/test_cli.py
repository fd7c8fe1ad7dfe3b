"""Command line: the standalone C export builds with gcc and matches Python; the kernel plot."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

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


def test_kernel_command_writes_plot(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    png = tmp_path / "k.png"
    assert main(["kernel", "--N", "40", "--backend", "numpy", "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert "Ku(1, 0)" in capsys.readouterr().out


def test_cli_rejects_bad_grid() -> None:
    with pytest.raises(SystemExit):
        main(["kernel", "--N", "1"])
