"""The verify room catches ERRATA items 1-3 on its own."""

import dataclasses

import numpy as np
import pytest

import hyperno.discretize.kernels._goursat as goursat
import hyperno.verify._checks as checks
from hyperno import paper_2x2_plant, solve_kernels
from hyperno.symbolic import kernel_rhs, paper_arz
from hyperno.verify import (
    arz_boundary_coefficient,
    identifier_boundary_residual,
    kernel_pde_residual,
    target_system_residual,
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


def _printed_rhs(Ku, Km, c_xi, c4_x, *, form="corrected"):
    return kernel_rhs(Ku, Km, c_xi, c4_x, form="as_printed")


def _drop_km_c4(Ku, Km, c_xi, c4_x, *, form="corrected"):
    c1, c2, c3, c4 = c_xi
    return (c1 - c4_x) * Ku + c3 * Km, c2 * Ku


def _c4_xi_in_ku(Ku, Km, c_xi, c4_x, *, form="corrected"):
    c1, c2, c3, c4 = c_xi
    return (c1 - c4) * Ku + c3 * Km, c2 * Ku + (c4 - c4_x) * Km


def _flip_c4_ku(Ku, Km, c_xi, c4_x, *, form="corrected"):
    c1, c2, c3, c4 = c_xi
    return (c1 + c4_x) * Ku + c3 * Km, c2 * Ku + (c4 - c4_x) * Km


def _flip_c4_km(Ku, Km, c_xi, c4_x, *, form="corrected"):
    c1, c2, c3, c4 = c_xi
    return (c1 - c4_x) * Ku + c3 * Km, c2 * Ku - (c4 - c4_x) * Km


def test_target_system_residual_second_order_for_corrected_kernels() -> None:
    """The paper's plant (c2, c4 varying): the residual of z_t = mu z_x + c4(x) z falls like
    h^2 for the corrected kernels and stays O(1) for the printed ones."""
    plant = paper_2x2_plant()
    good = [target_system_residual(solve_kernels(plant, N, backend="numpy"))
            for N in (50, 100, 200)]
    orders = np.log2(np.array(good[:-1]) / np.array(good[1:]))
    assert np.all(orders > 1.8), (good, orders)
    assert good[-1] < 1e-3
    printed = target_system_residual(solve_kernels(plant, 200, kernel_form="as_printed",
                                                   backend="numpy"))
    assert printed > 0.3 and printed > 300 * good[-1]


@pytest.mark.parametrize("mutant", [_printed_rhs, _drop_km_c4, _c4_xi_in_ku, _flip_c4_ku,
                                    _flip_c4_km])
def test_target_system_residual_catches_kernel_mutations(mutant, monkeypatch) -> None:
    """Each mutation of the kernel right-hand side, patched into the solver and into the
    item-1 check alike (as an edit of ``kernel_rhs`` would), leaves a target-system residual
    far above the corrected kernels'. The solver's implicit 2x2 step at the new point is written
    out in ``point_update``, so a patched solve carries half of the mutation: the margins below
    are conservative (a full mutation, like ``kernel_form="as_printed"``, doubles them)."""
    plant = paper_2x2_plant()
    good = target_system_residual(solve_kernels(plant, 100, backend="numpy"))
    monkeypatch.setattr(goursat, "kernel_rhs", mutant)
    monkeypatch.setattr(checks, "kernel_rhs", mutant)
    bad = target_system_residual(solve_kernels(plant, 100, backend="numpy"))
    assert bad > 0.05 and bad > 25 * good, (bad, good)


def test_target_system_residual_sees_the_boundary_condition_at_xi_0() -> None:
    """The kernels of the same plant with r off by 5 % (so K^m(x, 0) = lam r K^u(x, 0)/mu
    is wrong for the true plant) are caught."""
    plant = paper_2x2_plant()
    sol = solve_kernels(plant, 100, backend="numpy")
    good = target_system_residual(sol)
    other = solve_kernels(dataclasses.replace(plant, r=1.05 * plant.r), 100, backend="numpy")
    bad = target_system_residual(dataclasses.replace(other, plant=plant))
    assert bad > 10 * good, (bad, good)
