"""One policy for existing outputs (issue 17, section 1): ``kernel --plot``, ``simulate --plot``,
``codegen --out`` and ``bounds --json`` refuse an existing output without ``--overwrite``, as
``train`` does, before any work; and the build hint of ``codegen`` runs as printed, also for a
folder whose name needs quoting."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from hyperno.cli._main import build_parser, main


def _one_error_line(capsys: pytest.CaptureFixture) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hyperno: error: "), lines
    return lines[0]


CASES = [
    (["kernel", "--N", "20", "--backend", "numpy", "--plot", "{p}/k.png"], "k.png", "--plot"),
    (["simulate", "--T", "0.1", "--plot", "{p}"], "paper-2x2_control.png", "--plot"),
    (["simulate", "--scenario", "paper-arz", "--T", "1", "--plot", "{p}"],
     "paper-arz_open-loop_states.png", "--plot"),
    (["codegen", "--N", "10", "--out", "{p}"], "Makefile", "--out"),
    (["codegen", "--out", "{p}", "--model", "{p}/m.pt"], "hyperno_net.c", "--out"),
    (["bounds", "--samples", "2", "--starts", "1", "--no-sensitivities", "--json",
      "{p}/b.json"], "b.json", "--json"),
]


@pytest.mark.parametrize(("argv", "existing", "option"), CASES)
def test_an_existing_output_is_refused_without_overwrite(argv, existing, option, tmp_path,
                                                         capsys) -> None:
    old = tmp_path / existing
    old.write_text("mine")
    assert main([a.format(p=tmp_path) for a in argv]) == 2
    msg = _one_error_line(capsys)
    assert f"{option}: {old}" in msg and "exists; pass --overwrite" in msg, msg
    assert old.read_text() == "mine"


@pytest.mark.parametrize("command", ["kernel", "simulate", "codegen", "bounds", "train"])
def test_every_command_that_writes_files_has_overwrite(command) -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    helptext = sub.choices[command].format_help()
    assert "--overwrite" in helptext


def test_overwrite_replaces_the_output(tmp_path, capsys) -> None:
    png = tmp_path / "k.png"
    png.write_text("mine")
    assert main(["kernel", "--N", "20", "--backend", "numpy", "--plot", str(png),
                 "--overwrite"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_the_codegen_build_hint_runs_as_printed_in_a_folder_with_a_space(tmp_path,
                                                                         capsys) -> None:
    out = tmp_path / "my c"
    assert main(["codegen", "--N", "10", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    m = re.search(r"build the example with: (.+?)  \(then (.+?) time prints", printed)
    assert m, printed
    subprocess.run(m[1], shell=True, check=True, cwd=tmp_path)
    run = subprocess.run(f"{m[2]} time", shell=True, check=True, cwd=tmp_path,
                         capture_output=True, text=True)
    assert (out / "example").is_file() and run.stdout.strip()
    assert main(["codegen", "--N", "10", "--out", str(out)]) == 2  # now they exist
    assert "(and 3 more) exist; pass --overwrite to replace them" in _one_error_line(capsys)
    assert main(["codegen", "--N", "10", "--out", str(out), "--overwrite"]) == 0
    assert Path(out / "example.c").read_text().count(m[1]) == 1  # the hint in example.c too
