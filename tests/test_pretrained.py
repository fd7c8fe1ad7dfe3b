"""Shipped models (issue 20): the catalog, the checksum on load, the names on the command line,
and each model's accuracy claim on fresh draws (another seed than its training set)."""

import contextlib
import io
import json
import shutil

import numpy as np
import pytest

from hyperno import ParameterError
from hyperno.cli._main import main

torch = pytest.importorskip("torch")

from hyperno.learn import (  # noqa: E402
    PretrainedError,
    evaluate_pretrained,
    pretrained,
    pretrained_info,
)
from hyperno.learn._pretrained import FOLDER, REQUIRED, catalog, pretrained_path  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SHIPPED = ("paper-2x2-gain", "paper-arz-gain")


def test_catalog_lists_the_shipped_models_with_their_metadata() -> None:
    names = pretrained()
    assert set(SHIPPED) <= set(names)
    for name in names:
        meta = pretrained_info(name)
        assert all(k in meta for k in REQUIRED)
        assert (FOLDER / meta["file"]).is_file()
        assert meta["train_command"] and all(isinstance(c, str) for c in meta["train_command"])
    for name in SHIPPED:  # ours regenerate by the command line alone
        assert all(c.startswith("hyperno ") for c in pretrained_info(name)["train_command"])
    total = sum(p.stat().st_size for p in FOLDER.iterdir())
    assert total <= 5 * 2**20, total


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_model_is_a_ready_provider(name: str) -> None:
    from hyperno import KernelSolver, paper_2x2_plant

    net = pretrained(name)
    meta = pretrained_info(name)
    assert net.N == meta["N"] and net.name == name
    if name == "paper-2x2-gain":  # the paper's test point: gains against the exact solver
        solver = KernelSolver(1.0, 1.0, net.N)
        c = paper_2x2_plant().sample(solver.x)
        exact = np.concatenate(solver.gain(c, 4.0))
        got = np.concatenate(net.gains(c, 4.0))
        assert np.linalg.norm(got - exact) / np.linalg.norm(exact) < 1e-3


def test_a_damaged_checkpoint_is_refused_by_its_checksum(tmp_path) -> None:
    for p in FOLDER.glob("paper-2x2-gain.*"):
        shutil.copy(p, tmp_path / p.name)
    assert pretrained_path("paper-2x2-gain", folder=tmp_path).is_file()
    ck = tmp_path / "paper-2x2-gain.pt"
    data = bytearray(ck.read_bytes())
    data[len(data) // 2] ^= 0xFF
    ck.write_bytes(bytes(data))
    with pytest.raises(PretrainedError, match="damaged"):
        pretrained_path("paper-2x2-gain", folder=tmp_path)
    ck.unlink()
    with pytest.raises(PretrainedError, match="missing"):
        pretrained_path("paper-2x2-gain", folder=tmp_path)


def test_metadata_of_another_name_or_incomplete_is_skipped_in_the_catalog(tmp_path) -> None:
    meta = json.loads((FOLDER / "paper-2x2-gain.json").read_text())
    (tmp_path / "other.json").write_text(json.dumps(meta))  # names paper-2x2-gain
    (tmp_path / "broken.json").write_text("{")
    assert catalog(tmp_path) == {}


def test_an_unknown_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ParameterError, match="paper-2x2-gain"):
        pretrained("no-such-model")


def test_simulate_accepts_a_shipped_name(capsys: pytest.CaptureFixture) -> None:
    with contextlib.redirect_stdout(io.StringIO()) as out:
        rc = main(["simulate", "--scenario", "paper-2x2", "--controller", "adaptive-no",
                   "--model", "paper-2x2-gain", "--N", "20", "--T", "0.2"])
    assert rc == 0
    assert "paper-2x2-gain" in out.getvalue()
    # the family-trained gain model is out of its distribution in the adaptive loop: said
    assert "outside the model's training distribution" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "paper-2x2", "--controller", "adaptive-no",
                 "--model", "no-such-model", "--N", "20", "--T", "0.2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no shipped model has that name" in err[0], err


def _claim(name: str, n: int | None, seed: int | None = None) -> None:
    meta = pretrained_info(name)
    ts = meta["accuracy"]["test_set"]
    assert ts["seed"] != meta["dataset"]["seed"]  # fresh draws: not the training seed
    acc = evaluate_pretrained(name, n=n, seed=seed)
    for key, bound in meta["accuracy"]["claim"].items():
        assert acc[key] <= bound, (name, key, acc)
    assert acc["ood"] == 0


def test_the_2x2_model_meets_its_claim_on_fresh_draws() -> None:
    """The claim (median <= 1e-4, max <= 1e-3 relative L2 gain error on uniform draws of the
    paper's box) on 300 fresh draws; the slow test below takes the full 4,000."""
    _claim("paper-2x2-gain", 300, seed=7)


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_model_meets_its_claim_on_its_full_test_set(name: str) -> None:
    if "test_set" not in pretrained_info(name)["accuracy"]:
        pytest.skip(f"{name} records no machine-checkable test set")
    _claim(name, None)
