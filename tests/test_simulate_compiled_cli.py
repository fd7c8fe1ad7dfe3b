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
    # measured 245 s at N = 80 under load (benchmarks/compiled_loop.py)
    est = _simulate.loop_compile_seconds(80, "adaptive-exact")
    assert 120 < est < 600
    assert _simulate.loop_compile_seconds(10, "adaptive-exact") < 30
    assert _simulate.loop_compile_seconds(80, "plant-input") < 30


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
    assert re.search(r"compiling the C closed loop for N = 80 .*about \d+ minutes", said), said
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
