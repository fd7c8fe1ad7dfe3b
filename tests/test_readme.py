"""The README's command lines name only options the command has (issue 17, section 3: it listed
``--out`` and ``--json`` for ``simulate``, which has only ``--plot``)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from hyperno.cli._main import build_parser

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def _commands() -> list[str]:
    spans = re.findall(r"`(hyperno [^`]+)`", README)
    spans += re.findall(r"\.venv/bin/(hyperno [^&\n]+)", README)
    return sorted({s.strip() for s in spans if "..." not in s and "|" not in s})


def test_the_readme_has_commands() -> None:
    assert len(_commands()) >= 8, _commands()


def _parser_of(words: list[str]):
    """The (sub)parser of ``hyperno WORDS...`` (``rl train`` included)."""
    parser = build_parser()
    for w in words:
        sub = next((a for a in parser._actions if getattr(a, "choices", None)
                    and isinstance(a.choices, dict) and w in a.choices), None)
        if sub is None:
            break
        parser = sub.choices[w]
    return parser


@pytest.mark.parametrize("line", _commands())
def test_each_option_of_a_readme_command_exists(line: str) -> None:
    words = shlex.split(line)[1:]
    helptext = _parser_of(words).format_help()
    for opt in (w.split("=")[0] for w in words if w.startswith("--")):
        assert re.search(rf"{re.escape(opt)}\b", helptext), (line, opt)


def test_options_the_readme_attributes_to_a_command_exist() -> None:
    """Backticked ``cmd --option`` pairs (``kernel --plot``, ``codegen --out``, ...)."""
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    pairs = set(re.findall(r"`(kernel|simulate|codegen|bounds|train|dataset) (--[a-z-]+)", README))
    assert pairs
    for cmd, opt in pairs:
        assert opt in sub.choices[cmd].format_help(), (cmd, opt)
