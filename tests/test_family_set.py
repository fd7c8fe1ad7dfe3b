"""``hyperno dataset --set family`` (issue 20): direct draws of the paper's (sigma, r) box,
widened by a margin; the coefficients are the family's and the gains the exact solver's."""

import contextlib
import io
import json

import numpy as np
import pytest

from hyperno import KernelSolver, ParameterError, paper_2x2_plant
from hyperno.cli._main import main
from hyperno.learn import DatasetSpec, FamilySet, generate_dataset, load_dataset
from hyperno.learn._dataset import draw_rng

BOX_LO = np.array([3.5, 0.8, 20.0, 10.0, 2.0])
BOX_HI = np.array([4.5, 1.0, 21.0, 11.0, 5.0])


@pytest.mark.parametrize("margin", [0.0, 0.1, 0.5])
def test_draws_cover_the_widened_box_and_nothing_else(margin: float) -> None:
    gen = FamilySet(margin=margin)
    rng = np.random.default_rng(0)
    d = np.array([gen.draw(rng) for _ in range(4000)])
    w = BOX_HI - BOX_LO
    lo, hi = BOX_LO - margin * w, BOX_HI + margin * w
    assert np.all(d >= lo) and np.all(d <= hi)
    # uniform: each coordinate reaches within 2 % of both ends of its widened interval
    assert np.all(d.min(axis=0) < lo + 0.02 * (hi - lo))
    assert np.all(d.max(axis=0) > hi - 0.02 * (hi - lo))


def test_a_dataset_holds_the_family_and_its_exact_gains(tmp_path) -> None:
    spec = DatasetSpec(generator=FamilySet(margin=0.1), n=20, N=16, seed=5, shard_size=8)
    data = load_dataset(generate_dataset(tmp_path / "f", spec, workers=1, progress=False))
    assert len(data.r) == 20 and data.meta["set"] == "family"
    assert data.meta["generator"]["margin"] == 0.1
    solver = KernelSolver(1.0, 1.0, 16)
    for g in (0, 7, 19):  # each draw from its own seeded stream, independently of the shards
        sigma_r = FamilySet(margin=0.1).draw(draw_rng(5, g))
        c = paper_2x2_plant(tuple(sigma_r[:4]), sigma_r[4]).sample(solver.x)
        np.testing.assert_array_equal(data.c[g], c)
        assert data.r[g] == sigma_r[4]
        ku, km = solver.gain(c, sigma_r[4])
        np.testing.assert_allclose(data.Ku1[g], ku, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(data.Km1[g], km, rtol=1e-12, atol=1e-12)


def test_margin_out_of_range_is_refused() -> None:
    with pytest.raises(ParameterError, match="margin"):
        FamilySet(margin=1.5)
    with pytest.raises(ParameterError, match="margin"):
        FamilySet(margin=-0.1)


def test_the_command_line(tmp_path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "fam"
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert main(["dataset", "--set", "family", "--n", "30", "--N", "10", "--margin",
                     "0.2", "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    assert "30 samples of set family" in printed.getvalue()
    spec = json.loads((out / "manifest.json").read_text())["spec"]
    assert spec["set"] == "family" and spec["generator"]["margin"] == 0.2
    capsys.readouterr()
    for bad, says in ((["--T", "3"], "--T does not apply to --set family"),
                      (["--c-bound", "2"], "--c-bound does not apply to --set family")):
        assert main(["dataset", "--set", "family", "--n", "3", "--N", "10", "--out",
                     str(tmp_path / "x"), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], err
    assert main(["dataset", "--set", "theorem", "--n", "3", "--N", "10", "--out",
                 str(tmp_path / "y"), "--margin", "0.1"]) == 2
    assert "--margin does not apply to --set theorem" in capsys.readouterr().err
