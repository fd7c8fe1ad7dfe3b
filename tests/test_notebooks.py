"""The proof-check notebooks (issue 11, section 4) run top to bottom at their small size.

Each notebook in ``notebooks/`` is a jupytext percent-format script; it is converted, executed
with nbclient in a temporary directory with ``HYPERNO_NOTEBOOK_SIZE=small``, and any failing cell
(an assertion of the notebook included) fails the test. Each must also produce a figure.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.py"))
EXPECTED = {"a_target_system", "b_identifier_lemma1", "c_kernel_bounds_lemma2",
            "d_theorem3_estimate", "e_errata"}


def execute(path: Path, workdir: Path, timeout: int = 300):
    """Execute the notebook at ``path`` (jupytext ``.py``) in ``workdir`` at the small size;
    return the executed notebook (raises ``nbclient.exceptions.CellExecutionError`` on a
    failing cell)."""
    nb = jupytext.read(path)
    old = {k: os.environ.get(k) for k in ("HYPERNO_NOTEBOOK_SIZE", "MPLBACKEND")}
    os.environ["HYPERNO_NOTEBOOK_SIZE"] = "small"
    os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend makes the figures
    try:
        client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                         resources={"metadata": {"path": str(workdir)}})
        client.execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb


def test_the_five_notebooks_are_there() -> None:
    assert {p.stem for p in NOTEBOOKS} == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_makes_figures(path: Path, tmp_path: Path) -> None:
    nb = execute(path, tmp_path)
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert images, f"{path.name} produced no figure"


def test_a_failing_assertion_in_a_notebook_fails(tmp_path: Path) -> None:
    """The runner does not swallow a failing cell: a notebook whose assertion fails raises."""
    bad = tmp_path / "bad.py"
    bad.write_text("# %%\nx = 1\n\n# %%\nassert x == 2, 'the check failed'\n")
    with pytest.raises(nbclient.exceptions.CellExecutionError, match="the check failed"):
        execute(bad, tmp_path)
