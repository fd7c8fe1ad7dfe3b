"""Symbolic kernel equations: forms and the time-differentiated system."""

import numpy as np
import pytest

from hyperno.symbolic import (
    kernel_equations,
    kernel_rate_equations,
    kernel_rate_rhs,
    kernel_rhs,
)


def test_forms_agree_only_for_constant_c4() -> None:
    rng = np.random.default_rng(0)
    Ku, Km, c1, c2, c3 = rng.normal(size=(5, 50))
    c4 = np.full(50, 0.7)
    a = kernel_rhs(Ku, Km, (c1, c2, c3, c4), 0.7, form="corrected")
    b = kernel_rhs(Ku, Km, (c1, c2, c3, c4), 0.7, form="as_printed")
    assert np.allclose(a, b, rtol=0, atol=1e-14)
    c4 = rng.normal(size=50)
    a = kernel_rhs(Ku, Km, (c1, c2, c3, c4), 0.1, form="corrected")
    b = kernel_rhs(Ku, Km, (c1, c2, c3, c4), 0.1, form="as_printed")
    assert np.abs(np.array(a) - np.array(b)).max() > 0.1


@pytest.mark.parametrize("form", ["corrected", "as_printed"])
def test_rate_rhs_matches_casadi_derivative(form: str) -> None:
    """The hand-written B2a right-hand side equals CasADi's forward derivative of the kernel RHS."""
    f = kernel_equations(form)  # type: ignore[arg-type]
    ft = kernel_rate_equations(form)  # type: ignore[arg-type]
    rng = np.random.default_rng(1)
    for _ in range(20):
        v, vt = rng.normal(size=7), rng.normal(size=7)
        ref = [float(o) for o in ft(*v, *vt)]
        got = kernel_rate_rhs((vt[0], vt[1]), (v[0], v[1]), tuple(v[2:6]), v[6], tuple(vt[2:6]),
                              vt[6], form=form)  # type: ignore[arg-type]
        assert np.allclose(ref, got, rtol=1e-13, atol=1e-13)
        assert np.allclose([float(o) for o in f(*v)],
                           kernel_rhs(v[0], v[1], tuple(v[2:6]), v[6], form=form),  # type: ignore
                           rtol=1e-13)
