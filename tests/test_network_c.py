"""The trained gain network as C: the CasADi graph and its compiled C equal the torch model in
float64, and ``hyperno codegen --model`` writes a library whose example gcc builds and runs."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hyperno import paper_2x2_plant  # noqa: E402
from hyperno.cli import main  # noqa: E402
from hyperno.learn._deeponet import GainNetConfig, PaperNetConfig  # noqa: E402
from hyperno.learn._export import (  # noqa: E402
    ExportError,
    multiply_adds,
    network_gain_function,
    torch_gains64,
)
from hyperno.learn._train import Trainer, TrainOptions, sample_paper_family, train  # noqa: E402
from hyperno.symbolic import compile_functions  # noqa: E402

N = 20
pytestmark = pytest.mark.usefixtures("one_torch_thread")

# every activation, both trunks, with and without the input projection (kept explicit when it
# saves multiply-adds, folded into the first layer otherwise), factored and folded readouts
CONFIGS = {
    "silu-pod": dict(width=16, depth=2, activation="silu"),
    "relu-modes": dict(width=16, depth=1, activation="relu", input_modes=6, n_basis=4),
    "tanh-mlp": dict(width=8, depth=2, activation="tanh", trunk="mlp", n_basis=4),
    "gelu-folded-modes": dict(width=4, depth=1, activation="gelu", input_modes=40),
}


@pytest.fixture(scope="module")
def data():
    return sample_paper_family(120, N, rng=np.random.default_rng(0))


@pytest.fixture(scope="module")
def models(data):
    torch.set_num_threads(1)
    return {k: train(config=GainNetConfig(N=N, **kw), data=data,
                     options=TrainOptions(epochs=3, seed=1), progress=False).model
            for k, kw in CONFIGS.items()}


def _inputs(data, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Training inputs, perturbed (in and well out of the training ranges)."""
    rng = np.random.default_rng(seed)
    c = data.c[:n] + rng.standard_normal((n, 4, N + 1)) * rng.choice([0.01, 0.3, 2.0], n)[:, None,
                                                                                            None]
    return c, data.r[:n] + 2.0 * rng.standard_normal(n)


def _call(f, c: np.ndarray, r: float) -> np.ndarray:
    return np.concatenate([np.asarray(v).ravel() for v in f(*list(c), r)])


def test_compiled_network_equals_torch_float64(models, data) -> None:
    funcs = {k: network_gain_function(m, name=f"net_{k.replace('-', '_')}")
             for k, m in models.items()}
    loaded, lib = compile_functions(list(funcs.values()), "hyperno_net_test")
    c, r = _inputs(data, 12, seed=2)
    for k, m in models.items():
        ref = torch_gains64(m, c, r).reshape(len(r), -1)
        f32 = m.gains(torch.as_tensor(c, dtype=torch.float32),
                      torch.as_tensor(r, dtype=torch.float32)).detach().double().numpy()
        scale = np.abs(ref).max()
        for b in range(len(r)):
            graph = _call(funcs[k], c[b], r[b])
            out = _call(loaded[funcs[k].name()], c[b], r[b])
            # the bar, and float64 round-off (a float32 shortcut anywhere, for example
            # the readout's products of float32 weights, gives ~1e-7 relative and fails here)
            assert np.abs(out - ref[b]).max() <= 1e-6, k
            assert np.abs(out - ref[b]).max() <= 1e-11 * scale, k
            assert np.abs(graph - ref[b]).max() <= 1e-11 * scale, k
        # and the float32 torch model the provider runs is the same function to float32 digits
        assert np.abs(f32.reshape(len(r), -1) - ref).max() <= 1e-4 * scale, k
    # the chosen forms: the 6-mode projection is kept (cheaper than folding), 40 modes folded
    n_in = 4 * (N + 1) + 1
    assert multiply_adds(models["relu-modes"]) < n_in * 16
    assert multiply_adds(models["gelu-folded-modes"]) <= n_in * 4 + 4 * 2 * (N + 1)


def test_paper_preset_is_refused(data) -> None:
    data12 = sample_paper_family(8, 12, rng=np.random.default_rng(0), full=True)
    t = Trainer(config=PaperNetConfig(N=12, channels=(2, 2), fc=(8, 8), trunk_widths=(8,)),
                data=data12, options=TrainOptions(epochs=1), progress=False)
    with pytest.raises(ExportError, match="'paper'"):
        network_gain_function(t.model)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_codegen_model_cli_builds_and_matches(tmp_path: Path, data, capsys) -> None:
    t = train(config=GainNetConfig(N=N, **CONFIGS["silu-pod"]), data=data,
              options=TrainOptions(epochs=2), progress=False)
    ck = tmp_path / "gain.pt"
    t.save(ck)
    out = tmp_path / "c"
    assert main(["codegen", "--model", str(ck), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "multiply-adds per call" in printed and "hyperno_net.c" in printed
    exe = out / "example"
    subprocess.run(["gcc", "-O2", *map(str, sorted(out.glob("*.c"))), "-lm", "-o", str(exe)],
                   check=True, capture_output=True)
    rows = np.loadtxt(subprocess.run([str(exe)], check=True, capture_output=True,
                                     text=True).stdout.splitlines())
    x = np.arange(N + 1) / N
    ref = torch_gains64(t.model, paper_2x2_plant().sample(x)[None], np.array([4.0]))[0]
    np.testing.assert_allclose(rows[:, 0], x, atol=1e-15)
    assert np.abs(rows[:, 1:].T - ref).max() <= 1e-9 * np.abs(ref).max()
    timed = subprocess.run([str(exe), "time"], check=True, capture_output=True, text=True).stdout
    assert float(timed.split()[0]) > 0


def test_codegen_model_bad_input(tmp_path: Path, data, capsys) -> None:
    missing = tmp_path / "nope.pt"
    assert main(["codegen", "--model", str(missing), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "does not exist" in err and len(err.splitlines()) == 1
    data12 = sample_paper_family(8, 12, rng=np.random.default_rng(0), full=True)
    paper = tmp_path / "paper.pt"
    Trainer(config=PaperNetConfig(N=12, channels=(2, 2), fc=(8, 8), trunk_widths=(8,)),
            data=data12, options=TrainOptions(epochs=1), progress=False).save(paper)
    assert main(["codegen", "--model", str(paper), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "'paper'" in err and len(err.splitlines()) == 1
    t = Trainer(config=GainNetConfig(N=N, width=4, depth=1), data=data,
                options=TrainOptions(epochs=1), progress=False)
    gain = tmp_path / "gain.pt"
    t.save(gain)
    assert main(["codegen", "--model", str(gain), "--N", "50", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--N cannot be combined with --model" in err and str(gain) in err
