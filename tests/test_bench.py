"""``hyperno._bench``: the timing the benchmarks and ``hyperno reproduce`` share (the best
block, on a clock the test controls) and the one-line exit of a script whose extra is
missing."""

from __future__ import annotations

import pytest

from hyperno import _bench
from hyperno._validation import MissingExtraError


class _Clock:
    """A clock that moves only when ``f`` is called, by the next of ``durations``."""

    def __init__(self, durations: list[float]) -> None:
        self.t, self.durations, self.calls = 0.0, list(durations), 0

    def now(self) -> float:
        return self.t

    def f(self) -> None:
        self.t += self.durations[self.calls]
        self.calls += 1


def test_best_block_is_the_least_disturbed_block(monkeypatch) -> None:
    # a first (sizing) call, then 3 blocks of 2 calls: means 2, 2.5 and 5.25 per call
    clock = _Clock([5.0, 1.0, 3.0, 4.0, 1.0, 0.5, 10.0])
    monkeypatch.setattr(_bench.time, "perf_counter", clock.now)
    assert _bench.best_block_seconds(clock.f, reps=2, blocks=3) == 2.0
    assert clock.calls == 7


def test_blocks_and_calls_per_block_from_the_budget(monkeypatch) -> None:
    # 1 ms a call: 2 calls a block (BLOCK_S = 2 ms); a budget of 20 ms gives 10 blocks
    clock = _Clock([1e-3] * 1000)
    monkeypatch.setattr(_bench.time, "perf_counter", clock.now)
    assert _bench.best_block_seconds(clock.f, budget=0.02) == pytest.approx(1e-3)
    assert clock.calls == 1 + 10 * 2
    # at least 3 blocks however small the budget, at most max_blocks however large
    for budget, max_blocks, blocks in ((1e-9, 101, 3), (100.0, 101, 101), (100.0, 7, 7)):
        clock = _Clock([1e-3] * 1000)
        monkeypatch.setattr(_bench.time, "perf_counter", clock.now)
        _bench.best_block_seconds(clock.f, budget=budget, max_blocks=max_blocks)
        assert clock.calls == 1 + blocks * 2


def test_missing_extra_is_one_line_and_exit_2(capsys) -> None:
    def missing() -> None:
        raise MissingExtraError("the thing needs the extra: pip install -e '.[x]'")

    assert _bench.missing_extra_exit("script", missing) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == "script: the thing needs the extra: pip install -e '.[x]'\n"
    seen = []
    assert _bench.missing_extra_exit("script", lambda *a: seen.append(a), "x", 2) is None
    assert capsys.readouterr() == ("", "") and seen == [("x", 2)]

    def broken() -> None:
        raise RuntimeError("not a missing extra")

    with pytest.raises(RuntimeError):  # anything else is not turned into exit 2
        _bench.missing_extra_exit("script", broken)
