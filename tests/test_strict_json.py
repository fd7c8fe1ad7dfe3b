"""`hyperno.cli._outputs.strict_json`: standard JSON (no NaN / Infinity), values kept."""

import json
import math

import numpy as np

from hyperno.cli._outputs import strict_json
from hyperno.verify.margin._certify import best_epsilon0


def _strict_load(text: str) -> object:
    def refuse(name: str) -> None:
        raise AssertionError(f"non-standard constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_non_finite_floats_become_null_and_the_rest_is_kept() -> None:
    data = {"a": math.nan, "b": [1.5, math.inf, -math.inf, (2, "x")], "c": {"d": None},
            "e": np.float64(np.nan), "f": np.array([0.25, np.inf]), "g": np.int64(3), "h": True}
    out = _strict_load(strict_json(data))
    assert out == {"a": None, "b": [1.5, None, None, [2, "x"]], "c": {"d": None},
                   "e": None, "f": [0.25, None], "g": 3, "h": True}
    # the plain module writes the non-standard constants that this replaces
    assert "NaN" in json.dumps({"a": math.nan})


def test_best_epsilon0_skips_values_written_as_null() -> None:
    eps = {"upper": [{"log10_epsilon0": None, "young_weight": 1.0},
                     {"log10_epsilon0": -3790.1, "young_weight": 1e-4},
                     {"log10_epsilon0": -3800.0, "young_weight": 1e-2, "converged": True}]}
    assert best_epsilon0(_strict_load(strict_json(eps))) == (-3790.1, 1e-4)
    assert best_epsilon0({"upper": [{"log10_epsilon0": None, "young_weight": 1.0}]}) is None
