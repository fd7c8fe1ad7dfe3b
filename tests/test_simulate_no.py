"""``hyperno simulate --controller adaptive-no --model CKPT``: the network's adaptive loop beside
the exact-kernel loop, its figures, the printed OOD count and gain error, and one-line errors for
a bad checkpoint or a bad combination of options."""

import re
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno import (  # noqa: E402
    SCENARIOS,
    AdaptiveBackstepping,
    KernelSolver,
    simulate_arz,
)
from hyperno.cli import main  # noqa: E402
from hyperno.learn._deeponet import GainNetConfig  # noqa: E402
from hyperno.learn._train import (  # noqa: E402
    TrainOptions,
    sample_paper_trajectories,
    train,
)

N = 20
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """A gain model of the paper family's adaptive trajectories at N = 20 (as the dataset ->
    train CLI test trains it)."""
    torch.set_num_threads(1)
    data = sample_paper_trajectories(4, N, rng=np.random.default_rng(3), T=4.0)
    path = tmp_path_factory.mktemp("no") / "gain.pt"
    train(config=GainNetConfig(N=N), data=data, options=TrainOptions(epochs=40, seed=0),
          out=path, progress=False)
    return path


def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for s in needles:
        assert s in err, err
    return err


def test_simulate_adaptive_no_2x2(ckpt: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "figs"
    assert main(["simulate", "--scenario", "paper-2x2", "--controller", "adaptive-no",
                 "--model", str(ckpt), "--N", str(N), "--T", "3", "--plot", str(out)]) == 0
    cap = capsys.readouterr()
    printed = cap.out
    norms = dict(re.findall(r"(\S+): \|\|\(u, m\)\|\| \S+ at t = 0 -> (\S+) at t = 3 s", printed))
    assert set(norms) == {"adaptive", "adaptive-no"}, printed
    # the network's loop stays bounded and near the exact loop (zero gains blow up here)
    assert float(norms["adaptive-no"]) < 3 * float(norms["adaptive"]) + 1e-3
    m = re.search(r"(\d+) of (\d+) gain evaluations out of distribution; gain error along its "
                  r"run: max relative (\S+)", printed)
    assert m, printed
    ood, calls, rel = int(m[1]), int(m[2]), float(m[3])
    assert calls == 601 and 0 <= ood <= calls
    # out-of-distribution inputs are warned about on stderr, and only then
    assert ("outside the model's training distribution" in cap.err) == (ood > 0), cap.err
    assert 0 < rel < np.inf  # its value: test_gain_error_is_the_exact_gains_of_the_estimates
    names = sorted(f.name for f in out.iterdir())
    assert names == [f"paper-2x2_adaptive-no_{k}.png" for k in ("estimates", "kernels", "states")]
    assert all(f.stat().st_size > 20_000 for f in out.iterdir())


def test_gain_error_is_the_exact_gains_of_the_estimates(ckpt: Path) -> None:
    """The printed gain error against an independent evaluation: the exact solver at the
    recorded estimates of the network's run, and the network itself at those estimates."""
    from hyperno import AdaptiveBackstepping, ExactKernels, simulate
    from hyperno.cli._simulate_no import gain_errors_along
    from hyperno.learn import NetworkKernels

    sc = SCENARIOS["paper-2x2"]()
    net = NetworkKernels.from_checkpoint(ckpt, N=N, on_ood="count")
    res = simulate(sc.plant, AdaptiveBackstepping(provider=net, options=sc.adaptation), T=1.0,
                   dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0, record_every=20)
    e = gain_errors_along(res, net, ExactKernels.for_grid(1.0, 1.0, N))
    solver = KernelSolver(1.0, 1.0, N)
    k = len(res.t) - 1
    eu, em = solver.gain(res.c_hat[k], res.r_hat[k])
    nu, nm = net.gains(res.c_hat[k], res.r_hat[k])
    np.testing.assert_allclose(res.Ku1[k], nu, rtol=1e-6, atol=1e-9)  # the gains it used
    want = np.linalg.norm(np.concatenate([nu - eu, nm - em])) / np.linalg.norm(
        np.concatenate([eu, em]))
    assert e["rel"][k] == pytest.approx(want, rel=1e-6)
    assert e["rel"].shape == res.t.shape and np.all(e["rel"] >= 0)


@pytest.mark.slow
def test_simulate_adaptive_no_arz(tmp_path: Path, capsys) -> None:
    """An ARZ gain model (direct draws of c(x) = -exp(-x/(tau v*))/tau, tau in [40, 80] s, and
    the estimates along one exact adaptive run, at the ARZ speeds) in the ARZ loop: rho, v and
    c-hat figures, a bounded loop and a small gain error along it."""
    from hyperno.learn import KernelData

    sc = SCENARIOS["paper-arz"]()
    plant = sc.arz.to_plant2x2()
    solver = KernelSolver(plant.lam, plant.mu, N)
    x = solver.x
    rng = np.random.default_rng(0)
    taus = rng.uniform(40.0, 80.0, 300)
    c = np.zeros((len(taus), 4, N + 1))
    c[:, 2] = np.array([sc.arz.c(sc.arz.length * x, t) for t in taus])
    # and the estimates along the exact adaptive loop itself (the paper's way: what the
    # network will be fed), from the scenario's own scheme
    run = simulate_arz(sc.arz, AdaptiveBackstepping(options=sc.adaptation), T=60.0, dt=sc.dt,
                       N=N, rho0=sc.rho0, v0=sc.v0, fv_scheme=sc.fv_scheme).loop
    c = np.concatenate([c, run.c_hat])
    r = np.concatenate([np.full(len(taus), plant.r), run.r_hat])
    gains = [solver.gain(ci, ri) for ci, ri in zip(c, r, strict=True)]
    data = KernelData(x=x, lam=plant.lam, mu=plant.mu, c=c, r=r,
                      Ku1=np.array([g[0] for g in gains]), Km1=np.array([g[1] for g in gains]),
                      group=np.concatenate([np.arange(len(taus)),
                                            np.full(run.t.size, len(taus))]),
                      meta={"generator": "test: ARZ tau draws and one exact adaptive run"})
    ck = tmp_path / "arz.pt"
    train(config=GainNetConfig(N=N, width=32, depth=2, n_basis=8), data=data,
          options=TrainOptions(epochs=30, batch_size=32, lr=1e-2, lr_final=1e-4), out=ck,
          progress=False)
    out = tmp_path / "figs"
    assert main(["simulate", "--scenario", "paper-arz", "--controller", "adaptive-no",
                 "--model", str(ck), "--N", str(N), "--T", "60", "--plot", str(out)]) == 0
    printed = capsys.readouterr().out
    dev = {a: float(d) for a, d in re.findall(
        r"(\S+): deviation from \(rho\*, v\*\) \S+ at t = 0 -> (\S+)", printed)}
    assert set(dev) == {"adaptive", "adaptive-no"}, printed
    assert dev["adaptive-no"] < 1.5 * dev["adaptive"] + 1e-4
    m = re.search(r"max relative (\S+)", printed)
    assert m and float(m[1]) < 0.2, printed
    assert sorted(f.name for f in out.iterdir()) == [
        f"paper-arz_adaptive-no_{k}.png" for k in ("estimates", "kernels", "states")]


def test_bad_model_input(ckpt: Path, tmp_path: Path, capsys) -> None:
    base = ["simulate", "--scenario", "paper-2x2", "--T", "0.01"]
    # adaptive-no without --model, --model with another controller
    assert main([*base, "--controller", "adaptive-no"]) == 2
    _one_line_error(capsys, "--controller adaptive-no needs --model")
    assert main([*base, "--controller", "adaptive", "--model", str(ckpt)]) == 2
    _one_line_error(capsys, str(ckpt), "--controller adaptive does not use it")
    # a missing file
    missing = tmp_path / "none.pt"
    assert main([*base, "--controller", "adaptive-no", "--model", str(missing)]) == 2
    _one_line_error(capsys, str(missing), "does not exist")
    # a truncated (corrupt) checkpoint
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(ckpt.read_bytes()[:2000])
    assert main([*base, "--controller", "adaptive-no", "--model", str(bad)]) == 2
    _one_line_error(capsys, str(bad), "truncated or not a checkpoint")
    # another grid: the scenario's N = 80 against the model's 20
    assert main([*base, "--controller", "adaptive-no", "--model", str(ckpt)]) == 2
    _one_line_error(capsys, str(ckpt), "N = 20", "N = 80", "--N 20")
    # another plant: the 2x2 model in the ARZ loop (other transport speeds)
    # (checked before the grid: no '--N' advice that would then fail on the plant)
    assert main(["simulate", "--scenario", "paper-arz", "--T", "1",
                 "--controller", "adaptive-no", "--model", str(ckpt)]) == 2
    _one_line_error(capsys, str(ckpt), "lam = 1", "paper-arz")
    # another hyperno version
    ck = torch.load(ckpt, weights_only=True)
    ck["package_version"] = "0.0.1"
    old = tmp_path / "old.pt"
    torch.save(ck, old)
    assert main([*base, "--N", str(N), "--controller", "adaptive-no", "--model", str(old)]) == 2
    _one_line_error(capsys, str(old), "hyperno 0.0.1")


def test_simulate_adaptive_no_blowup_plots_the_partial_run(ckpt: Path, tmp_path: Path, capsys,
                                                           monkeypatch) -> None:
    """A network loop that blows up (its gains scaled by -40: the boundary feedback then
    amplifies) stops at the blow-up limit; the CLI still writes the three figures of the
    partial run against the exact loop and exits 1 (it crashed on the broadcast of the two
    runs' different lengths before)."""
    from hyperno.learn._provider import NetworkKernels

    gains = NetworkKernels.gains

    def amplified(self, c, r):
        ku, km = gains(self, c, r)
        return -40.0 * ku, -40.0 * km

    monkeypatch.setattr(NetworkKernels, "gains", amplified)
    out = tmp_path / "figs"
    rc = main(["simulate", "--scenario", "paper-2x2", "--controller", "adaptive-no",
               "--model", str(ckpt), "--N", str(N), "--T", "1", "--plot", str(out)])
    cap = capsys.readouterr()
    assert rc == 1, cap.out + cap.err
    m = re.search(r"adaptive-no: \|\|\(u, m\)\|\| \S+ at t = 0 -> (\S+) at t = (\S+) s", cap.out)
    assert m and float(m[2]) < 1.0 and float(m[1]) > 1e3, cap.out  # it stopped early, growing
    assert "blew up" in cap.err
    names = sorted(f.name for f in out.iterdir())
    assert names == [f"paper-2x2_adaptive-no_{k}.png" for k in ("estimates", "kernels", "states")]


def test_compare_figure_uses_the_common_times() -> None:
    """The difference panels of a partial run cover the times both runs reached."""
    import dataclasses

    from hyperno import simulate
    from hyperno.cli._simulate_no import common_samples, states_2x2_compare_figure

    sc = SCENARIOS["paper-2x2"]()
    full = simulate(sc.plant, AdaptiveBackstepping(options=sc.adaptation), T=0.5, dt=sc.dt, N=N,
                    u0=sc.u0, m0=sc.m0, record_every=10)
    part = dataclasses.replace(full, t=full.t[:4], u=full.u[:4], m=full.m[:4], U=full.U[:4])
    assert common_samples(full, part) == common_samples(part, full) == 4
    fig = states_2x2_compare_figure(full, part, title="t")
    assert "blew up at t = 0.15 s" in fig._suptitle.get_text()
    shifted = dataclasses.replace(part, t=part.t + 1e-3)
    with pytest.raises(ValueError, match="same times"):
        common_samples(full, shifted)


def test_simulate_adaptive_no_fallback_counts_the_exact_steps(ckpt: Path, capsys,
                                                              monkeypatch) -> None:
    """``--on-ood fallback``: every out-of-distribution evaluation uses the exact gains, and the
    CLI says how many; with every input flagged, the network's loop is the exact loop."""
    from hyperno.learn._provider import NetworkKernels

    monkeypatch.setattr(NetworkKernels, "is_out_of_distribution", lambda self, c, r: True)
    assert main(["simulate", "--scenario", "paper-2x2", "--controller", "adaptive-no",
                 "--model", str(ckpt), "--N", str(N), "--T", "1", "--on-ood",
                 "fallback"]) == 0
    printed = capsys.readouterr().out
    m = re.search(r"(\d+) of (\d+) gain evaluations out of distribution \((\d+) of them used "
                  r"the exact gains instead\); gain error along its run: max relative (\S+)",
                  printed)
    assert m, printed
    assert int(m[1]) == int(m[2]) == int(m[3]) == 201
    assert float(m[4]) == 0.0  # the exact gains at every step
    norms = dict(re.findall(r"(\S+): \|\|\(u, m\)\|\| \S+ at t = 0 -> (\S+) at t = 1 s", printed))
    assert norms["adaptive"] == norms["adaptive-no"]
    assert main(["simulate", "--scenario", "paper-2x2", "--on-ood", "fallback"]) == 2
    assert "--on-ood fallback is for --controller adaptive-no" in capsys.readouterr().err
