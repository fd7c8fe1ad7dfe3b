"""Command line: the standalone C export builds with gcc and matches Python; the kernel plot;
errors as one line with exit status 2 (traceback only with --debug); output paths checked before
any work; blow-ups; the memory estimate; the help text; PRESETS / SCENARIOS lookups."""

import argparse
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import hyperno  # noqa: E402
from hyperno import PRESETS, SCENARIOS, paper_2x2_plant, solve_kernels  # noqa: E402
from hyperno.cli import _common, _kernel, _simulate, build_parser, main  # noqa: E402
from hyperno.cli._codegen import export_c


def _entry_point() -> list[str]:
    """The installed ``hyperno`` console script (else ``python -m hyperno.cli._main``)."""
    script = Path(sys.executable).parent / "hyperno"
    return [str(script)] if script.exists() else [sys.executable, "-m", "hyperno.cli._main"]


def _deny_writes(monkeypatch: pytest.MonkeyPatch, denied: Path) -> None:
    """Make ``os.access`` report ``denied`` (and everything below it) as not writable.

    The tests run as root, for whom ``chmod`` does not stop writes, so a read-only folder is
    simulated where the CLI asks about it: ``os.access``. Other paths get the real answer.
    """
    real = os.access
    denied = denied.absolute()

    def access(path, mode, *args, **kwargs):
        p = Path(path).absolute()
        if mode & os.W_OK and (p == denied or denied in p.parents):
            return False
        return real(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("hyperno: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_codegen_example_matches_python(tmp_path: Path) -> None:
    out = tmp_path / "cg"
    assert main(["codegen", "--N", "60", "--out", str(out)]) == 0
    exe = tmp_path / "example"
    subprocess.run(["gcc", "-O2", *map(str, sorted(out.glob("*.c"))), "-lm", "-o", str(exe)],
                   check=True)
    printed = np.loadtxt(subprocess.run([str(exe)], check=True, capture_output=True,
                                        text=True).stdout.splitlines())
    sol = solve_kernels(paper_2x2_plant(), 60)
    assert printed.shape == (61, 3)
    assert np.abs(printed[:, 0] - sol.x).max() == 0.0
    scale = max(np.abs(sol.Ku[-1]).max(), np.abs(sol.Km[-1]).max())
    assert np.abs(printed[:, 1] - sol.Ku[-1]).max() <= 1e-12 * scale
    assert np.abs(printed[:, 2] - sol.Km[-1]).max() <= 1e-12 * scale
    assert "gcc -O2" in (out / "Makefile").read_text()


def test_kernel_command_writes_plot(tmp_path: Path, capsys: pytest.CaptureFixture,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """The figure holds the solution's kernels (colour scales = their ranges, computed here
    by a second solve) and the PNG has the figure's size and is not blank."""
    from hyperno import _plots

    figures = []
    build = _plots.kernel_figure

    def spy(sol, **kw):
        figures.append(build(sol, **kw))
        return figures[-1]

    monkeypatch.setattr(_plots, "kernel_figure", spy)
    png = tmp_path / "k.png"
    assert main(["kernel", "--N", "40", "--backend", "numpy", "--plot", str(png)]) == 0
    assert "Ku(1, 0)" in capsys.readouterr().out
    ref = solve_kernels(paper_2x2_plant(), 40, backend="numpy")
    (fig,) = figures
    surfaces = [ax.collections[0] for ax in fig.axes if hasattr(ax, "get_zlabel")]
    assert [s.get_clim() for s in surfaces] == [
        pytest.approx((np.nanmin(K), np.nanmax(K))) for K in (ref.Ku, ref.Km)]
    img = plt.imread(png)
    width, height = fig.get_size_inches() * 130
    assert img.shape[:2] == (round(height), round(width))
    rgb = img[..., :3]
    assert (rgb.min(axis=-1) < 0.9).mean() > 0.05  # a fair share of the pixels is drawn
    # both ends of the colour map (viridis: dark purple and yellow) appear, on the surfaces
    # and colour bars
    assert ((rgb[..., 0] > 0.8) & (rgb[..., 1] > 0.8) & (rgb[..., 2] < 0.3)).sum() > 100
    assert ((rgb[..., 0] > 0.2) & (rgb[..., 0] < 0.35) & (rgb[..., 2] > 0.3)
            & (rgb[..., 1] < 0.1)).sum() > 20


def test_cli_rejects_bad_grid() -> None:
    with pytest.raises(SystemExit):
        main(["kernel", "--N", "1"])


# ---- --plot reports the file it wrote ------------------------------------------------------

def test_kernel_plot_without_suffix_reports_the_png(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    stem = tmp_path / "figs" / "k"
    assert main(["kernel", "--N", "20", "--backend", "numpy", "--plot", str(stem)]) == 0
    out = capsys.readouterr().out
    written = stem.with_name("k.png")
    assert written.is_file() and not stem.exists()
    assert f"wrote {written}\n" in out


def test_kernel_plot_unknown_format_fails_before_solving(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    assert main(["kernel", "--N", "20", "--backend", "numpy",
                 "--plot", str(tmp_path / "k.v2")]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""  # nothing was solved
    assert "unknown image format '.v2'" in _one_error_line(cap.err)


# ---- errors as one line, exit 2; traceback with --debug --------------------------------------

def test_cfl_error_is_one_line(capsys: pytest.CaptureFixture) -> None:
    assert main(["simulate", "--dt", "0.2", "--T", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "CFL" in line and "dt <=" in line


def test_debug_shows_the_traceback(capsys: pytest.CaptureFixture) -> None:
    for flags in (["--debug"], ["-v"]):
        assert main(["simulate", "--dt", "0.2", "--T", "1", *flags]) == 2
        err = capsys.readouterr().err
        assert "Traceback" in err and "CFLError" in err
    assert main(["--debug", "simulate", "--dt", "0.2", "--T", "1"]) == 2  # before the command
    assert "Traceback" in capsys.readouterr().err


def test_internal_error_is_one_line_with_a_hint(monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture) -> None:
    def broken(args: argparse.Namespace) -> int:
        return 1 // 0

    monkeypatch.setattr(_kernel, "_cmd_kernel", broken)
    assert main(["kernel"]) == 3
    err = capsys.readouterr().err
    assert "internal error: ZeroDivisionError" in _one_error_line(err)
    assert "rerun with --debug for the traceback" in err
    assert main(["kernel", "--debug"]) == 3
    assert "Traceback" in capsys.readouterr().err


def test_entry_point_exit_status_and_no_traceback() -> None:
    """The installed command, as a user runs it: a CFL violation and a closed-loop blow-up."""
    bad = subprocess.run([*_entry_point(), "simulate", "--dt", "0.2", "--T", "1"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert "CFL" in _one_error_line(bad.stderr)
    blow = subprocess.run([*_entry_point(), "simulate", "--controller", "backstepping",
                           "--backend", "numpy", "--N", "4", "--T", "1"],
                          capture_output=True, text=True, timeout=120)
    assert blow.returncode == 1
    assert "the closed loop (backstepping) blew up" in _one_error_line(blow.stderr)


def _no_compiler(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """No C compiler on PATH, no $CC, an empty cache: building a compiled solver must fail."""
    from hyperno.discretize.kernels import _solver as _kernels

    empty = tmp_path / "bin"
    empty.mkdir(exist_ok=True)
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("HYPERNO_CACHE_DIR", str(tmp_path / "cache"))
    _kernels._compiled.cache_clear()  # no solver built earlier in this process either
    # nor the hand-written C (the kernel march, the extrapolation pass): fresh loaders for this
    # test, the loaded libraries back afterwards
    import functools

    from hyperno.discretize.kernels import _fused_extrapolation, _march

    for mod in (_march, _fused_extrapolation):
        monkeypatch.setattr(mod, "_library",
                            functools.lru_cache(maxsize=1)(mod._library.__wrapped__))


@pytest.mark.parametrize("argv", [["kernel", "--N", "11"],
                                  ["simulate", "--controller", "backstepping", "--T", "0.1",
                                   "--N", "11", "--dt", "0.02"]])
def test_missing_compiler_names_the_flag(argv: list[str], monkeypatch: pytest.MonkeyPatch,
                                         tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _no_compiler(monkeypatch, tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "first time for this grid" in err  # announced before the build
    line = _one_error_line(err)
    assert "compiler" in line and "--backend numpy" in line
    # and the flag it names works without a compiler
    assert main([*argv, "--backend", "numpy"]) == 0


def test_compiler_failure_is_one_line_with_details_on_debug(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _no_compiler(monkeypatch, tmp_path)
    cc = tmp_path / "bin" / "cc"
    cc.write_text("#!/bin/sh\necho 'fatal: first' >&2\necho 'fatal: second' >&2\nexit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    assert main(["kernel", "--N", "11"]) == 2
    err = capsys.readouterr().err
    assert "--backend numpy" in _one_error_line(err)
    assert "more lines of detail with --debug" in err and "fatal: second" not in err
    _no_compiler(monkeypatch, tmp_path)
    monkeypatch.setenv("CC", str(cc))
    assert main(["kernel", "--N", "11", "--debug"]) == 2
    assert "fatal: second" in capsys.readouterr().err


# ---- output folders checked first ------------------------------------------------------------

def test_codegen_out_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    for out in (f, f / "sub"):
        assert main(["codegen", "--N", "10", "--out", str(out)]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert f"--out {out}" in line and f"{f} is a file, not a folder" in line
    assert f.read_text() == "x"


def test_codegen_out_not_writable(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                  capsys: pytest.CaptureFixture) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    _deny_writes(monkeypatch, ro)
    for out in (ro, ro / "new" / "deeper"):
        assert main(["codegen", "--N", "10", "--out", str(out)]) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert f"--out {out}" in line and str(ro) in line and "does not allow writing" in line
    assert list(ro.iterdir()) == []
    with pytest.raises(PermissionError, match="does not allow writing"):
        export_c(ro, 10)  # the library function checks too, before building anything


def test_simulate_plot_checked_before_the_run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    ro = tmp_path / "ro"
    ro.mkdir()
    _deny_writes(monkeypatch, ro)
    for plot, why in ((f / "figs", "is a file"), (ro, "does not allow writing")):
        assert main(["simulate", "--controller", "open-loop", "--T", "0.5",
                     "--plot", str(plot)]) == 2
        cap = capsys.readouterr()
        assert cap.out == ""  # the simulation did not run
        assert why in _one_error_line(cap.err)


def test_kernel_plot_checked_before_the_solve(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    _deny_writes(monkeypatch, ro)
    assert main(["kernel", "--N", "20", "--backend", "numpy", "--plot", str(ro / "k.png")]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert "does not allow writing" in _one_error_line(cap.err)
    assert main(["kernel", "--N", "20", "--backend", "numpy", "--plot", str(tmp_path)]) == 2
    assert "is a folder" in _one_error_line(capsys.readouterr().err)


@pytest.fixture
def uncreatable() -> Path:
    """A folder that passes ``os.access`` on its parent but cannot be created: ``/proc/...``
    (root may write by the permission bits, yet procfs refuses new entries)."""
    path = Path("/proc/hyperno-nope")
    if not Path("/proc").is_dir() or not os.access("/proc", os.W_OK | os.X_OK):
        pytest.skip("needs a writable-looking /proc (Linux, as root)")
    try:
        path.mkdir()
    except OSError:
        return path
    path.rmdir()
    pytest.skip("/proc accepts new folders here")


@pytest.mark.parametrize("argv, option", [
    (["simulate", "--T", "0.5", "--plot", "{p}"], "--plot"),
    (["simulate", "--T", "0.5", "--plot", "{p}/figs"], "--plot"),
    (["bounds", "--samples", "2", "--starts", "1", "--no-sensitivities", "--json",
      "{p}/x.json"], "--json"),
    (["codegen", "--N", "10", "--out", "{p}"], "--out"),
    (["dataset", "--set", "theorem", "--n", "2", "--N", "10", "--out", "{p}/ds"], "--out"),
    (["kernel", "--N", "20", "--backend", "numpy", "--plot", "{p}/k.png"], "--plot"),
])
def test_an_uncreatable_output_is_refused_before_any_work(
        uncreatable: Path, argv: list, option: str, capsys: pytest.CaptureFixture) -> None:
    """The new-user trial's /proc paths: before the fix they passed the os.access check of the
    parent and failed after the whole computation with a bare '[Errno 2] ...'."""
    argv = [a.format(p=uncreatable) for a in argv]
    path = argv[argv.index(option) + 1]
    t0 = time.perf_counter()
    assert main(argv) == 2
    cap = capsys.readouterr()
    line = _one_error_line(cap.err)
    assert f"{option} {path}" in line and "Errno" not in line
    assert cap.out == "" and time.perf_counter() - t0 < 10  # nothing ran


def test_the_output_checks_leave_no_trace(tmp_path: Path) -> None:
    """The real try creates the missing folders and a temporary file and removes them again;
    an existing file is opened for writing, not changed."""
    from hyperno.cli._outputs import check_output_dir, check_output_file

    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert check_output_file(tmp_path / "a" / "b.json") == tmp_path / "a" / "b.json"
    old = tmp_path / "old.json"
    old.write_text("keep")
    assert check_output_file(old) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.json"]
    assert old.read_text() == "keep"


def _final_norms(out: str) -> dict[str, str]:
    """The printed ``||(u, m)|| a at t = 0 -> b at t = T`` of each run, by run name."""
    norms = {}
    for line in out.splitlines():
        if "||(u, m)||" in line:
            name, _, rest = line.partition(":")
            norms[name.strip()] = rest.split("->")[1].split("(")[0].strip()
    return norms


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("controller", ["adaptive", "backstepping"])
def test_simulate_loop_compiled_prints_the_numpy_loops_norms(
        controller: str, capsys: pytest.CaptureFixture) -> None:
    """--loop compiled is the library's simulate(..., backend="compiled"): the same printed
    final norms as the Python loop (and the configuration line says which loop ran)."""
    norms = {}
    for loop in ("numpy", "compiled"):
        argv = ["simulate", "--T", "1.5", "--N", "20", "--controller", controller,
                "--backend", "numpy", "--loop", loop]
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert f"{loop} loop" in out.splitlines()[0]
        norms[loop] = _final_norms(out)
    assert set(norms["numpy"]) == {"open-loop", controller}
    assert norms["compiled"] == norms["numpy"]


def test_simulate_loop_compiled_is_refused_for_arz_and_delegates_controller_errors(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    assert main(["simulate", "--scenario", "paper-arz", "--loop", "compiled"]) == 2
    cap = capsys.readouterr()
    assert "--loop compiled applies to the 2x2 scenario only" in _one_error_line(cap.err)
    assert cap.out == ""
    # a controller the compiled loop does not run (a subclass): the library's refusal, in the
    # command line's words
    from hyperno.discretize import OpenLoop

    class Custom(OpenLoop):
        name = "open-loop"

    monkeypatch.setattr(_simulate, "_controller_classes", lambda: {"open-loop": Custom})
    monkeypatch.setattr(_simulate, "_controller", lambda name, options, provider: Custom())
    assert main(["simulate", "--controller", "open-loop", "--T", "0.1", "--N", "10",
                 "--loop", "compiled"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "not supported by the compiled loop" in line and "--loop numpy" in line
    assert "simulate(..., backend" not in line


def test_simulate_help_tells_loop_from_backend(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--loop {numpy,compiled}" in text and "not the loop: see --loop" in text
    assert "the library's simulate(..., backend=)" in text


def test_the_arz_caption_says_when_the_estimate_settled_only_if_informative() -> None:
    """c-hat = e^{-t} on a 20 s run settles (99 % of its change) at t = ln 100 = 4.605 s, which
    the caption says; c-hat = t never settles, and the caption says it is still moving rather
    than the trivial '99 % ... done by t = 20 s' of the new-user trial."""
    from hyperno._plots import settling_clause

    t = np.linspace(0.0, 20.0, 2001)
    decaying = settling_clause(t, np.exp(-t)[:, None] * np.ones((1, 3)))
    assert f"99 % of its change is done by t = {t[t >= np.log(100)][0]:.3g} s of the 20 s" \
        in decaying
    linear = settling_clause(t, t[:, None])
    assert "99 %" not in linear and "still moving when the run ends at t = 20 s" in linear
    assert "at t = 19.8 s" in linear  # the last sample more than 1 % (0.2) from the end value
    assert "stops moving" in settling_clause(t, np.zeros((t.size, 2)))  # never moved


def test_bounds_help_and_degree_error_speak_the_options(capsys: pytest.CaptureFixture) -> None:
    """--workers states its default once and no anecdote; --seed shows its default of 0 (a
    falsy default the help formatter used to drop); --degree 41 is refused as '--degree',
    with the library's allowed range, before any sampling."""
    with pytest.raises(SystemExit):
        main(["bounds", "--help"])
    text = " ".join(capsys.readouterr().out.split()).split("options:")[1]
    workers = text.split("--workers WORKERS")[1].split("--scheduler")[0]
    assert workers.count("default") == 1 and "(default: 1)" in workers
    assert "VM" not in workers and " s " not in workers
    seed = text.split("--seed SEED")[1].split("--workers")[0]
    assert "(default: 0)" in seed
    t0 = time.perf_counter()
    assert main(["bounds", "--degree", "41"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("hyperno: error: --degree 41 is out of range; allowed:")
    assert "<= 40" in line and "degree =" not in line and time.perf_counter() - t0 < 5


# ---- blow-ups ----------------------------------------------------------------------------------

def test_open_loop_blow_up_is_an_expected_result(capsys: pytest.CaptureFixture) -> None:
    # the paper-2x2 plant is open-loop unstable: its norm passes the blow-up limit near t = 6.4 s
    assert main(["simulate", "--controller", "open-loop", "--T", "8"]) == 0
    cap = capsys.readouterr()
    assert "the open loop is unstable" in cap.out
    assert "closed loop" not in cap.out + cap.err


def test_closed_loop_blow_up_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # backstepping with kernels on a 4-interval grid does not stabilise the plant
    assert main(["simulate", "--controller", "backstepping", "--backend", "numpy", "--N", "4",
                 "--T", "1", "--plot", str(tmp_path)]) == 1
    cap = capsys.readouterr()
    assert "the closed loop (backstepping) blew up" in _one_error_line(cap.err)
    assert "the open loop is unstable" not in cap.out
    assert (tmp_path / "paper-2x2_backstepping_states.png").is_file()  # figures still written


# ---- memory and progress ----------------------------------------------------------------------

def test_huge_grid_is_refused_up_front(capsys: pytest.CaptureFixture) -> None:
    t0 = time.perf_counter()
    assert main(["kernel", "--N", "1000000"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert time.perf_counter() - t0 < 60  # refused, not attempted (would take hours)
    need = _common.kernel_memory_bytes(1_000_000, plot=False)
    assert need > 2 * 8 * 1e12  # at least the two float64 triangles
    assert f"{need / 1e12:.3g} TB" in line and "available" in line and "use N <=" in line


def test_memory_refusal_uses_the_available_memory(monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture) -> None:
    need = _common.kernel_memory_bytes(300, plot=False)
    monkeypatch.setattr(_kernel, "available_memory", lambda: int(need) - 1)
    assert main(["kernel", "--N", "300", "--backend", "numpy"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    n_max = int(line.rsplit("use N <= ", 1)[1].rstrip("."))
    assert n_max < 300 and _common.kernel_memory_bytes(n_max, plot=False) <= need - 1
    assert _common.kernel_memory_bytes(n_max + 2, plot=False) > need - 1
    monkeypatch.setattr(_kernel, "available_memory", lambda: int(need) + 1)
    assert main(["kernel", "--N", "300", "--backend", "numpy"]) == 0


def test_memory_estimate_covers_real_use(tmp_path: Path) -> None:
    """The estimate is an upper bound of the measured peak memory, and not a loose one."""
    N = 2000
    code = ("import resource, subprocess, sys; "
            "subprocess.run(sys.argv[1:], check=True, capture_output=True); "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    proc = subprocess.run([sys.executable, "-c", code, *_entry_point(), "kernel", "--N", str(N),
                           "--backend", "numpy"], capture_output=True, text=True, check=True,
                          timeout=300)
    peak = int(proc.stdout.split()[-1]) * 1024  # ru_maxrss is in kB on Linux
    estimate = _common.kernel_memory_bytes(N, plot=False)
    assert peak <= estimate <= 2 * peak


def test_progress_logs_long_steps(monkeypatch: pytest.MonkeyPatch,
                                  caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.setattr(_common, "HEARTBEAT_S", 0.05)
    with caplog.at_level(logging.INFO, logger="hyperno.cli"):
        with _common.progress("waiting for the test"):
            time.sleep(0.3)
        with _common.progress("a short step"):
            pass
    text = caplog.text
    assert "still waiting for the test (" in text and "waiting for the test took" in text
    assert "a short step" not in text


# ---- help, choices, names ------------------------------------------------------------------

def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_help_lists_every_command_and_default(capsys: pytest.CaptureFixture) -> None:
    p = build_parser()
    with pytest.raises(SystemExit):
        p.parse_args(["--help"])
    top = capsys.readouterr().out
    subs = _subparsers(p)
    assert set(subs) == {"kernel", "simulate", "codegen", "dataset", "train", "bounds", "rl",
                         "reproduce", "certify"}
    helps = {a.dest: a.help for a in p._actions[-1]._choices_actions}
    flat = " ".join(top.split())
    for name in subs:
        assert helps[name] and f"{name} {helps[name]}" in flat
    for name, sp in subs.items():
        text = " ".join(sp.format_help().split())
        for a in sp._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help, f"{name} {a.option_strings} has no help"
            if a.default not in (None, False, argparse.SUPPRESS) and not a.required:
                assert f"(default: {a.default})" in text, (name, a.option_strings)


def test_choices_come_from_the_library() -> None:
    from hyperno.cli import _simulate_no
    from hyperno.discretize import (
        BACKENDS,
        SCHEMES,
        AdaptiveBackstepping,
        Backstepping,
        OpenLoop,
    )
    from hyperno.symbolic import KERNEL_FORMS

    subs = _subparsers(build_parser())
    choices = {(n, a.dest): list(a.choices) for n, sp in subs.items() for a in sp._actions
               if a.choices}
    assert choices[("kernel", "preset")] == list(PRESETS)
    assert choices[("simulate", "scenario")] == list(SCENARIOS)
    assert choices[("kernel", "backend")] == choices[("simulate", "backend")] == list(BACKENDS)
    assert choices[("simulate", "scheme")] == list(SCHEMES)
    assert choices[("codegen", "kernel_form")] == list(KERNEL_FORMS)
    # the library's controllers, and the adaptive loop with a trained network's gains
    assert choices[("simulate", "controller")] == [
        OpenLoop().name, Backstepping().name, AdaptiveBackstepping().name, _simulate_no.NO]


def test_unknown_preset_or_scenario_lists_the_names() -> None:
    with pytest.raises(KeyError, match="unknown preset 'foo'; the presets are 'paper-2x2'"):
        hyperno.PRESETS["foo"]
    with pytest.raises(KeyError, match="'paper-2x2', 'paper-arz'"):
        hyperno.SCENARIOS["foo"]
    assert "paper-2x2" in PRESETS and "foo" not in PRESETS and [] not in PRESETS
    assert PRESETS.get("foo") is None
    assert PRESETS["paper-2x2"]().r == paper_2x2_plant().r
    with pytest.raises(TypeError):
        PRESETS["foo"] = paper_2x2_plant  # read-only


# ---- the new-user trial of 2026-12-14: checks before work in every command ----------------

def test_simulate_refuses_a_huge_grid_before_any_run(capsys: pytest.CaptureFixture) -> None:
    t0 = time.perf_counter()
    assert main(["simulate", "--N", "100000", "--T", "0.001", "--dt", "0.000001"]) == 2
    captured = capsys.readouterr()
    line = _one_error_line(captured.err)
    assert "--N 100000 needs about" in line and "use N <=" in line
    # simulate runs no residual check of the kernel PDEs (that is `hyperno kernel`)
    assert "residual check" not in line and "the controller's kernel solver" in line
    assert captured.out == "" and time.perf_counter() - t0 < 30  # no open-loop run first


def test_scheme_is_refused_for_the_arz_scenario(capsys: pytest.CaptureFixture) -> None:
    assert main(["simulate", "--scenario", "paper-arz", "--scheme", "upwind1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "--scheme applies to the 2x2 scenario only" in line
    assert f"its own finite-volume scheme, {SCENARIOS['paper-arz']().fv_scheme!r}" in line


@pytest.mark.parametrize("argv, scheme", [
    (["--controller", "open-loop", "--T", "0.5"], "2x2 plant scheme upwind2, numpy loop"),
    (["--controller", "open-loop", "--T", "0.5", "--scheme", "upwind1", "--N", "30"],
     "2x2 plant scheme upwind1, numpy loop"),
    (["--scenario", "paper-arz", "--controller", "open-loop", "--T", "3"],
     "ARZ finite-volume scheme {fv}"),
])
def test_simulate_prints_its_configuration_first(argv: list, scheme: str,
                                                 capsys: pytest.CaptureFixture) -> None:
    """One line before the runs: the plant scheme, dt, N and T actually run (the scenario's
    defaults where no option is given, taken here from SCENARIOS)."""
    name = argv[argv.index("--scenario") + 1] if "--scenario" in argv else "paper-2x2"
    sc = SCENARIOS[name]()
    fv = getattr(sc, "fv_scheme", "")
    N = int(argv[argv.index("--N") + 1]) if "--N" in argv else sc.N
    T = float(argv[argv.index("--T") + 1])
    assert main(["simulate", *argv]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first == (f"scenario {name}: {scheme.format(fv=fv)}, dt = {sc.dt:g} s, N = {N}, "
                     f"T = {T:g} s")


@pytest.mark.parametrize("argv", [
    ["bounds", "--scenario", "paper-arz", "--json", "{blocker}/b.json"],
    ["dataset", "--set", "theorem", "--n", "2", "--N", "10", "--out", "{blocker}/ds"],
])
def test_learning_and_bounds_outputs_checked_first(tmp_path: Path, argv: list,
                                                   capsys: pytest.CaptureFixture) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    t0 = time.perf_counter()
    code = main([a.format(blocker=blocker) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "a-file" in err
    assert "Errno" not in err and time.perf_counter() - t0 < 5


def test_train_checks_its_outputs_first_and_takes_debug(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("torch")
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    ds = tmp_path / "ds"
    assert main(["dataset", "--set", "theorem", "--n", "40", "--N", "10", "--out", str(ds),
                 "--workers", "1", "--no-progress"]) == 0
    capsys.readouterr()
    argv = ["train", "--data", str(ds), "--out", str(blocker / "g.pt"), "--epochs", "2",
            "--no-progress"]
    assert main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "--out" in line and "Errno" not in line
    assert main([*argv, "-v"]) == 2  # every subcommand takes --debug: then the traceback
    assert "Traceback" in capsys.readouterr().err
    # a checkpoint is written after every epoch, so a killed run can resume: stop after the
    # first epoch's steps and find the checkpoint of that epoch
    from hyperno.learn import Trainer, load_dataset, make_config
    from hyperno.learn._train import TrainOptions, load_checkpoint

    data = load_dataset(ds)
    t = Trainer(config=make_config("gain", N=10), data=data,
                options=TrainOptions(epochs=3, batch_size=8), progress=False)
    ckpt = tmp_path / "g.pt"
    t.fit(t.steps_per_epoch, checkpoint=ckpt, checkpoint_every=t.steps_per_epoch)
    assert load_checkpoint(ckpt).step == t.steps_per_epoch
