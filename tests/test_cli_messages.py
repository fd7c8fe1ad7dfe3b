"""One clear line for what a new user gets wrong (issue 17, section 2): a file that is not a
checkpoint given as ``--model``, and ``rl train --out`` on a file or into a dataset folder."""

from __future__ import annotations

import fractions
import json

import numpy as np
import pytest

from hyperno.cli._main import main

torch = pytest.importorskip("torch")


def _one_error_line(capsys: pytest.CaptureFixture) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hyperno: error: "), lines
    return lines[0]


def _not_checkpoints(tmp_path):
    text = tmp_path / "t.pt"
    text.write_text("hello\n")
    js = tmp_path / "j.pt"
    js.write_text(json.dumps({"format": "hyperno-deeponet"}))
    raw = tmp_path / "r.pt"
    raw.write_bytes(np.random.default_rng(0).bytes(2000))
    obj = tmp_path / "o.pt"  # a real torch file whose pickle needs a class: not plain data
    torch.save({"x": fractions.Fraction(1, 3)}, obj)
    return [text, js, raw, obj]


@pytest.mark.parametrize("command", [
    ["simulate", "--controller", "adaptive-no", "--N", "20", "--T", "0.1", "--model"],
    ["codegen", "--model"],
])
def test_a_file_that_is_not_a_checkpoint_is_one_line(command, tmp_path, capsys) -> None:
    for path in _not_checkpoints(tmp_path):
        argv = command + [str(path)]
        if command[0] == "codegen":
            argv += ["--out", str(tmp_path / "c")]
        assert main(argv) == 2, path
        msg = _one_error_line(capsys)
        assert f"checkpoint {path} cannot be read" in msg, msg
        assert "not a checkpoint written by 'hyperno train'" in msg, msg
        # torch's advice to load with weights_only=False would run the file's code: not given
        assert "weights_only" not in msg, msg
    assert not (tmp_path / "c").exists()


def test_rl_train_out_must_be_a_folder_of_its_own(tmp_path, capsys) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["rl", "train", "--out", str(f), "--timesteps", "64"]) == 2
    msg = _one_error_line(capsys)
    assert f"--out {f} cannot be used as a folder" in msg and "Errno" not in msg
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "manifest.json").write_text("{}")
    assert main(["rl", "train", "--out", str(ds), "--timesteps", "64"]) == 2
    assert f"--out {ds} holds a dataset" in _one_error_line(capsys)
    assert sorted(p.name for p in ds.iterdir()) == ["manifest.json"]  # no seed0/ inside


def _all_parsers():
    from hyperno.cli._main import build_parser

    todo, seen = [build_parser()], []
    while todo:
        p = todo.pop()
        seen.append(p)
        for a in p._actions:
            if isinstance(getattr(a, "choices", None), dict):
                todo.extend(a.choices.values())
    return seen


def test_no_help_states_its_default_twice() -> None:
    """``dataset --help`` printed "(default 0) (default: 0)"."""
    for p in _all_parsers():
        for line in p.format_help().split("\n  -"):
            flat = " ".join(line.split())
            assert not ("(default " in flat and "(default: " in flat), (p.prog, flat)


def test_dataset_n_names_every_set() -> None:
    from hyperno.learn._sampling import GENERATORS

    p = next(p for p in _all_parsers() if p.prog.endswith(" dataset"))
    helptext = " ".join(next(a for a in p._actions if a.dest == "n").help.split())
    for name in GENERATORS:
        assert f"({name})" in helptext, (name, helptext)


def test_kernel_says_what_residual_is_acceptable(capsys) -> None:
    assert main(["kernel", "--N", "20", "--backend", "numpy"]) == 0
    out = capsys.readouterr().out
    assert "residual of the corrected kernel PDEs" in out
    assert "acceptable: a second-order residual, about 4x smaller each time N doubles" in out
