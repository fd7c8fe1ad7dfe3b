"""MonitoredKernels: a deliberately bad gain provider is caught and replaced by the exact gains,
so the adaptive loop converges as with the exact gains; a good one is left alone."""

from __future__ import annotations

import numpy as np
import pytest

import hyperno
from hyperno.verify import MonitoredKernels

N = 20
SC = hyperno.SCENARIOS["paper-2x2"]()


class Offset:
    """Exact gains plus a fixed error of norm ``size`` (||e||^2 = dx sum e^2)."""

    def __init__(self, size: float) -> None:
        self.N = N
        self.exact = hyperno.ExactKernels.for_grid(1.0, 1.0, N)
        e = np.cos(np.arange(2 * N + 2) * 0.7)
        self.e = size * e / np.sqrt(np.sum(e ** 2) / N)

    def gains(self, c, r):
        k = np.concatenate(self.exact.gains(c, r)) + self.e
        return k[:N + 1], k[N + 1:]


def _final_norm(provider, T=8.0):
    ctrl = hyperno.AdaptiveBackstepping(provider=provider, options=SC.adaptation)
    res = hyperno.simulate(SC.plant, ctrl, T=T, dt=0.01, N=N, u0=SC.u0, m0=SC.m0,
                           record_every=200)
    return float(res.norm()[-1])


def test_fallback_keeps_the_adaptive_loop_converging():
    exact = _final_norm(None)
    bad = _final_norm(Offset(1.0))    # 1.0 >> delta_c ~ 0.18 of the true plant
    mon = MonitoredKernels(Offset(1.0), every=10, fraction=0.5, margin_every=10)
    watched = _final_norm(mon)
    assert bad > 10 * exact            # the bad network alone does not converge
    assert watched == pytest.approx(exact, rel=1e-9)
    rec = mon.record
    assert rec.fallbacks == len(rec.bound) and rec.worst_fraction() == 0.0


def test_a_good_provider_is_used_and_its_error_recorded():
    small = Offset(1e-3)
    mon = MonitoredKernels(small, every=10, fraction=0.5, margin_every=10)
    _final_norm(mon, T=2.0)
    rec = mon.record
    assert rec.fallbacks == 0
    assert rec.checks == int(np.ceil(len(rec.bound) / 10))
    checked = np.array(rec.bound)[np.array(rec.checked)]
    np.testing.assert_allclose(checked, 1e-3, rtol=1e-9)   # the exact error at the checks
    assert 0 < rec.worst_fraction() < 0.5
    assert "ESTIMATE" in mon.summary()


def test_margin_refreshes_when_the_estimates_move():
    """With margin_every large, a travel threshold still refreshes the margin while the
    estimates move: the record's margins change along the run, and without it they do not."""
    stale = MonitoredKernels(Offset(1e-3), every=10, fraction=0.5, margin_every=10_000)
    moving = MonitoredKernels(Offset(1e-3), every=10, fraction=0.5, margin_every=10_000,
                              margin_travel=0.05)
    _final_norm(stale, T=2.0)
    _final_norm(moving, T=2.0)
    assert len(set(stale.record.margin)) == 1
    assert len(set(moving.record.margin)) > 3


def test_simulate_cli_monitor_flag(tmp_path):
    torch = pytest.importorskip("torch")
    import contextlib
    import io

    from hyperno.cli import main
    from hyperno.learn._deeponet import GainNetConfig
    from hyperno.learn._train import TrainOptions, sample_paper_family, train

    torch.set_num_threads(1)
    ckpt = tmp_path / "g.pt"
    train(config=GainNetConfig(N=N, width=16, depth=1, n_basis=6),
          data=sample_paper_family(60, N, rng=np.random.default_rng(0)),
          options=TrainOptions(epochs=2, batch_size=32), out=ckpt, progress=False)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["simulate", "--controller", "adaptive-no", "--model", str(ckpt), "--monitor",
                   "--N", str(N), "--T", "0.2", "--dt", "0.01"])
    assert rc in (0, 1)
    assert "monitor: 21 gain calls" in out.getvalue()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["simulate", "--controller", "adaptive", "--monitor", "--N", str(N),
                     "--T", "0.2"]) == 2
    assert err.getvalue().count("hyperno: error") == 1 and "--monitor" in err.getvalue()
