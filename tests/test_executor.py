"""hyperno._executor.run_tasks, the executor of dataset generation and of the bounds."""

import operator

import pytest

from hyperno._executor import run_tasks
from hyperno._validation import ParameterError


def test_in_process_results_carry_their_task_index() -> None:
    out = list(run_tasks(operator.pow, [(2, 3), (3, 2), (5, 0)]))
    assert out == [(0, 8), (1, 9), (2, 1)]
    assert dict(run_tasks(operator.pow, [(2, 3), (3, 2)], progress="tasks")) == {0: 8, 1: 9}


def test_bad_workers_and_failing_tasks() -> None:
    with pytest.raises(ParameterError, match="workers"):
        list(run_tasks(operator.pow, [(2, 3)], workers=0))
    with pytest.raises(ZeroDivisionError):
        list(run_tasks(operator.truediv, [(1, 0)]))
