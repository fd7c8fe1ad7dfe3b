"""The proof-check notebooks (issue 11, section 4) run top to bottom at their small size.

Each notebook in ``notebooks/`` is a jupytext percent-format script; it is converted, executed
with nbclient in a temporary directory with ``HYPERNO_NOTEBOOK_SIZE=small``, and any failing cell
(an assertion of the notebook included) fails the test. Each must also produce a figure.
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.py"))
EXPECTED = {"a_target_system", "b_identifier_lemma1", "c_kernel_bounds_lemma2",
            "d_theorem3_estimate", "e_errata", "f_margin"}


WORKERS = 2
"""Notebooks executed at once (one kernel each): the suite's machine has two cores, and each
notebook is one mostly single-threaded kernel, so two at a time halve the wall time."""


def _client(path: Path, workdir: Path, timeout: int) -> nbclient.NotebookClient:
    return nbclient.NotebookClient(jupytext.read(path), timeout=timeout, kernel_name="python3",
                                   resources={"metadata": {"path": str(workdir)}})


class _SmallSize:
    """``HYPERNO_NOTEBOOK_SIZE=small`` and no ``MPLBACKEND`` (the kernel's inline backend makes
    the figures) while kernels are started, restored after."""

    def __enter__(self) -> None:
        self.old = {k: os.environ.get(k) for k in ("HYPERNO_NOTEBOOK_SIZE", "MPLBACKEND")}
        os.environ["HYPERNO_NOTEBOOK_SIZE"] = "small"
        os.environ.pop("MPLBACKEND", None)

    def __exit__(self, *exc: object) -> None:
        for k, v in self.old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def execute(path: Path, workdir: Path, timeout: int = 300):
    """Execute the notebook at ``path`` (jupytext ``.py``) in ``workdir`` at the small size;
    return the executed notebook (raises ``nbclient.exceptions.CellExecutionError`` on a
    failing cell)."""
    client = _client(path, workdir, timeout)
    with _SmallSize():
        client.execute()
    return client.nb


def execute_all(paths: list[Path], workdir: Path, timeout: int = 300,
                workers: int = WORKERS) -> dict[Path, object]:
    """Execute the notebooks ``workers`` at a time, each in its own kernel and its own folder
    under ``workdir``; return each executed notebook, or the exception its execution raised."""

    async def run() -> list[object]:
        gate = asyncio.Semaphore(workers)

        async def one(path: Path) -> object:
            async with gate:
                folder = workdir / path.stem
                folder.mkdir(parents=True)
                client = _client(path, folder, timeout)
                try:
                    await client.async_execute()
                except Exception as exc:  # reported by the notebook's own test
                    return exc
                return client.nb

        return await asyncio.gather(*(one(p) for p in paths))

    with _SmallSize():
        return dict(zip(paths, asyncio.run(run()), strict=True))


@pytest.fixture(scope="module")
def executed(tmp_path_factory: pytest.TempPathFactory) -> dict[Path, object]:
    return execute_all(NOTEBOOKS, tmp_path_factory.mktemp("notebooks"))


def test_the_six_notebooks_are_there() -> None:
    assert {p.stem for p in NOTEBOOKS} == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_makes_figures(path: Path, executed: dict[Path, object]) -> None:
    nb = executed[path]
    if isinstance(nb, Exception):
        raise nb
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert images, f"{path.name} produced no figure"


def test_a_failing_assertion_in_a_notebook_fails(tmp_path: Path) -> None:
    """The runner does not swallow a failing cell: a notebook whose assertion fails raises."""
    bad = tmp_path / "bad.py"
    bad.write_text("# %%\nx = 1\n\n# %%\nassert x == 2, 'the check failed'\n")
    with pytest.raises(nbclient.exceptions.CellExecutionError, match="the check failed"):
        execute(bad, tmp_path)


def test_a_failing_notebook_among_several_fails_alone(tmp_path: Path) -> None:
    """Run two at a time, a failing notebook's error is kept for its own test and the other
    notebooks still run to the end."""
    good, bad = tmp_path / "good.py", tmp_path / "bad.py"
    good.write_text("# %%\nx = 1\n\n# %%\nassert x == 1\n")
    bad.write_text("# %%\nassert False, 'the check failed'\n")
    done = execute_all([bad, good], tmp_path / "run")
    assert isinstance(done[bad], nbclient.exceptions.CellExecutionError)
    assert "the check failed" in str(done[bad])
    assert not isinstance(done[good], Exception) and len(done[good].cells) == 2


def _readme_execute_command() -> list[str]:
    import re

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    m = re.search(r"`(jupytext --to ipynb --execute notebooks/\w+\.py)`", readme)
    assert m, "the README's command that executes a notebook"
    return m[1].split()


def test_the_readmes_execute_command_has_what_it_needs() -> None:
    """``jupytext --execute`` needs nbconvert (issue 17: it was missing after ``pip install -e
    '.[dev]'``); the dev extra must bring it, and the written ``.ipynb`` is ignored by git."""
    import subprocess

    import tomllib

    root = Path(__file__).resolve().parent.parent
    assert _readme_execute_command()[:4] == ["jupytext", "--to", "ipynb", "--execute"]
    dev = tomllib.loads((root / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]["dev"]
    assert any(d.split(">")[0].split("=")[0].strip() == "nbconvert" for d in dev), dev
    ignored = subprocess.run(["git", "check-ignore", "-q", "notebooks/e_errata.ipynb"],
                             cwd=root, check=False)
    if ignored.returncode == 128:
        pytest.skip("not a git checkout")
    assert ignored.returncode == 0, "notebooks/*.ipynb must be in .gitignore"


@pytest.mark.slow
def test_the_readmes_execute_command_runs(tmp_path) -> None:
    """The README's command as written, in a copy of ``notebooks/`` at the small size."""
    import shutil
    import subprocess
    import sys

    pytest.importorskip("nbconvert")
    cmd = _readme_execute_command()
    exe = Path(sys.executable).parent / "jupytext"
    shutil.copytree(Path(__file__).resolve().parent.parent / "notebooks", tmp_path / "notebooks")
    env = {**os.environ, "HYPERNO_NOTEBOOK_SIZE": "small"}
    env.pop("MPLBACKEND", None)
    done = subprocess.run([str(exe) if exe.exists() else cmd[0], *cmd[1:]], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=900, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / cmd[-1]).with_suffix(".ipynb").stat().st_size > 1000
