"""The verify room catches ERRATA items 1-3 on its own."""

import pytest

from hyperno import paper_2x2_plant, solve_kernels
from hyperno.symbolic import paper_arz
from hyperno.verify import (
    arz_boundary_coefficient,
    identifier_boundary_residual,
    kernel_pde_residual,
)


def test_item1_kernel_form() -> None:
    plant = paper_2x2_plant()
    good = max(kernel_pde_residual(solve_kernels(plant, 200, backend="numpy")))
    bad = max(kernel_pde_residual(solve_kernels(plant, 200, kernel_form="as_printed",
                                                backend="numpy")))
    assert good < 0.1 and bad > 100 * good


def test_item2_identifier_boundary() -> None:
    assert identifier_boundary_residual("corrected") < 1e-12
    assert identifier_boundary_residual("as_printed") > 0.5


def test_item3_arz_boundary_coefficient() -> None:
    r0, numerical, printed = arz_boundary_coefficient(paper_arz())
    assert r0 == pytest.approx(-2.0)
    assert numerical == pytest.approx(r0, rel=1e-8)
    assert abs(printed - r0) > 1.0
