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
    with pytest.raises(PlantParameterError, match=r"c1\(x\) must return an array of shape"):
        p.sample(np.linspace(0, 1, 11))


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
