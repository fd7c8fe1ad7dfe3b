"""Import-time benchmark: what ``import hyperno``, its rooms and ``hyperno --help`` cost.

``python benchmarks/imports.py`` runs each target in a fresh interpreter with
``python -X importtime`` (best of ``--repeat``, default 5) and prints, per target, the import
time (the sum of the top-level ``cumulative`` entries minus those of an empty ``python -c pass``),
the wall time of the whole process, and whether torch, scipy, matplotlib and control were
imported. The CLI target runs ``hyperno._cli.main(['--help'])``, as the ``hyperno`` script does.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import time
from datetime import date

TARGETS: dict[str, str] = {
    "import hyperno": "import hyperno",
    "import hyperno.symbolic": "import hyperno.symbolic",
    "import hyperno.discretize": "import hyperno.discretize",
    "hyperno --help": ("import sys, contextlib, io\nfrom hyperno._cli import main\n"
                       "with contextlib.redirect_stdout(io.StringIO()):\n"
                       "    try:\n        main(['--help'])\n    except SystemExit:\n"
                       "        pass"),
}
HEAVY = ("torch", "scipy", "matplotlib", "control")


def _run(code: str) -> tuple[float, float, set[str]]:
    """(import seconds, wall seconds, top-level packages imported) of one fresh interpreter."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", code], check=True,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    total = 0
    names = set()
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = line.split("|")
        if not name.startswith("  "):  # one space after "|" marks a top-level import
            total += int(cumulative)
        names.add(name.strip().split(".")[0])
    return total / 1e6, wall, names


def measure(repeat: int) -> list[dict]:
    """Best of ``repeat`` runs of each target; import time net of an empty interpreter."""
    base = min(_run("pass")[0] for _ in range(repeat))
    rows = []
    for label, code in TARGETS.items():
        runs = [_run(code) for _ in range(repeat)]
        rows.append({"target": label, "import_s": min(r[0] for r in runs) - base,
                     "wall_s": min(r[1] for r in runs),
                     "heavy": sorted(h for h in HEAVY if h in runs[0][2])})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per target (best is kept)")
    args = ap.parse_args()
    rows = measure(args.repeat)
    print(f"{date.today()}, {platform.python_implementation()} {platform.python_version()}, "
          f"best of {args.repeat}")
    print("| target | import time (-X importtime) | wall time | imports of torch/scipy/"
          "matplotlib/control |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| `{r['target']}` | {1e3 * r['import_s']:.0f} ms | {1e3 * r['wall_s']:.0f} ms | "
              f"{', '.join(r['heavy']) or 'none'} |")


if __name__ == "__main__":
    main()
