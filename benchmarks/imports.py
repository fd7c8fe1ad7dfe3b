"""Import-time benchmark: what ``import hyperno``, its rooms and ``hyperno --help`` cost.

``python benchmarks/imports.py`` runs each target in a fresh interpreter with
``python -X importtime`` (best of ``--repeat``, default 5) and prints, per target, the import
time (the sum of the ``cumulative`` entries of the top-level imports that an empty interpreter
does not make), the wall time of the whole process, and which of torch, scipy, matplotlib and
control it imported.
The CLI target runs ``hyperno.cli.main(['--help'])``, as the ``hyperno`` script does.

``--rev REV`` (repeatable) measures git revisions instead of the installed tree: each is
exported (``git archive``) into a temporary folder laid out as the installed package (the rooms
as subfolders of ``hyperno/``) and imported from there, the repetitions interleaved so that
revisions compared in one run share the machine's load.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

TARGETS: dict[str, str] = {
    "import hyperno": "import hyperno",
    "import hyperno.symbolic": "import hyperno.symbolic",
    "import hyperno.discretize": "import hyperno.discretize",
    "hyperno --help": ("import sys, contextlib, io\ntry:\n    from hyperno.cli import main\n"
                       "except ImportError:  # a revision before the CLI package\n"
                       "    from hyperno._cli import main\n"
                       "with contextlib.redirect_stdout(io.StringIO()):\n"
                       "    try:\n        main(['--help'])\n    except SystemExit:\n"
                       "        pass"),
}
HEAVY = ("torch", "scipy", "matplotlib", "control")
ROOMS = ("symbolic", "discretize", "learn", "verify")
REPO = Path(__file__).resolve().parents[1]


def _prefix(tree: Path | None) -> str:
    """Code that makes ``import hyperno`` load ``tree`` (not the editable install)."""
    if tree is None:
        return ""
    return ("import sys\nsys.meta_path[:] = [f for f in sys.meta_path "
            "if type(f).__name__ != '_EditableFinder']\n"
            f"sys.path.insert(0, {str(tree)!r})\n")


def _run(code: str, startup: frozenset[str] = frozenset()
         ) -> tuple[float, float, set[str], set[str]]:
    """(import seconds, wall seconds, packages imported, top-level imports) of one fresh
    interpreter; the import seconds leave out the top-level imports named in ``startup``."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", code], check=True,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    total = 0
    names, top = set(), set()
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = line.split("|")
        if not name.startswith("  "):  # one space after "|" marks a top-level import
            top.add(name.strip())
            if name.strip() not in startup:
                total += int(cumulative)
        names.add(name.strip().split(".")[0])
    return total / 1e6, wall, names, top


def export(rev: str, into: Path) -> Path:
    """Revision ``rev`` laid out as the installed package under ``into``; returns the folder
    to put on ``sys.path``."""
    src, pkg = into / "src", into / "pkg"
    src.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    (pkg / "hyperno").parent.mkdir(parents=True)
    (src / "hyperno").rename(pkg / "hyperno")
    for room in ROOMS:
        (pkg / "hyperno" / room).symlink_to(src / room, target_is_directory=True)
    return pkg


def measure(trees: dict[str, Path | None], repeat: int) -> list[dict]:
    """Best of ``repeat`` runs of each target in each tree; the import time counts the imports
    an empty interpreter (with the same prefix) does not make."""
    startup = {label: frozenset(_run(_prefix(tree) + "pass")[3]) for label, tree in trees.items()}
    runs: dict[tuple[str, str], list] = {}
    for _ in range(repeat):
        for label, tree in trees.items():
            for target, code in TARGETS.items():
                runs.setdefault((label, target), []).append(
                    _run(_prefix(tree) + code, startup[label]))
    rows = []
    for label in trees:
        for target in TARGETS:
            rs = runs[(label, target)]
            rows.append({"tree": label, "target": target,
                         "import_s": min(r[0] for r in rs),
                         "wall_s": min(r[1] for r in rs),
                         "heavy": sorted(h for h in HEAVY if h in rs[0][2])})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per target (best is kept)")
    ap.add_argument("--rev", action="append", default=[],
                    help="a git revision to measure (repeatable); default: the installed tree")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        trees: dict[str, Path | None] = {"installed": None} if not args.rev else {
            rev: export(rev, Path(tmp) / f"rev{i}") for i, rev in enumerate(args.rev)}
        rows = measure(trees, args.repeat)
    print(f"{date.today()}, {platform.python_implementation()} {platform.python_version()}, "
          f"best of {args.repeat}")
    print("| tree | target | import time (-X importtime) | wall time | imports of "
          "torch/scipy/matplotlib/control |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['tree']} | `{r['target']}` | {1e3 * r['import_s']:.0f} ms | "
              f"{1e3 * r['wall_s']:.0f} ms | {', '.join(r['heavy']) or 'none'} |")


if __name__ == "__main__":
    main()
