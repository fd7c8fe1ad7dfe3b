"""The learning pipeline end to end through the command line, in a tiny configuration:
``hyperno dataset`` (the paper's way: adaptive-loop trajectories) -> ``hyperno train`` ->
``hyperno simulate --controller adaptive-no --model CKPT`` -> ``hyperno codegen --model CKPT``
-> gcc, on one checkpoint (issue 10, "Done means"); and the checkpoint as the kernel provider
of the library's adaptive loop."""

import contextlib
import io
import re
import shutil
import subprocess

import numpy as np
import pytest

from hyperno import SCENARIOS, AdaptiveBackstepping, paper_2x2_plant, simulate
from hyperno.cli import main

torch = pytest.importorskip("torch")

# the random inputs of the C-against-torch check (training inputs perturbed, in and well out of
# the training ranges) and the call of a CasADi Function on them: the sibling test's helpers
from test_network_c import _call, _inputs  # noqa: E402

N = 20
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """``hyperno dataset`` -> ``hyperno train`` through the CLI: the files and the output."""
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("learn_cli")
    ds, ckpt = tmp / "ds", tmp / "gain.pt"
    assert main(["dataset", "--set", "paper", "--n", "4", "--N", str(N), "--out", str(ds),
                 "--workers", "1", "--T", "4", "--seed", "3"]) == 0
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert main(["train", "--data", str(ds), "--preset", "gain", "--out", str(ckpt),
                     "--epochs", "40", "--seed", "0", "--no-progress"]) == 0
    return {"tmp": tmp, "ds": ds, "ckpt": ckpt, "train_out": printed.getvalue()}


def test_dataset_and_train(pipeline: dict) -> None:
    from hyperno.learn import load_checkpoint, load_dataset

    data = load_dataset(pipeline["ds"])
    assert len(np.unique(data.group)) == 4 and data.N == N
    ck = load_checkpoint(pipeline["ckpt"], N=N)
    assert ck.dataset_hash == data.meta["content_hash"]
    test = ck.history["test"]
    # the loss falls: the held-out trajectory's error at the end is well below the first epoch's
    assert test[-1] < 0.5 * test[0], test
    assert "test relative L2" in pipeline["train_out"]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_simulate_and_codegen_cli_on_the_checkpoint(pipeline: dict,
                                                    capsys: pytest.CaptureFixture) -> None:
    """The same checkpoint through ``hyperno simulate`` (short T) and ``hyperno codegen``: the
    network's loop stays bounded beside the exact loop, and gcc's build of the written C equals
    the torch model to 1e-6 on random inputs."""
    import casadi as ca

    from hyperno.learn import load_checkpoint, load_dataset
    from hyperno.learn._export import torch_gains64

    ckpt, tmp = pipeline["ckpt"], pipeline["tmp"]
    capsys.readouterr()
    # exit 0: neither loop hit the driver's blow-up limit (that exits non-zero)
    assert main(["simulate", "--scenario", "paper-2x2", "--controller", "adaptive-no",
                 "--model", str(ckpt), "--N", str(N), "--T", "3"]) == 0
    printed = capsys.readouterr().out
    norms = {k: (float(a), float(b)) for k, a, b in re.findall(
        r"(\S+): \|\|\(u, m\)\|\| (\S+) at t = 0 -> (\S+) at t = 3 s", printed)}
    assert set(norms) == {"adaptive", "adaptive-no"}, printed
    assert all(np.isfinite(v).all() for v in norms.values()), printed
    # bounded, and near the exact-kernel loop (zero gains leave the unstable plant to grow)
    assert norms["adaptive-no"][1] < 3 * norms["adaptive"][1] + 1e-3, printed
    m = re.search(r"(\d+) of (\d+) gain evaluations out of distribution", printed)
    assert m and int(m[2]) == 601 and int(m[1]) < int(m[2]), printed

    out = tmp / "c"
    assert main(["codegen", "--model", str(ckpt), "--out", str(out)]) == 0
    assert "multiply-adds per call" in capsys.readouterr().out
    model = load_checkpoint(ckpt).model
    # gcc builds the example the command wrote (its library compiled once, position
    # independent, for the example and for a shared object); the example prints the paper
    # plant's gains
    def gcc(*args: str) -> None:
        subprocess.run(["gcc", "-O2", *args], check=True, capture_output=True)

    obj, exe, so = out / "hyperno_net.o", out / "example", out / "libhyperno_net.so"
    gcc("-fPIC", "-c", str(out / "hyperno_net.c"), "-o", str(obj))
    gcc(str(out / "example.c"), str(obj), "-lm", "-o", str(exe))
    rows = np.loadtxt(subprocess.run([str(exe)], check=True, capture_output=True,
                                     text=True).stdout.splitlines())
    x = np.arange(N + 1) / N
    ref = torch_gains64(model, paper_2x2_plant().sample(x)[None], np.array([4.0]))[0]
    np.testing.assert_allclose(rows[:, 0], x, atol=1e-15)
    assert np.abs(rows[:, 1:].T - ref).max() <= 1e-6
    # and the written library itself, built by gcc as a shared object, on random inputs
    gcc("-shared", str(obj), "-lm", "-o", str(so))
    f = ca.external("hyperno_net_gain", str(so))
    c, r = _inputs(load_dataset(pipeline["ds"]), 12, seed=5)
    ref = torch_gains64(model, c, r).reshape(len(r), -1)
    got = np.stack([_call(f, c[b], r[b]) for b in range(len(r))])
    assert np.abs(got - ref).max() <= 1e-6, np.abs(got - ref).max()


def test_checkpoint_in_the_library_loop(pipeline: dict) -> None:
    from hyperno.learn import NetworkKernels

    # the network in the loop, with the scenario's options (every estimate adapted, as in the
    # dataset): bounded, and close to the exact-kernel loop through the transient (zero gains,
    # or a network that had not learned, leave the open-loop-unstable plant to grow)
    opts = SCENARIOS["paper-2x2"]().adaptation
    provider = NetworkKernels.from_checkpoint(pipeline["ckpt"], N=N, on_ood="count")
    kw = dict(T=3.0, dt=0.005, N=N, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    net = simulate(paper_2x2_plant(), AdaptiveBackstepping(provider=provider, options=opts),
                   **kw).norm()
    exact = simulate(paper_2x2_plant(), AdaptiveBackstepping(options=opts), **kw).norm()
    assert np.all(np.isfinite(net)) and net.max() < 2 * exact.max()
    assert net[-1] < 3 * exact[-1]
    assert provider.calls == 601 and provider.ood_count < provider.calls
