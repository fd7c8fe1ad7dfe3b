"""The common storage function (issue 19, section 4): the solver's P is checked here in float64
by a second route (the Schur complement of the bounded-real matrix), and the infeasibility proof
by the growth of the mixture's matrix exponential."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

import hyperno
from hyperno._validation import ParameterError
from hyperno.verify import stability_margin
from hyperno.verify.margin._common import (
    common_margin,
    hull_obstruction,
    loop_set_matrices,
)
from hyperno.verify.margin._hinf import hinf_norm

# the SDP needs the optional extra ``lmi`` (in dev); the hull and switching refutations do not
needs_cvxpy = pytest.mark.skipif(__import__("importlib").util.find_spec("cvxpy") is None,
                                 reason="cvxpy (extra lmi) not installed")

CENTRE = (4.0, 0.9, 20.5, 10.5)


def schur_form_max_eig(P, gamma, A, B, C, D):  # noqa: ANN001, ANN201
    """Largest eigenvalue of the Riccati form of the bounded-real LMI (the -gamma I output block
    eliminated), and gamma - |D|^2 / gamma (must be > 0)."""
    R = gamma - float((D.T @ D)[0, 0]) / gamma
    S = P @ B + C.T @ D / gamma
    Q = A.T @ P + P @ A + C.T @ C / gamma + S @ S.T / R
    return float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[-1]), R


def assert_storage_function(cm, mats) -> None:  # noqa: ANN001
    gamma = 1.0 / cm.delta_common
    assert np.linalg.eigvalsh(cm.P)[0] > 0
    for A, B, C, D in mats:
        q, R = schur_form_max_eig(cm.P, gamma, A, B, C, D)
        assert q < 0 and R > 0


@needs_cvxpy
def test_one_loop_common_margin_is_its_delta_c_and_its_P_is_a_storage_function():
    plant = hyperno.paper_2x2_plant()
    cm = common_margin([plant], 12)
    assert cm.verified and cm.status == "verified"
    assert cm.delta_common == pytest.approx(stability_margin(plant, 12, discrete=False).delta_c,
                                            rel=1e-4)
    assert_storage_function(cm, loop_set_matrices([plant], 12))
    assert cm.max_eig < -cm.rounding


@needs_cvxpy
def test_two_loops_common_margin_is_below_each_margin_and_verified():
    plants = [hyperno.paper_2x2_plant(CENTRE, r) for r in (3.4, 3.6)]
    mats = loop_set_matrices(plants, 12)
    cm = common_margin(plants, 12)
    assert cm.verified, cm
    single = [stability_margin(p, 12, discrete=False).delta_c for p in plants]
    assert 0 < cm.delta_common <= min(single) * (1 + 1e-9)
    assert cm.delta_common <= cm.hull.delta_upper * (1 + 1e-9)
    assert_storage_function(cm, mats)
    # the LMI is affine in A for this P: the midpoint mixture is covered too
    mid = [0.5 * (x + y) for x, y in zip(mats[0], mats[1], strict=True)]
    assert_storage_function(cm, [mid])
    # a larger gamma^-1 is not certified by this P (it is the optimum, not just any feasible one)
    with pytest.raises(AssertionError):
        assert_storage_function(type(cm)(**{**cm.__dict__, "delta_common":
                                            1.05 * cm.delta_common}), mats)


def test_r_2_and_r_5_have_no_common_storage_function():
    """The box's r range at the centre sigma: a mixture of the two loops' matrices is unstable,
    so no P > 0 satisfies both Lyapunov inequalities (any gamma)."""
    plants = [hyperno.paper_2x2_plant(CENTRE, r) for r in (2.0, 5.0)]
    mats = loop_set_matrices(plants, 20)
    cm = common_margin(plants, 20)
    assert cm.status == "infeasible" and cm.delta_common == 0.0 and cm.P is None
    h = cm.hull
    assert h.proves_infeasible and h.eigenvalue.real > 100 * h.rounding
    a = h.alpha
    i, j = h.pair
    A = a * mats[i][0] + (1 - a) * mats[j][0]
    # both loops are stable, their mixture grows like exp(Re(lambda) t) (a second route)
    for M in (mats[0][0], mats[1][0]):
        assert np.linalg.norm(sla.expm(40.0 * M), 2) < 1.0
    big = np.linalg.norm(sla.expm(200.0 * A), 2)
    rate = np.log(big / np.linalg.norm(sla.expm(100.0 * A), 2)) / 100.0
    assert big > 1e2 and 0.8 < rate / h.eigenvalue.real < 1.2
    assert "no common P" in str(cm)


def test_hull_of_close_loops_is_stable_and_bounds_the_margin():
    mats = loop_set_matrices([hyperno.paper_2x2_plant(CENTRE, r) for r in (3.4, 3.6)], 12)
    h = hull_obstruction(mats, alphas=3)
    assert not h.proves_infeasible and h.eigenvalue.real < 0 and h.mixtures == 3
    assert 0 < h.delta_upper <= min(1 / hinf_norm(*m).gamma for m in mats)


@pytest.mark.parametrize(("kw", "name"), [({"eps": 0.0}, "eps"), ({"solver": "MOSEK"}, "solver")])
def test_bad_input_names_the_parameter(kw, name):
    with pytest.raises(ParameterError) as exc:
        common_margin([hyperno.paper_2x2_plant()], 12, **kw)
    assert exc.value.name == name


def test_no_plants_is_an_error():
    with pytest.raises(ParameterError, match="plants"):
        common_margin([], 12)


def test_switching_between_r_2_and_r_5_destabilizes_the_exact_gain_loop():
    """A parameter path inside the box along which the loop grows with zero gain error: no
    storage function of any form, no positive common margin. Checked by integrating the switched
    ODE (solve_ivp, a second route) over five periods."""
    from scipy.integrate import solve_ivp

    from hyperno.verify.margin._common import switching_growth

    mats = loop_set_matrices([hyperno.paper_2x2_plant(CENTRE, r) for r in (2.0, 5.0)], 20)
    sw = switching_growth(mats, periods=(1.0,), duties=(0.5,))
    assert sw.unstable and sw.rho > 2.0 and sw.rate > 0.5, sw
    A1, A2 = mats[0][0], mats[1][0]
    Phi = sla.expm(0.5 * A2) @ sla.expm(0.5 * A1)
    w, V = np.linalg.eig(Phi)
    q = np.real(V[:, int(np.argmax(np.abs(w)))])
    q0 = q / np.linalg.norm(q)
    x = q0.copy()
    for _ in range(5):
        for A in (A1, A2):
            x = solve_ivp(lambda t, y, A=A: A @ y, (0.0, 0.5), x, rtol=1e-10, atol=1e-12,
                          method="DOP853").y[:, -1]
    # a real start in a complex pair's plane grows like rho^5 up to the pair's phase
    assert np.linalg.norm(x) > 0.2 * sw.rho ** 5 > 1.0
    # each loop alone decays over the same time
    for A in (A1, A2):
        assert np.linalg.norm(sla.expm(5.0 * A) @ q0) < 1.0


def test_a_stable_hull_with_a_growing_switching_is_refuted_without_the_sdp():
    """r = 2.75 and 4.25 (centre sigma, N = 20): every mixture is Hurwitz, but switching every
    half second grows; common_margin says so instead of returning a solver failure."""
    plants = [hyperno.paper_2x2_plant(CENTRE, r) for r in (2.75, 4.25)]
    cm = common_margin(plants, 20)
    assert not cm.hull.proves_infeasible and cm.hull.eigenvalue.real < 0
    assert cm.status == "unstable switching" and cm.switching.unstable
    assert cm.switching.rho > 1.1 and cm.delta_common == 0.0
    assert "no storage function of any form" in str(cm)


@pytest.mark.parametrize("missing", ["cvxpy", "clarabel"])
def test_without_the_lmi_extra_the_sdp_says_so_in_one_line(monkeypatch, missing):
    """cvxpy (or the solver) missing: one MissingExtraError (an ImportError) naming the extra,
    not a ModuleNotFoundError from inside the solve."""
    from hyperno._validation import MissingExtraError

    monkeypatch.setitem(sys.modules, missing, None)  # `import missing` raises ImportError
    with pytest.raises(MissingExtraError) as exc:
        common_margin([hyperno.paper_2x2_plant()], 12)
    msg = str(exc.value)
    assert isinstance(exc.value, ImportError) and "\n" not in msg
    assert "pip install -e '.[lmi]'" in msg and missing in msg and "common_margin" in msg


def test_without_the_lmi_extra_nothing_is_assembled_when_the_sdp_is_certain(monkeypatch):
    """hull and switching off: the SDP is certain, so the error comes before any loop is
    assembled."""
    from hyperno._validation import MissingExtraError
    from hyperno.verify.margin import _common

    def no_work(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("loops assembled before the extra was checked")

    monkeypatch.setitem(sys.modules, "cvxpy", None)
    monkeypatch.setattr(_common, "loop_set_matrices", no_work)
    with pytest.raises(MissingExtraError, match=r"\.\[lmi\]"):
        _common.common_margin([hyperno.paper_2x2_plant()], 12, hull=False, switching=False)


def test_without_the_lmi_extra_the_hull_refutation_still_works(monkeypatch):
    """The hull scan needs no cvxpy: r = 2 and 5 are still refuted without it."""
    monkeypatch.setitem(sys.modules, "cvxpy", None)
    plants = [hyperno.paper_2x2_plant(CENTRE, r) for r in (2.0, 5.0)]
    assert common_margin(plants, 20).status == "infeasible"


def test_margin_common_benchmark_without_the_extra_prints_one_line(monkeypatch, capsys):
    """benchmarks/margin_common.py: exit 2 and one line on stderr before any table header."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "margin_common.py"
    spec = importlib.util.spec_from_file_location("margin_common", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setitem(sys.modules, "cvxpy", None)
    assert mod.main(["--smoke"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("margin_common: common_margin") and "pip install -e '.[lmi]'" in err
