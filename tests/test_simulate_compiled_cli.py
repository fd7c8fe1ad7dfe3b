"""``simulate --loop compiled`` (issue 17, section 3): the first run compiles the C loop for
minutes (173 s at N = 80, reported as the adaptive run's time, with no word beforehand). The
command now says beforehand how long the build takes and reports it apart from the runs."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from hyperno.cli import _simulate


def test_the_estimate_is_minutes_at_the_scenarios_grid() -> None:
    # measured 144 s at N = 80 at load 5.8 (245 s at load 8-9, benchmarks/compiled_loop.py)
    est = _simulate.loop_compile_seconds(80, "adaptive-exact")
    assert 120 < est < 600
    assert _simulate.loop_compile_seconds(10, "adaptive-exact") < 30
    assert _simulate.loop_compile_seconds(80, "plant-input") < 30
    # it grows with N, and the plant-only loop is the smaller build at every grid
    sizes = (10, 20, 40, 80, 160)
    for kind in ("adaptive-exact", "plant-input"):
        times = [_simulate.loop_compile_seconds(n, kind) for n in sizes]
        assert times == sorted(times) and len(set(times)) == len(times)
    assert all(_simulate.loop_compile_seconds(n, "plant-input")
               < _simulate.loop_compile_seconds(n, "adaptive-exact") for n in sizes)


def test_the_compile_notices_give_the_idle_and_the_loaded_time(tmp_path, monkeypatch,
                                                               caplog) -> None:
    """Both notices (kernel solver, C loop) say the time depends on the machine: one estimate
    for an idle 2-core machine and one for a loaded one, the loaded one the larger."""
    from hyperno.cli import _common

    monkeypatch.setenv("HYPERNO_CACHE_DIR", str(tmp_path))  # empty: nothing cached
    with caplog.at_level("INFO", logger="hyperno"):
        _common._announce_compile(1000)
    said = " ".join(caplog.messages)
    m = re.search(r"about (\d+) s on an idle 2-core machine, up to (\d+) s on one loaded", said)
    assert m and int(m.group(1)) < int(m.group(2)), said
    assert int(m.group(1)) == round(_common.compile_seconds(1000))


def test_a_build_is_announced_with_its_estimate_and_reported_apart(tmp_path, monkeypatch,
                                                                   caplog) -> None:
    from hyperno import paper_2x2_plant
    from hyperno.discretize.compiled import _compiled_loop

    built = []
    monkeypatch.setenv("HYPERNO_CACHE_DIR", str(tmp_path))  # empty: nothing cached
    monkeypatch.setattr(_compiled_loop, "loop_functions",
                        lambda lam, mu, N, **kw: built.append((N, kw["kind"])))
    with caplog.at_level("INFO", logger="hyperno"):
        line = _simulate._build_compiled_loops(paper_2x2_plant(), 80, "upwind2",
                                               ["open-loop", "adaptive"], exact=True)
    assert sorted(built) == [(80, "adaptive-exact"), (80, "plant-input")]
    said = " ".join(caplog.messages)
    assert re.search(r"compiling the C closed loop for N = 80 .*about \d+ minutes on a 2-core "
                     r"machine loaded by parallel work, \d+ (minutes|s) on an idle one", said), said
    assert "--loop numpy needs no compile" in said
    assert re.fullmatch(r"compiled loop for N = 80: built in \d+\.\d s \(apart from the run "
                        r"times below\)", line), line
    (tmp_path / "hyperno_loop_adaptive_exact_N80_x.so").write_bytes(b"")
    (tmp_path / "hyperno_loop_plant_input_N80_x.so").write_bytes(b"")
    caplog.clear()
    line = _simulate._build_compiled_loops(paper_2x2_plant(), 80, "upwind2",
                                           ["open-loop", "adaptive"], exact=True)
    assert "loaded from the cache" in line and not caplog.messages


@pytest.mark.slow
def test_simulate_loop_compiled_reports_the_build_apart(tmp_path) -> None:
    """With an empty cache at N = 10 (a build of about 12 s on the shared VM)."""
    env = {**os.environ, "HYPERNO_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", "import sys; from hyperno.cli import main; "
                           "sys.exit(main())", "simulate", "--loop", "compiled", "--N", "10",
                           "--T", "0.05"], env=env, capture_output=True, text=True,
                          timeout=600, check=True)
    assert "compiling the C closed loop for N = 10" in done.stderr
    assert done.stderr.count("compiling hyperno_loop_") == 0  # one notice, not two
    m = re.search(r"compiled loop for N = 10: built in (\S+) s", done.stdout)
    assert m, done.stdout
    runs = [float(t) for t in re.findall(r"at t = 0.05 s \((\S+) s\)", done.stdout)]
    assert len(runs) == 2 and max(runs) < float(m[1]), done.stdout
    assert done.stdout.splitlines()[0].startswith("scenario paper-2x2")
