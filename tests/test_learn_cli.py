"""The learning pipeline end to end through the command line, in a tiny configuration:
``hyperno dataset`` (the paper's way: adaptive-loop trajectories) -> ``hyperno train`` -> the
checkpoint as the kernel provider of the adaptive loop."""

from pathlib import Path

import numpy as np
import pytest

from hyperno import SCENARIOS, AdaptiveBackstepping, paper_2x2_plant, simulate
from hyperno._cli import main

pytest.importorskip("torch")


def test_dataset_train_and_loop(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from hyperno.learn import NetworkKernels, load_checkpoint, load_dataset

    ds, ckpt = tmp_path / "ds", tmp_path / "gain.pt"
    assert main(["dataset", "--set", "paper", "--n", "4", "--N", "20", "--out", str(ds),
                 "--workers", "1", "--T", "4", "--seed", "3"]) == 0
    data = load_dataset(ds)
    assert len(np.unique(data.group)) == 4 and data.N == 20
    assert main(["train", "--data", str(ds), "--preset", "gain", "--out", str(ckpt),
                 "--epochs", "40", "--seed", "0", "--no-progress"]) == 0
    assert "test relative L2" in capsys.readouterr().out
    ck = load_checkpoint(ckpt, N=20)
    assert ck.dataset_hash == data.meta["content_hash"]
    test = ck.history["test"]
    # the loss falls: the held-out trajectory's error at the end is well below the first epoch's
    assert test[-1] < 0.5 * test[0], test

    # the network in the loop, with the scenario's options (every estimate adapted, as in the
    # dataset): bounded, and close to the exact-kernel loop through the transient (zero gains,
    # or a network that had not learned, leave the open-loop-unstable plant to grow)
    opts = SCENARIOS["paper-2x2"]().adaptation
    provider = NetworkKernels.from_checkpoint(ckpt, N=20, on_ood="count")
    kw = dict(T=3.0, dt=0.005, N=20, u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x)
    net = simulate(paper_2x2_plant(), AdaptiveBackstepping(provider=provider, options=opts),
                   **kw).norm()
    exact = simulate(paper_2x2_plant(), AdaptiveBackstepping(options=opts), **kw).norm()
    assert np.all(np.isfinite(net)) and net.max() < 2 * exact.max()
    assert net[-1] < 3 * exact[-1]
    assert provider.calls == 601 and provider.ood_count < provider.calls
