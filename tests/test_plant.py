"""Problem definitions: validation with errors that name the field (issue 2, item 2 and 10d)."""

import math

import numpy as np
import pytest

from hyperno import ParameterRates, Plant2x2, PlantParameterError


@pytest.mark.parametrize("field,value", [
    ("lam", 0.0), ("lam", -1.0), ("lam", math.inf), ("lam", math.nan), ("lam", "1"),
    ("mu", 0), ("mu", -2.5), ("mu", math.nan), ("mu", None),
    ("r", math.inf), ("r", math.nan), ("r", "4"),
])
def test_bad_scalar_names_the_field(field: str, value: object) -> None:
    kwargs = {"lam": 1.0, "mu": 1.0, "r": 1.0, field: value}
    with pytest.raises((PlantParameterError, TypeError)) as exc:
        Plant2x2(**kwargs)
    assert field in str(exc.value)


@pytest.mark.parametrize("value,fragment", [
    (np.array([0.0, np.nan, 1.0]), "finite"),
    (np.zeros((3, 3)), "1-D"),
    (np.array([1.0]), "length"),
    ("abc", "callable"),
    (True, "bool"),
])
def test_bad_coefficient_names_the_field(value: object, fragment: str) -> None:
    with pytest.raises(PlantParameterError) as exc:
        Plant2x2(lam=1.0, mu=1.0, c2=value, r=0.0)
    assert "c2" in str(exc.value) and fragment in str(exc.value)


def test_callable_coefficient_checked_on_sampling() -> None:
    p = Plant2x2(lam=1.0, mu=1.0, c3=lambda x: np.where(x > 0.5, np.inf, x), r=0.0)
    with pytest.raises(PlantParameterError, match="c3"):
        p.sample(np.linspace(0, 1, 11))
    p = Plant2x2(lam=1.0, mu=1.0, c1=lambda x: np.ones(3), r=0.0)
    with pytest.raises(PlantParameterError,
                       match=r"c1\(x\) returned an array of shape \(3,\) for x of shape \(11,\); "
                             r"it must return an array of shape \(11,\)"):
        p.sample(np.linspace(0, 1, 11))


@pytest.mark.parametrize("returned,fragment", [
    (None, "c3(x) returned None"),
    ("abc", "c3(x) returned str 'abc'"),
    ({"a": 1.0}, "c3(x) returned dict {'a': 1.0}"),
    ([1.0, 2.0], "c3(x) returned an array of shape (2,)"),
    (np.ones((11, 1)), "c3(x) returned an array of shape (11, 1)"),
    (1j, "c3(x) returned complex values"),
    (True, "c3(x) returned the bool True"),
    (["1", "2"], "c3(x) returned list ['1', '2']"),
])
def test_callable_coefficient_says_what_it_returned(returned: object, fragment: str) -> None:
    """A coefficient function returning None (said "nan at x = 0" before), a string, a dict
    (said "raised ValueError/TypeError": it raised nothing), a wrong shape or complex values:
    the message says what it returned and what it must return."""
    p = Plant2x2(lam=1.0, mu=1.0, c3=lambda x: returned, r=0.0)
    with pytest.raises(PlantParameterError) as exc:
        p.sample(np.linspace(0, 1, 11))
    msg = str(exc.value)
    assert fragment in msg and "must return an array of shape (11,)" in msg
    assert "nan" not in msg and "raised" not in msg
    from hyperno import solve_kernels

    with pytest.raises(PlantParameterError, match=r"c3\(x\) returned"):
        solve_kernels(p, 10, backend="numpy")


def test_callable_coefficient_accepted_returns() -> None:
    """Scalars, ints, lists and object arrays of numbers are still taken as values."""
    x = np.linspace(0, 1, 5)
    for ret, want in [(2, np.full(5, 2.0)), ([0, 1, 2, 3, 4], np.arange(5.0)),
                      (np.arange(5, dtype=object), np.arange(5.0)), (np.float32(0.5), 0.5 + 0 * x)]:
        got = Plant2x2(lam=1.0, mu=1.0, c1=lambda x, r=ret: r).sample(x)[0]
        assert got.dtype == np.float64 and np.array_equal(got, want)
    with pytest.raises(PlantParameterError, match=r"c1\(x\) must be finite on \[0, 1\]; it is "
                                                  r"nan at x = 0.25"):
        Plant2x2(lam=1.0, mu=1.0, c1=lambda x: np.where(x == 0.25, np.nan, x)).sample(x)


def test_samples_resampled_with_cubic_spline() -> None:
    xs = np.linspace(0, 1, 41)
    p = Plant2x2(lam=1.0, mu=2.0, c4=np.sin(3 * xs), r=0.5)
    x = np.linspace(0, 1, 101)
    assert np.abs(p.sample(x)[3] - np.sin(3 * x)).max() < 1e-5
    assert np.array_equal(p.sample(xs)[3], np.sin(3 * xs))


def test_rates_validated() -> None:
    with pytest.raises(PlantParameterError, match="r_t"):
        ParameterRates(r_t=math.nan)
    with pytest.raises(PlantParameterError, match="c4_t"):
        ParameterRates(c4_t=np.array([1.0, math.inf]))
