"""Kernel datasets: generators, storage, resumption after SIGKILL, parallel runs, errors, CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.polynomial import chebyshev as cheb

import hyperno
from hyperno.discretize import CFLError, KernelSolver
from hyperno.learn import (
    ArzSet,
    DatasetSpec,
    KernelData,
    PaperSet,
    TheoremSet,
    generate_dataset,
    load_dataset,
    read_manifest,
)
from hyperno.learn._data import DatasetError
from hyperno.learn._dataset import draw_rng, make_shard
from hyperno.learn._sampling import chebyshev_sup

N = 10


def theorem_spec(**kw) -> DatasetSpec:
    args = {"generator": TheoremSet(), "n": 12, "N": N, "shard_size": 5, "seed": 3}
    args.update(kw)
    return DatasetSpec(**args)


def paper_spec(**kw) -> DatasetSpec:
    args = {"generator": PaperSet(T=0.5, record_every=10), "n": 2, "N": 20}
    args.update(kw)
    return DatasetSpec(**args)


@pytest.fixture(scope="module")
def theorem_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("theorem") / "ds"
    return generate_dataset(out, theorem_spec(full=True), workers=1, progress=False)


# --- generators --------------------------------------------------------------------------------

def test_chebyshev_sup_equals_a_dense_maximum() -> None:
    rng = np.random.default_rng(0)
    t = np.linspace(-1.0, 1.0, 200001)
    for deg in (0, 1, 2, 5, 12, 20):
        a = rng.standard_normal(deg + 1)
        dense = np.max(np.abs(cheb.chebval(t, a)))
        # exact sup >= any sample, and a 1e-5 spaced grid gets within 1e-6 of it
        assert chebyshev_sup(a) >= dense - 1e-12
        assert chebyshev_sup(a) == pytest.approx(dense, rel=1e-6)


def test_theorem_set_respects_its_bounds_on_the_whole_interval() -> None:
    gen = TheoremSet(c_bounds=(1.0, 2.0, 3.0, 0.5), r_bound=4.0, degree=10)
    fine = np.linspace(0.0, 1.0, 20001)
    amp = np.zeros(4)
    for g in range(200):
        c, r = gen.sample(draw_rng(0, g), fine)
        sup = np.max(np.abs(c), axis=1)
        assert np.all(sup <= np.array(gen.c_bounds) * (1 + 1e-9))
        amp = np.maximum(amp, sup / np.array(gen.c_bounds))
        assert abs(r) <= 4.0
    assert np.all(amp > 0.95)  # the draws reach the boundary of the set, not only its middle
    c, _ = gen.sample(draw_rng(0, 7), fine)
    assert np.max(np.abs(np.diff(c, axis=1))) < 0.05  # smooth: small steps on a fine grid


def test_stored_gains_equal_an_independent_solve(theorem_dir: Path) -> None:
    data = load_dataset(theorem_dir)
    assert isinstance(data, KernelData) and len(data) == 12 and data.Ku is not None
    ref = KernelSolver(1.0, 1.0, N, backend="numpy")  # plain numpy march, not the compiled C
    for s in range(len(data)):
        Ku1, Km1 = ref.gain(data.c[s], float(data.r[s]))
        np.testing.assert_allclose(data.Ku1[s], Ku1, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(data.Km1[s], Km1, rtol=1e-10, atol=1e-12)
        Ku, Km = ref.triangle(data.c[s], float(data.r[s]))
        np.testing.assert_allclose(data.Ku[s], Ku, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(data.Km[s], Km, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(data.Ku[:, -1], data.Ku1)
    np.testing.assert_array_equal(data.group, np.arange(12))
    assert np.all(np.abs(data.c) <= 3.0) and np.all(np.abs(data.r) <= 6.0)
    meta = data.meta
    assert meta["package_version"] == hyperno.__version__ and meta["set"] == "theorem"
    assert meta["bounds"] == {"c_bounds": [3.0] * 4, "r_bound": 6.0}
    assert meta["seed"] == 3 and meta["grid"]["N"] == N and meta["kernel_form"] == "corrected"
    assert meta["content_hash"] == read_manifest(theorem_dir)["content_hash"]
    gains = load_dataset(theorem_dir, full=False)
    assert gains.Ku is None and gains.meta["content_hash"] == meta["content_hash"]


def test_paper_set_records_the_exact_adaptive_loop(tmp_path: Path) -> None:
    spec = paper_spec()
    data = load_dataset(generate_dataset(tmp_path / "p", spec, workers=1, progress=False))
    sc = hyperno.SCENARIOS["paper-2x2"]()
    assert sorted(np.unique(data.group)) == [0, 1]
    for g, truth in data.meta["truth"].items():
        sigma, r = truth["sigma"], truth["r"]
        for (lo, hi), s in zip(spec.generator.sigma_ranges, sigma, strict=True):
            assert lo <= s <= hi
        assert 2.0 <= r <= 5.0 and not truth["blew_up"]
        # rerun the loop directly: the dataset holds its estimates and the gains it used
        res = hyperno.simulate(hyperno.paper_2x2_plant(sigma, r),
                               hyperno.AdaptiveBackstepping(options=sc.adaptation), T=0.5,
                               dt=0.005, N=20, u0=sc.u0, m0=sc.m0, record_every=10)
        mine = data.group == g
        assert mine.sum() == res.t.size == 11
        np.testing.assert_array_equal(data.c[mine], res.c_hat)
        np.testing.assert_array_equal(data.r[mine], res.r_hat)
        np.testing.assert_allclose(data.Ku1[mine], res.Ku1, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(data.Km1[mine], res.Km1, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(data.c[data.group == 0][0], 0.0)  # c-hat(0) = 0
    assert np.all(np.abs(data.r) <= sc.adaptation.r_bound)
    assert np.ptp(data.r[data.group == 1]) > 0  # the estimates move along the trajectory
    train, test = data.split_by_group(0.5, rng=np.random.default_rng(0))
    assert set(train.group).isdisjoint(test.group)


def test_arz_set_records_the_exact_adaptive_arz_loop(tmp_path: Path) -> None:
    spec = DatasetSpec(generator=ArzSet(T=5.0, record_every=10), n=1, N=20)
    data = load_dataset(generate_dataset(tmp_path / "arz", spec, workers=1, progress=False))
    sc = hyperno.SCENARIOS["paper-arz"]()
    plant = sc.arz.to_plant2x2()
    assert (data.lam, data.mu) == (plant.lam, plant.mu)
    tau = data.meta["truth"][0]["tau"]
    assert 50.0 <= tau <= 70.0
    res = hyperno.simulate_arz(dataclasses.replace(sc.arz, tau=tau),
                               hyperno.AdaptiveBackstepping(options=sc.adaptation), T=5.0,
                               dt=0.1, N=20, rho0=sc.rho0, v0=sc.v0, record_every=10,
                               fv_scheme=sc.fv_scheme).loop
    assert data.meta["generator"]["fv_scheme"] == sc.fv_scheme == "muscl"
    assert len(data) == res.t.size == 6
    np.testing.assert_array_equal(data.c, res.c_hat)
    np.testing.assert_allclose(data.Ku1, res.Ku1, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(data.Km1, res.Km1, rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="lam = 1.0 does not apply to the ARZ set"):
        DatasetSpec(generator=ArzSet(), n=1, N=20, lam=1.0)


@pytest.mark.slow
def test_paper_set_keeps_a_diverging_loop_and_says_so() -> None:
    # seed 0, draw 1 (r = 4.47) diverges at t = 1.47 s on N = 8 with upwind1 (measured; too
    # coarse a grid for c3 = sin(1 - 20.6 x) + 1), draw 0 does not: stop at t = 7 s
    spec = paper_spec(generator=PaperSet(T=7.0, record_every=100, scheme="upwind1"), n=2,
                      shard_size=2, N=8)
    _, arrays = make_shard(spec, 0)
    stop = arrays["t_stop"][arrays["group"] == 1]
    assert stop[0] < 7.0 and np.all(stop == stop[0])
    assert np.all(arrays["t_stop"][arrays["group"] == 0] == 7.0)
    assert np.all(np.isfinite(arrays["Ku1"]))
    with pytest.raises(DatasetError, match="blew up"):
        make_shard(paper_spec(generator=PaperSet(T=7.0, record_every=100, scheme="upwind1",
                                                 on_blowup="error"), n=2, shard_size=2, N=8), 0)


# --- determinism, storage, resumption ----------------------------------------------------------

def test_samples_do_not_depend_on_workers_or_shards(tmp_path: Path,
                                                    theorem_dir: Path) -> None:
    spec = theorem_spec(full=True)
    pooled = generate_dataset(tmp_path / "pool", spec, workers=2, progress=False)
    assert read_manifest(pooled)["content_hash"] == read_manifest(theorem_dir)["content_hash"]
    other = load_dataset(generate_dataset(tmp_path / "s3", theorem_spec(full=True, shard_size=3),
                                          workers=1, progress=False))
    ref = load_dataset(theorem_dir)
    np.testing.assert_array_equal(other.c, ref.c)
    np.testing.assert_array_equal(other.Km, ref.Km)
    another_seed = load_dataset(generate_dataset(tmp_path / "seed4", theorem_spec(seed=4),
                                                 workers=1, progress=False))
    assert another_seed.meta["content_hash"] != ref.meta["content_hash"]
    assert not np.allclose(another_seed.c, ref.c)


KILL_SCRIPT = textwrap.dedent("""
    import sys
    from hyperno.learn import DatasetSpec, PaperSet, generate_dataset
    if __name__ == "__main__":
        spec = DatasetSpec(generator=PaperSet(T=0.5, record_every=20), n=int(sys.argv[2]),
                           N=20, full=True)
        generate_dataset(sys.argv[1], spec, workers=int(sys.argv[3]), progress=False)
""")


def _run_and_kill(script: Path, out: Path, n: int, workers: int, after: int) -> None:
    """Start a real generation and SIGKILL its process group once ``after`` shards exist."""
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(n), str(workers)],
                            start_new_session=True, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(list(out.glob("shard-*.npz"))) < after:
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.monotonic() < deadline
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()


def _finish_and_compare(out: Path, tmp_path: Path, n: int) -> None:
    spec = DatasetSpec(generator=PaperSet(T=0.5, record_every=20), n=n, N=20, full=True)
    generate_dataset(out, spec, workers=1, progress=False)
    ref = generate_dataset(tmp_path / "whole", spec, workers=1, progress=False)
    assert read_manifest(out)["content_hash"] == read_manifest(ref)["content_hash"]
    a, b = load_dataset(out), load_dataset(ref)
    np.testing.assert_array_equal(a.group, b.group)  # none lost, none duplicated
    np.testing.assert_array_equal(a.Ku, b.Ku)
    assert not list(out.glob("*.tmp-*"))


def test_resume_after_sigkill(tmp_path: Path) -> None:
    n = 10
    script = tmp_path / "gen.py"
    script.write_text(KILL_SCRIPT)
    out = tmp_path / "killed"
    _run_and_kill(script, out, n, workers=1, after=2)
    assert not read_manifest(out)["complete"] and len(list(out.glob("shard-*.npz"))) < n
    with pytest.raises(DatasetError, match="incomplete"):
        load_dataset(out)
    _finish_and_compare(out, tmp_path, n)


@pytest.mark.slow
def test_resume_after_two_sigkills_of_a_process_pool(tmp_path: Path) -> None:
    n = 12
    script = tmp_path / "gen.py"
    script.write_text(KILL_SCRIPT)
    out = tmp_path / "killed"
    _run_and_kill(script, out, n, workers=2, after=2)
    first = len(list(out.glob("shard-*.npz")))
    assert not read_manifest(out)["complete"] and first < n
    _run_and_kill(script, out, n, workers=2, after=first + 3)
    assert not read_manifest(out)["complete"] and len(list(out.glob("shard-*.npz"))) < n
    _finish_and_compare(out, tmp_path, n)


def test_resume_drops_partial_writes_and_regenerates_a_corrupt_shard(
        tmp_path: Path, theorem_dir: Path, caplog: pytest.LogCaptureFixture) -> None:
    spec = theorem_spec(full=True)
    out = tmp_path / "ds"
    generate_dataset(out, spec, workers=1, progress=False)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["complete"] = False  # as a run killed before its last write leaves it
    (out / "manifest.json").write_text(json.dumps(manifest))
    (out / "shard-00002.npz").unlink()
    shard = out / "shard-00001.npz"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    (out / "shard-00002.npz.tmp-123-456").write_bytes(b"half a shard")
    generate_dataset(out, spec, workers=1, progress=False)
    assert "regenerating" in caplog.text and "shard-00001.npz" in caplog.text
    assert read_manifest(out)["content_hash"] == read_manifest(theorem_dir)["content_hash"]
    assert not list(out.glob("*.tmp-*"))


def test_rerun_repairs_a_damaged_shard_of_a_complete_dataset(
        copy_of, theorem_dir: Path, caplog: pytest.LogCaptureFixture) -> None:
    """The corrupt-shard message says "run `hyperno dataset` again": on a *complete* dataset
    that must check the shards and regenerate the damaged one and a deleted one, not answer
    "already complete"."""
    d = copy_of()
    shard = d / "shard-00001.npz"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    (d / "shard-00002.npz").unlink()
    with pytest.raises(DatasetError, match="run `hyperno dataset` again"):
        load_dataset(d)
    generate_dataset(d, theorem_spec(full=True), workers=1, progress=False)
    assert "regenerating" in caplog.text and "shard-00001.npz" in caplog.text
    assert read_manifest(d)["content_hash"] == read_manifest(theorem_dir)["content_hash"]
    assert load_dataset(d).meta["content_hash"] == read_manifest(theorem_dir)["content_hash"]


def test_resume_refuses_another_spec(tmp_path: Path) -> None:
    out = generate_dataset(tmp_path / "ds", theorem_spec(), workers=1, progress=False)
    with pytest.raises(DatasetError, match="another dataset .*seed"):
        generate_dataset(out, theorem_spec(seed=9), workers=1, progress=False)


@pytest.fixture()
def copy_of(tmp_path: Path, theorem_dir: Path):
    import shutil

    def make() -> Path:
        dst = tmp_path / "copy"
        shutil.copytree(theorem_dir, dst)
        return dst

    return make


def test_load_rejects_a_corrupt_shard(copy_of) -> None:
    d = copy_of()
    shard = d / "shard-00001.npz"
    raw = bytearray(shard.read_bytes())
    mid = len(raw) // 2
    raw[mid:mid + 8] = bytes(b ^ 0xFF for b in raw[mid:mid + 8])
    shard.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"shard-00001\.npz.*corrupt"):
        load_dataset(d)


def test_load_rejects_a_truncated_shard(copy_of) -> None:
    d = copy_of()
    shard = d / "shard-00002.npz"
    shard.write_bytes(shard.read_bytes()[:1000])
    with pytest.raises(DatasetError, match=r"shard-00002\.npz is corrupt or truncated"):
        load_dataset(d)


def test_load_rejects_a_shard_without_metadata(copy_of) -> None:
    d = copy_of()
    with np.load(d / "shard-00001.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "__meta__"}
    np.savez(d / "shard-00001.npz", **arrays)
    with pytest.raises(DatasetError, match=r"shard-00001\.npz is not a hyperno dataset shard: "
                                           "it has no __meta__"):
        load_dataset(d)


def test_load_rejects_a_missing_shard(copy_of) -> None:
    d = copy_of()
    (d / "shard-00000.npz").unlink()
    with pytest.raises(DatasetError, match=r"shard-00000\.npz is missing"):
        load_dataset(d)


def test_load_rejects_a_dataset_without_manifest(copy_of, tmp_path: Path) -> None:
    d = copy_of()
    (d / "manifest.json").unlink()
    with pytest.raises(DatasetError, match=r"has no manifest\.json"):
        load_dataset(d)
    with pytest.raises(DatasetError, match="shard files but no manifest"):
        generate_dataset(d, theorem_spec(full=True), workers=1, progress=False)
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nowhere")


def test_load_rejects_a_shard_from_another_grid(copy_of, tmp_path: Path) -> None:
    d = copy_of()
    other = generate_dataset(tmp_path / "N20", theorem_spec(full=True, N=20), workers=1,
                             progress=False)  # N = 20 is compiled for the paper-set tests
    (d / "shard-00001.npz").write_bytes((other / "shard-00001.npz").read_bytes())
    with pytest.raises(DatasetError, match=r"shard-00001\.npz is from another grid: N = 20.*"
                                           r"dataset is N = 10"):
        load_dataset(d)


def test_load_rejects_a_shard_of_another_dataset(copy_of, tmp_path: Path) -> None:
    d = copy_of()
    other = generate_dataset(tmp_path / "seed5", theorem_spec(full=True, seed=5), workers=1,
                             progress=False)
    (d / "shard-00000.npz").write_bytes((other / "shard-00000.npz").read_bytes())
    with pytest.raises(DatasetError, match=r"shard-00000\.npz was generated for another"):
        load_dataset(d)


def test_load_rejects_another_package_version(copy_of) -> None:
    d = copy_of()
    m = json.loads((d / "manifest.json").read_text())
    m["package_version"] = "0.0.1"
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=rf"manifest\.json was written by hyperno 0\.0\.1; "
                                           rf"this is hyperno {hyperno.__version__}"):
        load_dataset(d)
    assert len(load_dataset(d, check_version=False)) == 12
    with pytest.raises(DatasetError, match="written by hyperno 0.0.1"):
        generate_dataset(d, theorem_spec(full=True), workers=1, progress=False)


def test_load_rejects_full_from_a_gains_only_dataset(tmp_path: Path) -> None:
    out = generate_dataset(tmp_path / "g", theorem_spec(), workers=1, progress=False)
    with pytest.raises(DatasetError, match="gains only"):
        load_dataset(out, full=True)


@pytest.mark.parametrize("kw, match", [
    ({"n": 0}, "n = 0"), ({"N": 1}, "N = 1"), ({"shard_size": 0}, "shard_size = 0"),
    ({"seed": -1}, "seed = -1"), ({"lam": -1.0}, "lam"),
    ({"kernel_form": "printed"}, "kernel_form"),
])
def test_bad_spec_is_refused(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        theorem_spec(**kw)


def test_bad_generator_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match=r"c_bounds\[2\] = -1"):
        TheoremSet(c_bounds=(1.0, 1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match=r"sigma_ranges\[0\] = \(4\.5, 3\.5\) is out of range; "
                                         "allowed: an interval with low < high"):
        PaperSet(sigma_ranges=((4.5, 3.5), (0.8, 1.0), (20.0, 21.0), (10.0, 11.0)))
    with pytest.raises(CFLError):  # before any loop runs
        DatasetSpec(generator=PaperSet(dt=0.05), n=1, N=100)


# --- Dask --------------------------------------------------------------------------------------

def test_dask_local_cluster_gives_the_local_content_hash(tmp_path: Path,
                                                         theorem_dir: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        # through the command line, which calls generate_dataset(..., scheduler=ADDRESS)
        args = _parser().parse_args([
            "dataset", "--set", "theorem", "--n", "12", "--N", str(N), "--out",
            str(tmp_path / "dask-cli"), "--seed", "3", "--full", "--shard-size", "5",
            "--scheduler", cluster.scheduler_address, "--no-progress"])
        assert args.func(args) == 0
    ch = read_manifest(theorem_dir)["content_hash"]
    assert read_manifest(tmp_path / "dask-cli")["content_hash"] == ch


# --- command line ------------------------------------------------------------------------------

def test_learn_imports_neither_torch_nor_dask() -> None:
    code = ("import sys, hyperno.learn, hyperno.cli._dataset; "
            "bad = [m for m in ('torch', 'distributed', 'tqdm') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


def _parser() -> argparse.ArgumentParser:
    from hyperno.cli._dataset import add_subcommand

    p = argparse.ArgumentParser(prog="hyperno")
    add_subcommand(p.add_subparsers(dest="command", required=True))
    return p


def test_cli_writes_the_dataset_of_the_api(tmp_path: Path, theorem_dir: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cli"
    args = _parser().parse_args(["dataset", "--set", "theorem", "--n", "12", "--N", str(N),
                                 "--out", str(out), "--seed", "3", "--full", "--workers", "1",
                                 "--shard-size", "5", "--no-progress"])
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    ch = read_manifest(theorem_dir)["content_hash"]
    assert ch in printed and "12 samples" in printed
    assert read_manifest(out)["content_hash"] == ch


def test_cli_reports_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from hyperno.cli import main

    def one_line(argv: list[str]) -> str:
        assert main(argv) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("hyperno: error: "), lines
        return lines[0]

    assert "CFL" in one_line(["dataset", "--set", "paper", "--n", "1", "--N", "200", "--dt",
                              "0.05", "--out", str(tmp_path / "x"), "--no-progress"])
    assert "--degree does not apply to --set paper" in one_line(
        ["dataset", "--set", "paper", "--n", "1", "--N", "20", "--degree", "3",
         "--out", str(tmp_path / "y"), "--no-progress"])
    (tmp_path / "file").write_text("not a directory")
    assert "is a file, not a folder" in one_line(  # checked before any work
        ["dataset", "--set", "theorem", "--n", "1", "--N", str(N),
         "--out", str(tmp_path / "file"), "--no-progress"])
    p = _parser()
    with pytest.raises(SystemExit):
        p.parse_args(["dataset", "--set", "theorem", "--n", "0", "--N", "20", "--out", "z"])
