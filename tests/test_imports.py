"""The lazy front door: what ``import hyperno`` and each room import, and that every public name
still resolves. Each check runs in a fresh interpreter, since this one has imported everything."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import hyperno


def _modules_after(code: str) -> set[str]:
    """Top-level packages and hyperno modules in ``sys.modules`` after running ``code``."""
    probe = (f"{code}\nimport json, sys\n"
             "print(json.dumps(sorted(m for m in sys.modules if m.startswith('hyperno') or "
             "'.' not in m)))")
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True,
                         text=True).stdout
    return set(json.loads(out.splitlines()[-1]))


HEAVY = ("torch", "scipy", "matplotlib", "control")
ROOMS = ("hyperno.symbolic", "hyperno.discretize", "hyperno.learn", "hyperno.verify")


def test_import_hyperno_imports_no_room_and_no_torch() -> None:
    mods = _modules_after("import hyperno")
    assert not mods & {*HEAVY, *ROOMS}, mods & {*HEAVY, *ROOMS}


def test_import_symbolic_imports_only_what_it_needs() -> None:
    mods = _modules_after("import hyperno.symbolic")
    assert "hyperno.symbolic" in mods and "casadi" in mods
    unwanted = {*HEAVY, "hyperno.discretize", "hyperno.learn", "hyperno.verify"}
    assert not mods & unwanted, mods & unwanted


@pytest.mark.parametrize("code", [
    "import hyperno.discretize",
    "import hyperno.learn",
    "import hyperno.verify",
    "from hyperno import simulate, SCENARIOS, PRESETS, solve_kernels",
    "from hyperno.cli import build_parser; build_parser()",  # what `hyperno --help` builds
])
def test_nothing_before_training_imports_torch(code: str) -> None:
    assert "torch" not in _modules_after(code)


def test_every_public_name_resolves() -> None:
    assert hyperno.__all__ == sorted(hyperno.__all__) and len(hyperno.__all__) >= 20
    for name in hyperno.__all__:
        value = getattr(hyperno, name)
        assert value is not None
        assert name in dir(hyperno)
    code = ("from hyperno import *\nimport hyperno\n"
            "missing = [n for n in hyperno.__all__ if n not in globals()]\n"
            "assert not missing, missing\n"
            "from hyperno import simulate\nfrom hyperno.discretize import simulate as s2\n"
            "assert simulate is s2 and hyperno.simulate is s2\n"
            "assert hyperno.symbolic.Plant2x2 is hyperno.Plant2x2")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_unknown_name_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="module 'hyperno' has no attribute 'simulat'"):
        hyperno.simulat  # noqa: B018
    with pytest.raises(ImportError):
        exec("from hyperno import simulat", {})


def test_dir_shows_the_public_names_only() -> None:
    """dir(hyperno) (and dir of the lazy learn room) lists __all__ and the dunders, not the
    plumbing of its __init__ (TYPE_CHECKING, lazy_attributes) nor private modules."""
    import hyperno.learn
    from hyperno.cli import _main as _cli  # noqa: F401  (a private submodule, now in the namespace)

    for module in (hyperno, hyperno.learn):
        shown = dir(module)
        assert shown == sorted(shown)
        assert set(getattr(module, "__all__", ())) <= set(shown)
        assert not {"TYPE_CHECKING", "lazy_attributes", "annotations"} & set(shown)
        private = [n for n in shown if n.startswith("_") and not n.endswith("__")]
        assert private == [], private
    assert "__version__" in dir(hyperno) and "_cli" not in dir(hyperno)
    assert {"Trainer", "load_dataset"} <= set(dir(hyperno.learn))
