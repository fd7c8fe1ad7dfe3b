"""What the benchmark scripts (``benchmarks/*.py``) and ``hyperno reproduce`` share: the time of
one call on a shared machine, and the one-line exit of a script whose optional extra is missing.

Here, in the package, rather than beside the scripts: the tests load a script by its path
(``importlib.util.spec_from_file_location``), where a sibling module of ``benchmarks/`` is not
importable.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from hyperno._validation import MissingExtraError

BLOCK_S = 2e-3
"""Target length (s) of one timed block when the repetitions per block are not given."""


def best_block_seconds(f: Callable[[], object], *, reps: int | None = None,
                       blocks: int | None = None, budget: float = 1.0,
                       max_blocks: int = 101) -> float:
    """Seconds per call of ``f``: the best of ``blocks`` blocks of ``reps`` calls each (on a
    shared machine the least disturbed block; a median of long blocks measures the neighbours).

    Parameters
    ----------
    f : callable
        Called with no arguments; called once first (untimed in the result: it sizes ``reps``).
    reps : int, optional
        Calls per block; default as many as take about :data:`BLOCK_S`.
    blocks : int, optional
        Blocks; default as many as fit in ``budget`` seconds, between 3 and ``max_blocks``.
    budget : float
        Seconds for all the blocks when ``blocks`` is not given.
    max_blocks : int
        The most blocks ``budget`` may give.
    """
    t0 = time.perf_counter()
    f()
    one = max(time.perf_counter() - t0, 1e-7)
    if reps is None:
        reps = max(1, int(BLOCK_S / one))
    if blocks is None:
        blocks = int(min(max_blocks, max(3, budget / (reps * one))))
    best = float("inf")
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(reps):
            f()
        best = min(best, (time.perf_counter() - t0) / reps)
    return best


def missing_extra_exit(prog: str, require: Callable[..., object], *args: object) -> int | None:
    """Call ``require(*args)`` (a check such as :func:`hyperno.rl.require_rl`); if it raises
    :class:`~hyperno._validation.MissingExtraError`, print ``"<prog>: <message>"`` as one line on
    stderr and return 2 (the exit status of bad input), else return None.

    A script calls it before printing anything::

        rc = missing_extra_exit("ppo_search", require_rl, "benchmarks/ppo_search.py")
        if rc is not None:
            return rc
    """
    try:
        require(*args)
    except MissingExtraError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    return None
