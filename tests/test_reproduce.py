"""``hyperno reproduce`` (issue 20): one item end to end, its cache (a second run finds it, a
damaged entry is made again), and the one-line errors for bad input."""

import contextlib
import io
import json

import pytest

from hyperno.cli._main import main

pytest.importorskip("torch")
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _run(args: list[str]) -> tuple[int, str]:
    with contextlib.redirect_stdout(io.StringIO()) as out:
        rc = main(["reproduce", *args])
    return rc, out.getvalue()


@pytest.mark.slow
def test_one_item_its_report_and_its_cache(tmp_path) -> None:
    out = tmp_path / "r"
    rc, text = _run(["--quick", "--only", "fig4", "--out", str(out)])
    assert rc == 0, text
    assert "[1/1] fig4: done in" in text
    png = out / "fig4" / "fig4_kernels.png"
    assert png.is_file() and png.stat().st_size > 10_000
    report = (out / "report.md").read_text()
    assert "fig4/fig4_kernels.png" in report and "ERRATA" in report
    assert (out / "report.html").is_file()
    rec = json.loads((out / ".cache" / "fig4.json").read_text())
    # the network's gain error at the paper's test point, measured by the item
    assert rec["result"]["relative_gain_error"] < 1e-2
    # again: found in the cache, nothing remade
    mtime = png.stat().st_mtime_ns
    rc, text = _run(["--quick", "--only", "fig4", "--out", str(out)])
    assert rc == 0 and "fig4: cached" in text and png.stat().st_mtime_ns == mtime


@pytest.mark.slow
def test_a_damaged_cache_entry_is_said_in_one_line_and_made_again(tmp_path) -> None:
    out = tmp_path / "r"
    rc, text = _run(["--quick", "--only", "fig4", "--out", str(out)])
    png = out / "fig4" / "fig4_kernels.png"
    # a damaged file: one line says so, and the item is made again
    png.write_bytes(b"not a png")
    rc, text = _run(["--quick", "--only", "fig4", "--out", str(out)])
    lines = [ln for ln in text.splitlines() if "cache entry damaged" in ln]
    assert rc == 0 and len(lines) == 1 and "checksum" in lines[0], text
    assert "fig4: done in" in text and png.read_bytes()[:4] == b"\x89PNG"
    # a damaged record: the same
    (out / ".cache" / "fig4.json").write_text("{")
    rc, text = _run(["--quick", "--only", "fig4", "--out", str(out)])
    assert rc == 0 and "unreadable" in text and "fig4: done in" in text


def test_an_item_is_cached_and_a_damaged_record_remade(tmp_path) -> None:
    """A cheap item (the training curves of the shipped models): made, cached on the second run,
    made again under other options; a damaged record is said in one line and remade."""
    out = tmp_path / "c"
    rc, text = _run(["--quick", "--only", "fig3", "--out", str(out)])
    assert rc == 0 and "[1/1] fig3: done in" in text, text
    rc, text = _run(["--quick", "--only", "fig3", "--out", str(out)])
    assert rc == 0 and "fig3: cached" in text, text
    rc, text = _run(["--quick", "--retrain", "--only", "fig3", "--out", str(out)])  # remade
    assert rc == 0 and "fig3: done in" in text, text
    (out / ".cache" / "fig3.json").write_text("{")
    rc, text = _run(["--quick", "--retrain", "--only", "fig3", "--out", str(out)])
    lines = [ln for ln in text.splitlines() if "cache entry damaged" in ln]
    assert len(lines) == 1 and "unreadable" in lines[0] and "done in" in text, text


@pytest.mark.slow
def test_the_certificate_item_reports_the_margin_and_what_is_proved(tmp_path) -> None:
    """The certificate item (about a minute): the shipped gain model's error at the paper's
    test point sits inside the loop's margin there, and the report says which parts are
    proofs and which estimates."""
    out = tmp_path / "cert"
    rc, text = _run(["--quick", "--only", "certificate", "--out", str(out)])
    assert rc == 0 and "[1/1] certificate: done in" in text, text
    report = (out / "report.md").read_text()
    assert "delta_c = " in report and "x inside it" in report
    assert "What is proved:" in report and "Estimated, not proved" in report
    ratio = float(report.split(": ", 1)[1].split("x inside it")[0].rsplit(" ", 1)[-1])
    assert ratio > 10
    assert (out / "certificate" / "certificate.md").is_file()


@pytest.mark.parametrize("args, says", [
    (["--only", "table1,fig99"], "unknown item 'fig99'"),
    (["--only", ","], "unknown item"),
])
def test_bad_input_is_one_line(tmp_path, capsys: pytest.CaptureFixture, args, says) -> None:
    rc, _ = _run([*args, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and says in err[0], err
    assert not (tmp_path / "o").exists()  # refused before anything is written


def test_out_that_is_a_file_is_one_line(tmp_path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    rc, _ = _run(["--quick", "--only", "fig4", "--out", str(f)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "is a file" in err[0], err


@pytest.mark.slow
def test_a_killed_run_resumes_at_the_item_it_was_in(tmp_path) -> None:
    """Kill ``hyperno reproduce`` once its first item is done; the next run finds that item in
    the cache and makes the rest."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "k"
    cmd = [str(Path(sys.executable).with_name("hyperno")), "reproduce", "--quick", "--only",
           "fig3,fig4", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    first = p.stdout.readline()
    p.kill()
    p.wait()
    assert first.startswith("[1/2] fig3: done"), first
    assert not (out / "report.md").exists()
    done = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    assert "[1/2] fig3: cached" in done and "[2/2] fig4: done" in done, done


@pytest.mark.slow
def test_retrain_trains_ppo_for_fig7(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--retrain`` trains PPO (a tiny budget here) and Fig. 7 shows its rollouts."""
    pytest.importorskip("stable_baselines3")
    import hyperno._reproduce as rp

    monkeypatch.setattr(rp, "PPO_BUDGET", {"timesteps": 256, "n_steps": 32, "batch_size": 32,
                                           "T": 0.5})
    out = tmp_path / "p"
    rc, text = _run(["--quick", "--retrain", "--only", "fig7", "--out", str(out)])
    assert rc == 0, text
    rec = json.loads((out / ".cache" / "fig7.json").read_text())["result"]
    assert rec["ppo"] == "trained"
    for w in ("omega2", "omega10"):
        assert rec[w]["ppo_final_norm"] is not None or rec[w]["ppo_blowup"] is not None


def test_items_whose_model_is_not_shipped_are_reported_not_failed(
        tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the ARZ model, Table 2 and the figures that read it say so; the run succeeds."""
    import hyperno._reproduce as rp

    monkeypatch.setattr(rp, "have_model", lambda name: name == rp.GAIN_MODEL)
    out = tmp_path / "m"
    rc, text = _run(["--quick", "--only", "fig9,certificate", "--out", str(out)])
    assert rc == 0, text
    assert "table2: not available in this build (shipped model paper-arz-gain" in text, text
    assert "fig9: not available in this build" in text, text
    report = (out / "report.md").read_text()
    assert "paper-arz-gain (not available in this build)" in report
