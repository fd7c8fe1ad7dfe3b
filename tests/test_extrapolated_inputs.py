"""``hyperno.discretize.extrapolated_gains`` and ``ExtrapolatedKernels``: every bad input is one
``ParameterError`` naming the argument and its allowed range, raised before any solver is built
or marched; a nested list of numbers is converted (``array_like``) and gives the array's gains
bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import hyperno
from hyperno import ParameterError
from hyperno._validation import ParameterTypeError
from hyperno.discretize import ExtrapolatedKernels, GridError, KernelSolver, extrapolated_gains

N = 20


@pytest.fixture(scope="module")
def solver() -> KernelSolver:
    return KernelSolver(1.0, 1.0, N, "corrected", "compiled")


@pytest.fixture(scope="module")
def c() -> np.ndarray:
    plant = hyperno.paper_2x2_plant((4.0, 1.0, 20.0, 10.0), 3.0)
    return plant.sample(np.arange(N + 1) / N)


def test_a_nested_list_and_a_0d_r_give_the_arrays_gains(solver, c):
    ref = extrapolated_gains(solver, c, 3.0)
    for got in (extrapolated_gains(solver, c.tolist(), 3.0),
                extrapolated_gains(solver, c, np.array(3.0)),
                ExtrapolatedKernels(solver).gains(c.tolist(), 3.0)):
        assert len(got) == 2
        assert all(np.array_equal(a, b) for a, b in zip(got, ref, strict=True))


def _bad_inputs(c):
    ragged = [list(row) for row in c]
    ragged[2] = ragged[2][:-1]
    return [
        ("c", c[:, :11], "shape (4, 21)"),
        ("c", c[0], "shape (4, 21)"),
        ("c", ragged, "real numbers of shape (4, 21)"),
        ("c", [["a"] * (N + 1)] * 4, "real numbers of shape (4, 21)"),
        ("c", c * (1 + 1j), "real numbers of shape (4, 21)"),
        ("c", np.where(np.arange(N + 1) == 5, np.nan, c), "finite entries"),
        ("c", np.where(np.arange(N + 1) == 7, np.inf, c), "finite entries"),
        ("r", "3", "a real number"),
        ("r", True, "a real number"),
        ("r", np.array([3.0]), "a real number"),
        ("r", float("nan"), "finite"),
        ("r", None, "a real number"),
    ]


@pytest.mark.parametrize("case", range(12))
def test_each_bad_input_is_named_before_any_work(solver, c, case, monkeypatch):
    from hyperno.discretize.kernels import _richardson

    name, value, allowed = _bad_inputs(c)[case]

    def no_work(*args, **kwargs):  # the half-grid solver and the marches must not be reached
        raise AssertionError("work started before the inputs were checked")

    monkeypatch.setattr(_richardson, "_cached_solver", no_work)
    monkeypatch.setattr(_richardson, "march_c", no_work)
    args = {"c": c, "r": 3.0, name: value}
    for call in (lambda: extrapolated_gains(solver, args["c"], args["r"]),
                 lambda: ExtrapolatedKernels(solver).gains(args["c"], args["r"])):
        with pytest.raises(ParameterError) as err:
            call()
        assert err.value.name == name and allowed in err.value.allowed
        assert str(err.value).startswith(f"{name} ")  # one line that names it first


def test_solver_and_grid_are_checked(c):
    for bad in (None, "solver", hyperno.ExactKernels.for_grid(1.0, 1.0, N)):
        with pytest.raises(ParameterTypeError) as err:
            extrapolated_gains(bad, c, 3.0)
        assert err.value.name == "solver" and "KernelSolver" in str(err.value)
        with pytest.raises(ParameterTypeError) as err:   # on construction, not at gains()
            ExtrapolatedKernels(bad)
        assert err.value.name == "solver"
    for n, fix in ((21, 20), (2, 4), (3, 4)):
        with pytest.raises(GridError) as err:
            ExtrapolatedKernels.for_grid(1.0, 1.0, n)
        assert err.value.name == "N" and f"use N = {fix}" in str(err.value)
        with pytest.raises(GridError):
            extrapolated_gains(KernelSolver(1.0, 1.0, n), np.zeros((4, n + 1)), 0.5)
