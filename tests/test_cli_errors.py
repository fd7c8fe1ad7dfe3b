"""One CLI error shape (argparse's errors and the library's, one line, exit 2), choices from the
library's tuples, and the new-user leftovers: one compile notice, one dataset summary, a huge
T/dt refused up front, an unstable open loop's state maps on a log scale."""

from __future__ import annotations

import argparse
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from hyperno import (
    SCENARIOS,
    AdaptiveBackstepping,
    Backstepping,
    ExactKernels,
    OpenLoop,
    simulate,
)
from hyperno.cli import build_parser, main
from hyperno.cli._common import (
    MEM_BASE_BYTES,
    SIM_RECORD_BYTES,
    CLIError,
    check_simulation_size,
)


def _only_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hyperno: error: ") and "usage:" not in err
    return lines[0]


@pytest.mark.parametrize("argv,fragment,hint", [
    (["simulate", "--T", "abc"], "argument --T: expected a positive number, got 'abc'",
     "hyperno simulate --help"),
    (["simulate", "--scenario", "paper-3x3"], "argument --scenario: invalid choice",
     "hyperno simulate --help"),
    (["nope"], "argument COMMAND: invalid choice: 'nope'", "hyperno --help"),
    ([], "the following arguments are required: COMMAND", "hyperno --help"),
    (["bounds", "--samples", "0"], "argument --samples: expected an integer >= 1, got 0",
     "hyperno bounds --help"),
    (["dataset", "--set", "theorem"], "the following arguments are required",
     "hyperno dataset --help"),
])
def test_usage_errors_are_one_line_with_a_hint(argv: list[str], fragment: str, hint: str,
                                               capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    line = _only_line(capsys.readouterr().err)
    assert fragment in line and line.endswith(f"; see `{hint}`")


@pytest.mark.parametrize("argv,fragment", [
    (["bounds", "--scenario", "paper-arz", "--degree", "41"],
     "--degree 41 is out of range; allowed: an integer 0 <= degree <= 40."),
    (["dataset", "--set", "theorem", "--n", "2", "--N", "10", "--out", "{tmp}/d", "--T", "3"],
     "--T does not apply to --set theorem."),
    (["dataset", "--set", "arz", "--n", "1", "--N", "10", "--out", "{tmp}/d", "--lam", "2"],
     "--lam does not apply to --set arz."),
])
def test_library_errors_are_one_line_from_main(argv: list[str], fragment: str, tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    assert fragment in _only_line(capsys.readouterr().err)


def _choices(parser: argparse.ArgumentParser, command: str, option: str) -> tuple:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    action = next(a for a in sub.choices[command]._actions if option in a.option_strings)
    return tuple(action.choices)


def test_choices_are_the_librarys_tuples() -> None:
    from hyperno import PRESETS
    from hyperno.discretize import BACKENDS, SCHEMES
    from hyperno.learn._deeponet import PRESETS as MODEL_PRESETS
    from hyperno.learn._sampling import GENERATORS
    from hyperno.learn._train import DEVICES, LOSSES
    from hyperno.symbolic import KERNEL_FORMS
    from hyperno.verify import PARAMETER_SETS

    p = build_parser()
    expected = {
        ("kernel", "--preset"): tuple(PRESETS), ("kernel", "--backend"): BACKENDS,
        ("kernel", "--kernel-form"): KERNEL_FORMS, ("simulate", "--scenario"): tuple(SCENARIOS),
        ("simulate", "--scheme"): tuple(SCHEMES), ("simulate", "--backend"): BACKENDS,
        ("dataset", "--set"): GENERATORS, ("dataset", "--kernel-form"): KERNEL_FORMS,
        ("train", "--preset"): MODEL_PRESETS, ("train", "--device"): DEVICES,
        ("train", "--loss"): LOSSES,
        ("bounds", "--scenario"): tuple(PARAMETER_SETS),
    }
    for (command, option), want in expected.items():
        assert _choices(p, command, option) == tuple(want), (command, option)


def test_the_compile_notice_is_printed_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture) -> None:
    from hyperno.discretize.kernels import _march
    from hyperno.discretize.kernels import _solver as _kernels

    monkeypatch.setenv("HYPERNO_CACHE_DIR", str(tmp_path / "cache"))
    _kernels._compiled.cache_clear()
    _march._library.cache_clear()
    monkeypatch.setattr(_march, "_PLANS", {})
    try:
        assert main(["kernel", "--N", "6"]) == 0
        cap = capsys.readouterr()
        # the triangle is the C march: one library for every grid, announced once by its build,
        # and no per-grid library (nor a notice of one)
        notices = [ln for ln in cap.err.splitlines() if "compiling" in ln]
        assert len(notices) == 1 and "hyperno_march" in notices[0], cap.err
        assert any((tmp_path / "cache").glob("hyperno_march_*.so"))  # it did compile
        assert not any((tmp_path / "cache").glob("hyperno_kernels_N6_*.so"))
        # N = 6 has no interior points for the residual check: said, not an error
        assert "not checked (no interior points below N = 8)" in cap.out
        # cached: no notice at all, on this grid or another
        _march._library.cache_clear()
        assert main(["kernel", "--N", "6"]) == 0
        assert main(["kernel", "--N", "9"]) == 0
        assert "compiling" not in capsys.readouterr().err
    finally:
        _march._library.cache_clear()  # later tests load the library from their own cache


def test_the_dataset_summary_is_printed_once(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    argv = ["dataset", "--set", "theorem", "--n", "3", "--N", "8", "--out", str(tmp_path / "d"),
            "--workers", "1", "--no-progress"]
    for again in (False, True):
        assert main(argv) == 0
        cap = capsys.readouterr()
        both = cap.out + cap.err
        digest = cap.out.split("content hash ")[1].split()[0]
        assert both.count(digest) == 1 and both.count("3 samples") == 1, both
        assert ("already complete" in cap.err) is again


def test_a_huge_horizon_is_refused_up_front(capsys: pytest.CaptureFixture) -> None:
    t0 = time.perf_counter()
    assert main(["simulate", "--T", "1e7"]) == 2
    line = _only_line(capsys.readouterr().err)
    assert "2e+09 time steps per run; the limit is 1e+07" in line and "--T <= 5e+04" in line
    assert time.perf_counter() - t0 < 5


def test_the_record_memory_is_refused_with_the_largest_horizon() -> None:
    T, dt, N = 3000.0, 3e-4, 2000
    with pytest.raises(CLIError, match=r"but only 1\.15 GB is available; use --T <= ") as info:
        check_simulation_size(T, dt, N, arz=False, runs=2, available=1_150_000_000)
    t_max = float(str(info.value).rsplit("--T <= ", 1)[1].rstrip("."))
    assert 0 < t_max < T
    check_simulation_size(t_max, dt, N, arz=False, runs=2, available=1_150_000_000)  # fits
    with pytest.raises(CLIError):
        check_simulation_size(1.1 * t_max, dt, N, arz=False, runs=2, available=1_150_000_000)


@pytest.mark.parametrize("arz", [False, True])
def test_the_record_memory_estimate_bounds_a_measured_run(arz: bool) -> None:
    """The per-sample constants are an upper bound of tracemalloc's peak over a real adaptive
    run, within 1.5x of it."""
    from hyperno import simulate_arz

    N = 16
    sc = SCENARIOS["paper-arz" if arz else "paper-2x2"]()
    plant = sc.arz.to_plant2x2() if arz else sc.plant
    provider = ExactKernels.for_grid(plant.lam, plant.mu, N, backend="numpy")

    def run(T: float):
        ctrl = AdaptiveBackstepping(provider=provider, options=sc.adaptation)
        if arz:
            return simulate_arz(sc.arz, ctrl, T=T, dt=sc.dt, N=N, rho0=sc.rho0, v0=sc.v0)
        return simulate(sc.plant, ctrl, T=T, dt=sc.dt, N=N, u0=sc.u0, m0=sc.m0)

    run(5 * sc.dt)  # warm: the solver's buffers are not the records'
    tracemalloc.start()
    res = run(100 * sc.dt)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    base, per_node = SIM_RECORD_BYTES["arz" if arz else "2x2"]
    estimate = res.t.size * (base + per_node * (N + 1))
    assert peak <= estimate <= 1.5 * peak, (peak, estimate)
    assert MEM_BASE_BYTES > 0


def test_an_unstable_open_loop_is_mapped_on_a_log_scale() -> None:
    pytest.importorskip("matplotlib")
    from matplotlib.colors import SymLogNorm

    from hyperno import _plots

    sc = SCENARIOS["paper-2x2"]()
    res = simulate(sc.plant, OpenLoop(), T=4.0, dt=sc.dt, N=20, u0=sc.u0, m0=sc.m0,
                   record_every=4)
    growth = np.abs(res.u).max() / np.abs(res.u[0]).max()
    assert growth > 100
    fig = _plots.states_2x2_figure(res, title="open loop")
    for ax, Z in zip(fig.axes[:2], (res.u, res.m), strict=False):
        (mesh,) = ax.collections
        assert isinstance(mesh.norm, SymLogNorm) and "log" in ax.get_title()
        lo, hi = mesh.get_clim()
        assert lo == pytest.approx(-hi) and hi == pytest.approx(np.abs(Z).max())
    # a stabilized loop (its transient grows, but by less than 100x) keeps the linear scale
    ctrl = Backstepping(provider=ExactKernels.for_grid(1.0, 1.0, 20, backend="numpy"))
    closed = simulate(sc.plant, ctrl, T=3.0, dt=sc.dt, N=20, u0=sc.u0, m0=sc.m0,
                      record_every=4)
    assert closed.norm()[-1] < closed.norm().max() / 5  # past its transient
    assert np.abs(closed.u).max() < _plots.LOG_GROWTH * np.abs(closed.u[0]).max()
    fig = _plots.states_2x2_figure(closed, title="closed loop")
    assert not any(isinstance(ax.collections[0].norm, SymLogNorm) for ax in fig.axes[:2])
    import matplotlib.pyplot as plt

    plt.close("all")
