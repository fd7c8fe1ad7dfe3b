"""The ground-floor checks: one message shape, the field named, the error type kept."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from hyperno._validation import (
    HypernoError,
    ParameterError,
    check_choice,
    check_int,
    check_interval,
    check_positive,
    check_real,
    check_sequence,
)


class RoomError(ParameterError):
    pass


def test_parameter_error_names_field_value_and_range() -> None:
    with pytest.raises(ParameterError) as info:
        check_positive("dt", -0.5)
    err = info.value
    assert (err.name, err.value, err.allowed) == ("dt", -0.5, "finite and > 0")
    assert str(err) == "dt = -0.5 is out of range; allowed: finite and > 0."
    assert isinstance(err, ValueError) and isinstance(err, HypernoError)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 0.0, True, "1", None])
def test_check_positive_refuses(bad: object) -> None:
    with pytest.raises(ParameterError, match="^x "):
        check_positive("x", bad)


def test_check_real_bounds_and_types() -> None:
    assert check_real("a", np.float32(0.5), low=0, high=1) == 0.5
    assert isinstance(check_real("a", np.int64(1), low=0, high=1), float)
    with pytest.raises(ParameterError, match=r"allowed: finite, >= 0 and < 1"):
        check_real("a", 1, low=0, high=1, high_open=True)
    assert check_positive("z", 0, allow_zero=True) == 0.0


def test_error_class_is_kept() -> None:
    with pytest.raises(RoomError):
        check_int("N", 2.0, low=1, error=RoomError)
    with pytest.raises(RoomError, match=r"N = 0 is out of range; allowed: an integer >= 1"):
        check_int("N", 0, low=1, error=RoomError)
    assert check_int("N", np.int32(7), low=1, high=10) == 7
    with pytest.raises(ParameterError, match="1 <= N <= 10"):
        check_int("N", 11, low=1, high=10)


def test_choice_lists_every_option() -> None:
    assert check_choice("scheme", "upwind1", ("upwind1", "upwind2")) == "upwind1"
    with pytest.raises(ParameterError, match=r"one of 'upwind1', 'upwind2'"):
        check_choice("scheme", "upwind3", ("upwind1", "upwind2"))


def test_interval_and_sequence() -> None:
    assert check_interval("r", (2, 5)) == (2.0, 5.0)
    with pytest.raises(ParameterError, match="low < high"):
        check_interval("r", (5, 2))
    with pytest.raises(ParameterError, match=r"r\[1\]"):
        check_interval("r", (2, float("nan")))
    with pytest.raises(ParameterError, match="pair"):
        check_interval("r", 3.0)
    assert check_sequence("g", [1, 2], 2, check_positive) == (1.0, 2.0)
    with pytest.raises(ParameterError, match="must have 3 values; got 2"):
        check_sequence("g", [1, 2], 3, check_positive)
    with pytest.raises(ParameterError, match=r"g\[1\] = -2"):
        check_sequence("g", [1, -2], 2, check_positive)


def test_imports_nothing_of_the_package() -> None:
    code = ("import sys, importlib.util, pathlib; import hyperno; "
            "p = pathlib.Path(hyperno.__file__).with_name('_validation.py'); "
            "src = p.read_text(); "
            "assert 'import hyperno' not in src and 'from hyperno' not in src and "
            "'from .' not in src")
    subprocess.run([sys.executable, "-c", code], check=True)
