"""The loop set (issue 18): exact adaptive runs of random plants from random initial states, its
held-out split by trajectory and by initial-state family, a tiny model trained on it, and the
provider's projection box and exact fallback for out-of-distribution estimates."""

import dataclasses

import numpy as np
import pytest

from hyperno import (
    SCENARIOS,
    AdaptiveBackstepping,
    ExactKernels,
    KernelSolver,
    paper_2x2_plant,
    simulate,
)
from hyperno.learn import (
    DatasetSpec,
    LoopSet,
    generate_dataset,
    holdout_split,
    load_dataset,
)
from hyperno.learn._sampling import random_smooth

N = 20
BAND = (4.0, 8.0)
# the loop set runs the compiled loop: compiling it (once per session cache) and the runs take
# about 40 s on the shared VM, so the tests on a generated set are marked slow; the split's
# logic is also tested on a synthetic set below (fast)
slow = pytest.mark.slow


@pytest.fixture(scope="module")
def loop_data(tmp_path_factory):
    gen = LoopSet(T=3.0, record_every=20, omega_range=(2.0, 10.0), sine_fraction=0.7)
    spec = DatasetSpec(generator=gen, n=14, N=N, seed=4, shard_size=5)
    out = generate_dataset(tmp_path_factory.mktemp("loop") / "set", spec, workers=1,
                           progress=False)
    return load_dataset(out)


@slow
def test_loop_set_records_the_runs_and_their_exact_gains(loop_data) -> None:
    d = loop_data
    assert d.meta["set"] == "loop" and np.unique(d.group).size == 14
    truth = d.meta["truth"]
    fams = {v["family"] for v in truth.values()}
    assert fams == {"sine", "smooth"}
    bounds = SCENARIOS["paper-2x2"]().adaptation
    # every estimate is inside the scenario's projection box (up to the clip's round-off)
    assert np.all(np.abs(d.c) <= np.array(bounds.c_bounds)[None, :, None] * (1 + 1e-12))
    assert np.all(np.abs(d.r) <= bounds.r_bound * (1 + 1e-12))
    # one group again, independently: the same plant, initial state and gains through the
    # numpy loop give the same estimates, and the stored gains are the exact solver's
    g = int(d.group[-1])
    sel = d.group == g
    tr = truth[g]
    rng = np.random.default_rng(np.random.SeedSequence(4, spawn_key=(g,)))
    gen = LoopSet(T=3.0, record_every=20, omega_range=(2.0, 10.0), sine_fraction=0.7)
    sigma, r = gen.draw(rng)
    assert np.allclose(sigma, tr["sigma"]) and r == pytest.approx(tr["r"])
    x = np.arange(N + 1) / N
    u0, m0, fam, omega, a_u, a_m = gen.initial_state(rng, x)
    assert ("sine", "smooth")[fam] == tr["family"] and omega == pytest.approx(tr["omega0"])
    solver = KernelSolver(1.0, 1.0, N)
    c_i = d.c[sel][5]
    ku, km = solver.gain(c_i, float(d.r[sel][5]))
    assert np.allclose(d.Ku1[sel][5], ku, rtol=0, atol=1e-12)
    assert np.allclose(d.Km1[sel][5], km, rtol=0, atol=1e-12)


@slow
def test_holdout_split_holds_out_trajectories_and_the_family(loop_data) -> None:
    d = loop_data
    truth = d.meta["truth"]
    parts = holdout_split(d, omega_band=BAND, test_fraction=0.25, seed=1)
    groups = {k: set(np.unique(p.group).tolist()) for k, p in parts.items()}
    # the three parts are whole trajectories, disjoint, and together the dataset
    assert not (groups["train"] & groups["test_family"])
    assert not (groups["train"] & groups["test_trajectories"])
    assert not (groups["test_family"] & groups["test_trajectories"])
    assert groups["train"] | groups["test_family"] | groups["test_trajectories"] == set(truth)
    assert sum(len(p) for p in parts.values()) == len(d)
    for k, p in parts.items():
        for g in groups[k]:
            assert np.sum(p.group == g) == np.sum(d.group == g)  # no trajectory cut
    in_band = {g for g, v in truth.items()
               if v["family"] == "sine" and BAND[0] <= v["omega0"] <= BAND[1]}
    assert in_band and groups["test_family"] == in_band
    # no training trajectory starts from the held-out family, and none shares a plant with a
    # test trajectory
    for g in groups["train"]:
        v = truth[g]
        assert not (v["family"] == "sine" and BAND[0] <= v["omega0"] <= BAND[1])
    train_plants = {tuple(truth[g]["sigma"]) + (truth[g]["r"],) for g in groups["train"]}
    for g in groups["test_family"] | groups["test_trajectories"]:
        assert tuple(truth[g]["sigma"]) + (truth[g]["r"],) not in train_plants
    assert groups["test_trajectories"]
    # the split is recorded, and differs from the whole dataset's hash
    assert parts["train"].meta["holdout"]["part"] == "train"
    assert parts["train"].meta["content_hash"] != d.meta["content_hash"]
    with pytest.raises(ValueError, match="test_fraction"):
        holdout_split(d, test_fraction=1.5)


@slow
def test_tiny_model_on_the_split(loop_data) -> None:
    """A tiny model trained on the training part: its held-out errors are measured on the
    held-out trajectories only (the trainer never saw them), and it fits its training data
    better than the held-out family."""
    torch = pytest.importorskip("torch")
    from hyperno.learn._deeponet import GainNetConfig
    from hyperno.learn._train import Trainer, TrainOptions, gain_errors

    torch.set_num_threads(1)
    parts = holdout_split(loop_data, omega_band=BAND, test_fraction=0.25, seed=1)
    t = Trainer(config=GainNetConfig(N=N, width=32, depth=2, n_basis=8), data=parts["train"],
                options=TrainOptions(epochs=30, batch_size=32, lr=3e-3, test_fraction=0.2),
                progress=False)
    seen = set(np.unique(t.train_data.group)) | set(np.unique(t.test_data.group))
    assert seen == set(np.unique(parts["train"].group))
    assert not seen & set(np.unique(parts["test_family"].group))
    t.fit()
    e_train = gain_errors(t.model, t.train_data, floor=t.floor)
    e_fam = gain_errors(t.model, parts["test_family"], floor=t.floor)
    assert np.all(np.isfinite(e_fam)) and np.median(e_train) < np.median(e_fam)


@slow
def test_train_cli_holds_out_the_family(loop_data, tmp_path, capsys) -> None:
    """``hyperno train --holdout-omega`` trains on the split's training part (its checkpoint
    records the split's hash, not the whole set's) and prints both held-out errors."""
    pytest.importorskip("torch")
    import re

    from hyperno.cli._main import main
    from hyperno.learn._train import load_checkpoint

    out = tmp_path / "m.pt"
    assert main(["train", "--data", loop_data.meta["path"], "--holdout-omega", *map(str, BAND),
                 "--epochs", "2", "--loss", "relative_lp", "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for part in ("test trajectories", "test family"):
        assert re.search(rf"held-out {part} \(\d+ runs\): relative gain error median \S+, "
                         r"max \S+", printed), printed
    ck = load_checkpoint(out)
    assert ck.dataset_hash.startswith("split:") and ck.options.loss == "relative_lp"
    # the scaled preset without its coarse prior, a given size
    out2 = tmp_path / "s.pt"
    assert main(["train", "--data", loop_data.meta["path"], "--holdout-omega", *map(str, BAND),
                 "--epochs", "1", "--preset", "scaled", "--no-prior", "--width", "16",
                 "--depth", "1", "--out", str(out2), "--no-progress"]) == 0
    cfg = load_checkpoint(out2).config
    assert cfg.coarse_N is None and (cfg.width, cfg.depth) == (16, 1)
    capsys.readouterr()
    assert main(["train", "--data", loop_data.meta["path"], "--no-prior", "--out",
                 str(tmp_path / "x.pt")]) == 2
    assert "--no-prior applies to --preset scaled only" in capsys.readouterr().err


def _wide_box_estimates(c_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Estimates of an exact adaptive run whose projection box is ``c_scale`` times the
    scenario's."""
    sc = SCENARIOS["paper-2x2"]()
    opts = dataclasses.replace(sc.adaptation,
                               c_bounds=tuple(c_scale * b for b in sc.adaptation.c_bounds))
    x = np.arange(N + 1) / N
    res = simulate(paper_2x2_plant(), AdaptiveBackstepping(options=opts), T=3.0, dt=sc.dt, N=N,
                   u0=np.sin(10 * np.pi * x), m0=x, record_every=20, backend="compiled")
    return res.c_hat, res.r_hat


@slow
def test_box_flags_a_wider_box_and_fallback_gives_the_exact_gains(loop_data) -> None:
    torch = pytest.importorskip("torch")
    from hyperno.learn import NetworkKernels
    from hyperno.learn._deeponet import GainNetConfig
    from hyperno.learn._train import Trainer, TrainOptions

    torch.set_num_threads(1)
    t = Trainer(config=GainNetConfig(N=N, width=16, depth=1, n_basis=8), data=loop_data,
                options=TrainOptions(epochs=1), progress=False)
    a = SCENARIOS["paper-2x2"]().adaptation
    box = (a.c_bounds, a.r_bound)
    solver = KernelSolver(1.0, 1.0, N)
    net = NetworkKernels(t.model, on_ood="fallback", box=box, margin=0.0,
                         fallback=ExactKernels(solver))
    # estimates of a run whose box is twice as wide leave the training box
    c_w, r_w = _wide_box_estimates(2.0)
    assert (np.abs(c_w).max(axis=(0, 2)) > 1.2 * np.array(a.c_bounds)).any()  # it uses the box
    outside = [k for k in range(len(r_w))
               if (np.abs(c_w[k]) > np.array(a.c_bounds)[:, None]).any()]
    assert outside
    for k in outside:
        assert net.is_out_of_distribution(c_w[k], float(r_w[k]))
        gu, gm = net.gains(c_w[k], float(r_w[k]))
        eu, em = solver.gain(c_w[k], float(r_w[k]))
        assert np.array_equal(gu, eu) and np.array_equal(gm, em)  # the exact gains
    assert net.ood_count == net.fallback_count == len(outside) == net.calls
    # a box check alone (statistics widened far) still flags them
    wide_margin = NetworkKernels(t.model, on_ood="count", box=box, margin=100.0)
    assert all(wide_margin.is_out_of_distribution(c_w[k], float(r_w[k])) for k in outside)
    no_box = NetworkKernels(t.model, on_ood="count", margin=100.0)
    assert not any(no_box.is_out_of_distribution(c_w[k], float(r_w[k])) for k in outside)
    # a training sample is in distribution: the network's own gains, not the exact ones
    k = len(loop_data) // 2
    c, r = loop_data.c[k], float(loop_data.r[k])
    assert not net.is_out_of_distribution(c, r)
    gu, _ = net.gains(c, r)
    assert net.fallback_count == len(outside) and not np.array_equal(gu, loop_data.Ku1[k])
    with pytest.raises(ValueError, match="box"):
        NetworkKernels(t.model, box=(a.c_bounds,))
    with pytest.raises(TypeError, match="gains"):
        NetworkKernels(t.model, on_ood="fallback", fallback=object())


def test_random_smooth_is_bounded_and_loop_set_validates() -> None:
    x = np.linspace(0.0, 1.0, 1001)
    f = random_smooth(np.random.default_rng(0), x, modes=8, decay=1.0)
    assert np.max(np.abs(f)) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="omega_range"):
        LoopSet(omega_range=(3.0, 1.0))
    with pytest.raises(ValueError, match="gain_jitter"):
        LoopSet(gain_jitter=0.5)
    with pytest.raises(ValueError, match="sine_fraction"):
        LoopSet(sine_fraction=2.0)


def test_holdout_split_on_a_synthetic_set() -> None:
    """The split's rules on a hand-made set of 6 trajectories (3 samples each)."""
    from hyperno.learn import KernelData

    fam = [("sine", 2.0), ("sine", 5.0), ("smooth", 0.0), ("sine", 7.5), ("sine", 11.0),
           ("smooth", 0.0)]
    truth = {g: {"sigma": [4.0, 0.9, 20.0 + g, 10.0], "r": 2.0 + 0.5 * g, "family": f,
                 "omega0": w} for g, (f, w) in enumerate(fam)}
    group = np.repeat(np.arange(6), 3)
    n = group.size
    d = KernelData(x=np.arange(N + 1) / N, lam=1.0, mu=1.0, c=np.zeros((n, 4, N + 1)),
                   r=np.arange(n, dtype=float), Ku1=np.zeros((n, N + 1)),
                   Km1=np.zeros((n, N + 1)), group=group,
                   meta={"truth": truth, "content_hash": "abc"})
    parts = holdout_split(d, omega_band=(4.0, 8.0), test_fraction=0.25, seed=0)
    fam_groups = set(np.unique(parts["test_family"].group).tolist())
    assert fam_groups == {1, 3}
    traj = set(np.unique(parts["test_trajectories"].group).tolist())
    train = set(np.unique(parts["train"].group).tolist())
    assert len(traj) == 1 and traj <= {0, 2, 4, 5} and train == {0, 2, 4, 5} - traj
    # a plant band joins the held-out part: r = 4.5 is group 5
    parts = holdout_split(d, omega_band=(4.0, 8.0), r_band=(4.4, 4.6), test_fraction=0.25)
    assert set(np.unique(parts["test_family"].group).tolist()) == {1, 3, 5}
    with pytest.raises(ValueError, match="loop set"):
        holdout_split(dataclasses.replace(d, meta={}))
    with pytest.raises(ValueError, match="held-out family"):
        holdout_split(d, omega_band=(20.0, 30.0))


@pytest.mark.parametrize("growth", [True, False])
def test_scaled_without_prior_fast_path_is_the_model(growth: bool) -> None:
    """The provider's folded evaluation of a ``scaled`` model without a coarse prior (growth
    features in the first layer, shape and log-norm heads in one matrix) against the model's
    own forward, on perturbed weights (so every head matters)."""
    torch = pytest.importorskip("torch")
    from hyperno.learn import NetworkKernels, build_model, fit_statistics, make_config
    from hyperno.learn._train import sample_paper_family

    torch.set_num_threads(1)
    data = sample_paper_family(60, N, rng=np.random.default_rng(0))
    cfg = make_config("scaled", N=N, width=32, depth=2, coarse_N=None, growth_features=growth)
    m = build_model(cfg, fit_statistics(cfg, data))
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    m.eval()
    net = NetworkKernels(m, on_ood="count")
    assert net._scaled is not None
    with torch.no_grad():
        ref = m.gains(torch.as_tensor(data.c, dtype=torch.float32),
                      torch.as_tensor(data.r, dtype=torch.float32)).double().numpy()
    for k in range(len(data)):
        gu, gm = net.gains(data.c[k], data.r[k])
        scale = np.abs(ref[k]).max()
        assert np.abs(gu - ref[k, 0]).max() <= 1e-4 * scale
        assert np.abs(gm - ref[k, 1]).max() <= 1e-4 * scale
    # with a coarse prior there is no fast path (the prior is a solve per call)
    prior = build_model(make_config("scaled", N=N, width=8, depth=1, coarse_N=10),
                        fit_statistics(make_config("scaled", N=N, width=8, depth=1,
                                                   coarse_N=10), data))
    assert NetworkKernels(prior, on_ood="count")._scaled is None


def test_the_shipped_loop_model() -> None:
    """``learn/pretrained/paper-2x2-loop``: the metadata the pretrained loader reads, the
    checksum, and the accuracy on a run it never saw (a held-out-band initial state
    sin(6 pi x) of a new plant), against the exact gains of that run's estimates."""
    torch = pytest.importorskip("torch")
    import hashlib
    import json
    from pathlib import Path

    import hyperno.learn as learn
    from hyperno.learn import NetworkKernels
    from hyperno.learn._train import load_checkpoint

    torch.set_num_threads(1)
    folder = Path(learn.__file__).parent / "pretrained"
    meta = json.loads((folder / "paper-2x2-loop.json").read_text())
    for key in ("name", "file", "sha256", "N", "preset", "description", "scenario", "dataset",
                "train_command", "accuracy", "created"):
        assert key in meta
    pt = folder / meta["file"]
    assert meta["name"] == "paper-2x2-loop" and pt.stat().st_size < 2**20
    assert hashlib.sha256(pt.read_bytes()).hexdigest() == meta["sha256"]
    assert meta["dataset"]["set"] == "loop"
    # each step a hyperno command or one of this repository's benchmark scripts
    assert all(c.startswith(("hyperno ", "python benchmarks/")) for c in meta["train_command"])
    ck = load_checkpoint(pt, N=N, check_version=False)
    assert ck.config.preset == meta["preset"] == "scaled" and ck.config.coarse_N is None
    sc = SCENARIOS["paper-2x2"]()
    a = sc.adaptation
    net = NetworkKernels(ck.model, on_ood="count", box=(a.c_bounds, a.r_bound))
    x = np.arange(N + 1) / N
    plant = paper_2x2_plant((4.3, 0.82, 20.7, 10.6), 3.1)
    res = simulate(plant, AdaptiveBackstepping(options=a), T=8.0, dt=sc.dt, N=N,
                   u0=np.sin(6 * np.pi * x), m0=x, record_every=20)
    solver = KernelSolver(1.0, 1.0, N)
    err = []
    for c, r in zip(res.c_hat[res.t >= 2.0], res.r_hat[res.t >= 2.0], strict=True):
        ku, km = net.gains(c, float(r))
        eu, em = solver.gain(c, float(r))
        ref = np.concatenate([eu, em])
        err.append(np.linalg.norm(np.concatenate([ku, km]) - ref) / np.linalg.norm(ref))
    assert net.ood_count == 0
    # measured on 254 held-out-band runs: median 9.6e-4 and max 2.3e-2 after t = 2 s
    assert np.median(err) < 5e-3 and max(err) < 0.1, (np.median(err), max(err))
