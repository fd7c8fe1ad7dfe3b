"""``hyperno certify`` and its parts: interval bounds through the gain network (sound by dense
sampling), the paper family's coefficient ranges (sound and tight), the verdict (refuted for an
injected error above the margin), and the command line's bad-input lines."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import hyperno  # noqa: E402
from hyperno.cli import main  # noqa: E402
from hyperno.verify import PAPER_BOX  # noqa: E402
from hyperno.verify.margin._certify import (  # noqa: E402
    certify_network,
    network_interval,
    paper_coefficient_ranges,
)

N = 10
X = np.arange(N + 1) / N
NAMES = tuple(PAPER_BOX)
LO = np.array([PAPER_BOX[k][0] for k in NAMES])
HI = np.array([PAPER_BOX[k][1] for k in NAMES])

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _model(activation: str, out=None, n: int = N, **family):
    from hyperno.learn._deeponet import GainNetConfig
    from hyperno.learn._train import TrainOptions, sample_paper_family, train

    data = sample_paper_family(120, n, rng=np.random.default_rng(2), **family)
    return train(config=GainNetConfig(N=n, width=16, depth=2, n_basis=6, activation=activation),
                 data=data, options=TrainOptions(epochs=3, batch_size=32, lr=1e-2),
                 out=out, progress=False)


@pytest.fixture(scope="module", params=["relu", "tanh", "silu"])
def net(request):
    from hyperno.learn._provider import NetworkKernels

    torch.set_num_threads(1)
    return NetworkKernels(_model(request.param).model, on_ood="count")


def _cell(rng, width):
    a = LO + rng.uniform(size=5) * (HI - LO) * (1 - width)
    return a, a + width * (HI - LO)


def test_coefficient_ranges_are_sound_and_tight():
    rng = np.random.default_rng(0)
    for width in (0.05, 0.3, 1.0):
        lo, hi = _cell(rng, width)
        c_lo, c_hi = paper_coefficient_ranges(lo, hi, X)
        samples = np.stack([hyperno.paper_2x2_plant(tuple(p[:4]), p[4]).sample(X)
                            for p in lo + rng.uniform(size=(3000, 5)) * (hi - lo)])
        assert np.all(samples >= c_lo) and np.all(samples <= c_hi)
        # tight: the sampled extremes come within 2 % of the range of the bounds
        span = np.maximum(c_hi - c_lo, 1e-9)
        assert np.max((samples.min(axis=0) - c_lo) / span) < 0.02
        assert np.max((c_hi - samples.max(axis=0)) / span) < 0.02


@pytest.mark.parametrize("width", [0.02, 0.2, 1.0])
def test_interval_bounds_contain_every_sampled_output(net, width):
    """Dense sampling: no evaluation of the network (torch and numpy backends, float32) over
    the cell leaves the propagated bounds."""
    from hyperno.learn._provider import NetworkKernels

    rng = np.random.default_rng(int(width * 100))
    lo, hi = _cell(rng, width)
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, X)
    g_lo, g_hi = network_interval(net, c_lo, c_hi, lo[4], hi[4])
    numpy_net = NetworkKernels(net.model, on_ood="count", backend="numpy")
    # plant points, and also arbitrary points of the input box (corners included)
    worst = -np.inf
    for k in range(400):
        if k % 2:
            p = lo + rng.uniform(size=5) * (hi - lo)
            pl = hyperno.paper_2x2_plant(tuple(p[:4]), p[4])
            c, r = pl.sample(X), pl.r
        else:
            t = rng.uniform(size=c_lo.shape) if k % 4 else rng.integers(0, 2, c_lo.shape)
            c, r = c_lo + t * (c_hi - c_lo), lo[4] + rng.uniform() * (hi[4] - lo[4])
        for p_ in (net, numpy_net):
            g = np.concatenate(p_.gains(c, r))
            worst = max(worst, float(np.max(g - g_hi)), float(np.max(g_lo - g)))
    assert worst <= 0.0


class _Injected:
    """Exact gains plus a fixed error of norm ``size`` (a stand-in for a network)."""

    def __init__(self, size: float) -> None:
        self.N = 20
        self.exact = hyperno.ExactKernels.for_grid(1.0, 1.0, 20)
        e = np.cos(np.arange(42) * 0.7)
        self.e = size * e / np.sqrt(np.sum(e ** 2) / 20)  # ||e|| = size

    def gains(self, c, r):
        k = np.concatenate(self.exact.gains(c, r)) + self.e
        return k[:21], k[21:]


def _no_interval(c_lo, c_hi, r_lo, r_hi):
    return np.full(42, -np.inf), np.full(42, np.inf)


def test_verdict_is_refuted_for_an_error_above_the_margin():
    kw = {"samples": 4, "starts": 1, "max_evals": 6, "cells": (1, 1), "budget": 1.0,
          "interval": _no_interval, "gradient_steps": 2}
    small = certify_network(_Injected(0.01), **kw)  # below delta_c everywhere (min ~0.033)
    assert small.verdict == "undecided" and small.counterexample is None
    assert small.adversarial["max_ratio"] < 1.0
    # no network bound (interval = +-inf): no cell is proved, whatever the error
    assert small.proved_fraction == 0.0 and not any(c.proved for c in small.sound.certificates)
    big = certify_network(_Injected(1.0), **kw)     # above delta_c everywhere (max ~0.5)
    assert big.verdict == "refuted"
    grad = big.adversarial["gradient"]
    assert big.adversarial["max_ratio"] >= max(grad["max_ratio"],
                                               big.adversarial["nelder_mead"]["max_ratio"])
    ce = big.counterexample
    assert ce["error_norm"] == pytest.approx(1.0, rel=1e-9) and ce["error_norm"] > ce["delta_c"]


def test_no_cells_examined_is_said_not_printed_as_a_ratio_of_zero():
    """A budget spent before the first sound cell: the summary says so instead of a smallest
    allowed/actual deviation of 0 (the placeholder of a cell never examined), the JSON has no
    ratio and the report marks the cell as not examined."""
    kw = {"samples": 4, "starts": 1, "max_evals": 6, "cells": (1, 2), "budget": 1e-6,
          "interval": _no_interval, "gradient_steps": 0}
    cert = certify_network(_Injected(0.01), **kw)
    assert cert.sound.evaluated == 0 and not any(c.evaluated for c in cert.sound.certificates)
    text = cert.summary()
    assert "no cells examined" in text and "allowed/actual" not in text
    d = cert.to_dict()
    assert d["sound_smallest_ratio"] is None and d["sound_smallest_ratio_at"] == []
    assert cert.report().count("| no (budget) |") == 2


def test_smallest_sound_ratio_skips_cells_never_examined():
    """Among a computed certificate and a never-examined placeholder (ratio 0 by its stand-in
    numbers) the smallest ratio is the computed one's, at its cell's centre."""
    from hyperno.verify.margin._cell import CellCertificate, SoundCells
    from hyperno.verify.margin._certify import _smallest_sound_ratio

    def cert(lo, hi, blocks, delta, allowed):
        return CellCertificate(lower=lo, upper=hi, blocks=blocks, a=np.zeros(len(blocks)),
                               delta=delta, norms=np.zeros((1, 1)), rho=delta / allowed,
                               delta_allowed=allowed, centre_abscissa=-1.0,
                               certified_norms=True, proved=delta < allowed)

    mid = 0.5 * (LO + HI)
    real = cert(LO, mid, ("coef", "r", "gain"), 0.02, 0.05)
    never = CellCertificate(lower=mid, upper=HI, blocks=(), a=np.zeros(0), delta=np.inf,
                            norms=np.full((1, 1), np.nan), rho=np.inf, delta_allowed=0.0,
                            centre_abscissa=np.nan, certified_norms=False, proved=False)
    sound = SoundCells(lower=[LO, mid], upper=[mid, HI], certificates=[real, never],
                       examined=[True, False], evaluated=1, seconds=0.0)
    ratio, at = _smallest_sound_ratio(sound)
    assert ratio == pytest.approx(2.5) and np.allclose(at, 0.5 * (LO + mid))
    empty = SoundCells(lower=[mid], upper=[HI], certificates=[never], examined=[False],
                       evaluated=0, seconds=0.0)
    ratio, at = _smallest_sound_ratio(empty)
    assert np.isnan(ratio) and at == []


def test_cli_certify_verdict_and_bad_input(tmp_path):
    torch.set_num_threads(1)
    ckpt = tmp_path / "g.pt"
    _model("silu", out=ckpt)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["certify", "--model", str(ckpt), "--scenario", "paper-2x2", "--samples", "4",
                   "--starts", "1", "--cells", "1", "1", "--budget", "5", "--no-epsilon0",
                   "--gradient-steps", "2",
                   "--json", str(tmp_path / "new" / "dir" / "c.json"),  # folders created
                   "--report", str(tmp_path / "c.md")])
    def _no_constants(name: str) -> None:  # NaN / Infinity are not JSON
        raise AssertionError(f"non-standard JSON constant {name} in certify --json")

    data = json.loads((tmp_path / "new" / "dir" / "c.json").read_text(),
                      parse_constant=_no_constants)
    assert rc == {"certified": 0, "refuted": 4, "undecided": 5}[data["verdict"]]
    assert "verdict:" in out.getvalue() and (tmp_path / "c.md").read_text().startswith("#")
    assert "PROVED fraction of the box" in out.getvalue() and data["sound_cells"]
    assert "skipped (--no-epsilon0)" in out.getvalue() and data["epsilon0_log10"] is None
    # a budget spent before the first sound cell: said in words, not as a ratio of 0
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["certify", "--model", str(ckpt), "--scenario", "paper-2x2", "--samples", "4",
                   "--starts", "1", "--cells", "1", "1", "--budget", "1e-9", "--no-epsilon0",
                   "--gradient-steps", "0"])
    assert rc in (4, 5)
    proved = [ln for ln in out.getvalue().splitlines() if "PROVED fraction" in ln]
    assert len(proved) == 1 and "no cells examined" in proved[0]
    assert "allowed/actual" not in proved[0]
    coarse, other = tmp_path / "n6.pt", tmp_path / "other.pt"
    _model("silu", out=coarse, n=6)                   # paper-2x2 is unstable at N = 6
    _model("silu", out=other, r_range=(8.0, 9.0))     # another family: r outside the box
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["certify", "--model", str(ckpt), "--scenario", "paper-arz"]) == 2
        assert main(["certify", "--model", str(tmp_path / "none.pt"),
                     "--scenario", "paper-2x2"]) == 2
        assert main(["certify", "--model", str(coarse), "--scenario", "paper-2x2"]) == 2
        assert main(["certify", "--model", str(other), "--scenario", "paper-2x2"]) == 2
        # an existing output is refused before any work (the one overwrite policy)
        assert main(["certify", "--model", str(ckpt), "--scenario", "paper-2x2",
                     "--report", str(tmp_path / "c.md")]) == 2
    lines = [s for s in err.getvalue().splitlines() if s.startswith("hyperno: error")]
    assert len(lines) == 5 and "paper-arz" in lines[0]
    assert "c.md exists; pass --overwrite" in lines[4]
    # a missing file is read as a shipped model's name too, and the line lists the shipped ones
    assert "paper-2x2-gain" in lines[1] and "none.pt" in lines[1]
    assert "spectral abscissa" in lines[2] and "N = 6" in lines[2]
    assert "not trained on the paper-2x2 family" in lines[3]


@pytest.mark.parametrize("width", [0.01, 0.1])
def test_affine_bounds_contain_every_sampled_output(net, width):
    """Dense sampling of the cell's parameters: the network (both backends) stays within its
    affine form c0 + G eps +- rho, and the form is much tighter than the interval bound."""
    from hyperno.learn._provider import NetworkKernels
    from hyperno.verify.margin._certify import network_affine

    rng = np.random.default_rng(int(width * 1000) + 1)
    lo, hi = _cell(rng, width)
    z0, G, rho = network_affine(net, lo, hi, X)
    numpy_net = NetworkKernels(net.model, on_ood="count", backend="numpy")
    worst = -np.inf
    for k in range(300):
        eps = rng.uniform(-1, 1, 5) if k % 3 else rng.choice([-1.0, 1.0], 5)
        p = 0.5 * (lo + hi) + eps * 0.5 * (hi - lo)
        pl = hyperno.paper_2x2_plant(tuple(p[:4]), p[4])
        for p_ in (net, numpy_net):
            g = np.concatenate(p_.gains(pl.sample(X), pl.r))
            worst = max(worst, float(np.max(np.abs(g - z0 - G @ eps) - rho)))
    assert worst <= 0.0
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, X)
    g_lo, g_hi = network_interval(net, c_lo, c_hi, lo[4], hi[4])
    if width <= 0.01:
        assert np.sum(np.abs(G).sum(1) + rho) < 0.5 * np.sum(0.5 * (g_hi - g_lo))


def _shipped():
    from hyperno.learn._pretrained import resolve_model
    from hyperno.learn._provider import NetworkKernels
    from hyperno.learn._train import load_checkpoint

    return NetworkKernels(load_checkpoint(resolve_model("paper-2x2-gain")).model,
                          on_ood="count", backend="numpy")


def test_sound_cells_certify_a_small_box_and_gradient_search_helps():
    """The shipped gain model on a box of 1 % of each side at r = 2.2: every cell proved, so
    the verdict is certified; the gradient ascent's best ratio is at least that of its start."""
    torch.set_num_threads(1)
    centre = np.array([4.0, 0.9, 20.5, 10.5, 2.2])
    h = 0.005 * (HI - LO)
    box = {k: (float(a), float(b)) for k, a, b in zip(NAMES, centre - h, centre + h,
                                                      strict=True)}
    cert = certify_network(_shipped(), box=box, samples=2, starts=1, max_evals=4, cells=(1, 1),
                           budget=30.0, gradient_steps=3)
    assert cert.verdict == "certified" and cert.proved_fraction == pytest.approx(1.0)
    assert all(c.proved for c in cert.sound.certificates)
    assert cert.sound_smallest_ratio > 1.0
    # the ascent starts at the worst sampled point and accepts rises only
    assert cert.adversarial["gradient"]["max_ratio"] >= (1 - 1e-12) / cert.sampled["min_ratio"]


def test_epsilon0_override_and_skip(tmp_path):
    """--bounds-json gives epsilon_0 (the best upper estimate over the Young weights, not the
    first), --no-epsilon0 skips it, an unreadable file is one clear error."""
    import argparse

    from hyperno.cli.verify._certify import _epsilon0
    from hyperno.verify.margin._certify import CertifyError

    f = tmp_path / "b.json"
    f.write_text(json.dumps({"epsilon0": {"upper": [
        {"young_weight": 1.0, "log10_epsilon0": -70.0},
        {"young_weight": 1e-4, "log10_epsilon0": -7.5}]}}))
    ns = argparse.Namespace(bounds_json=f, no_epsilon0=False, scenario="paper-2x2")
    val, src = _epsilon0(ns)
    assert val == -7.5 and src["young_weight"] == 1e-4 and "--bounds-json" in src["source"]
    ns.bounds_json, ns.no_epsilon0 = None, True
    assert _epsilon0(ns) == (None, {"source": "skipped (--no-epsilon0)"})
    (tmp_path / "bad.json").write_text("{")
    ns.bounds_json = tmp_path / "bad.json"
    with pytest.raises(CertifyError, match="bounds-json"):
        _epsilon0(ns)


@pytest.mark.slow
def test_epsilon0_is_computed_cached_and_overridden(tmp_path, monkeypatch):
    """certify's epsilon_0: hyperno bounds' code, cached (the second call reads the record);
    --bounds-json overrides it; the value is the best of the upper estimates (28 s with the
    test session's cold compiled-kernel cache)."""
    import argparse

    import hyperno.cli.verify._bounds as b
    from hyperno.cli.verify._bounds import epsilon0_report
    from hyperno.cli.verify._certify import _epsilon0
    from hyperno.verify.margin._certify import best_epsilon0

    monkeypatch.setattr(b, "bounds_cache_dir", lambda: tmp_path / "bounds")
    first = epsilon0_report("paper-2x2")
    second = epsilon0_report("paper-2x2")
    assert not first["cached"] and second["cached"]
    assert second["epsilon0"] == first["epsilon0"]
    log10, nu = best_epsilon0(first["epsilon0"])
    ups = [u["log10_epsilon0"] for u in first["epsilon0"]["upper"]]
    assert log10 == max(ups) and log10 < -100  # Theorem 3's number: tiny (docs/bounds.md)
    ns = argparse.Namespace(bounds_json=None, no_epsilon0=False, scenario="paper-2x2")
    val, src = _epsilon0(ns)
    assert val == log10 and "cached" in src["source"] and src["young_weight"] == nu
    f = tmp_path / "b.json"
    f.write_text(json.dumps({"epsilon0": {"upper": [{"young_weight": 1.0,
                                                      "log10_epsilon0": -7.5}]}}))
    ns.bounds_json = f
    assert _epsilon0(ns)[0] == -7.5
