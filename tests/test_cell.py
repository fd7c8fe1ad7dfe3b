"""The sound cell certificate (``verify/margin/_cell.py``): its perturbation model equals the
loop at every point of a cell, its bounds contain dense samples, proved cells have only stable
frozen loops, an injected error above the bound is not proved, and the channel norms agree
with a frequency sweep and the Hamiltonian test; the gradient search's network Jacobian."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

torch = pytest.importorskip("torch")

import hyperno  # noqa: E402
from hyperno.verify import PAPER_BOX  # noqa: E402
from hyperno.verify.margin._cell import (  # noqa: E402
    allowed_gain_deviation,
    cell_certificate,
    centre_channels,
    channel_norms,
    directional_channels,
    spectral_radius,
)
from hyperno.verify.margin._certify import (  # noqa: E402
    _network_deviation,
    network_affine,
    network_interval,
    paper_coefficient_ranges,
)
from hyperno.verify.margin._hinf import _axis_frequencies, _hamiltonian, sigma_max  # noqa: E402
from hyperno.verify.margin._margin import loop_matrices, stability_margin  # noqa: E402

N = 20
X = np.arange(N + 1) / N
NAMES = tuple(PAPER_BOX)
LO = np.array([PAPER_BOX[k][0] for k in NAMES])
HI = np.array([PAPER_BOX[k][1] for k in NAMES])
EXACT = hyperno.ExactKernels.for_grid(1.0, 1.0, N)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def net():
    from hyperno.learn._pretrained import resolve_model
    from hyperno.learn._provider import NetworkKernels
    from hyperno.learn._train import load_checkpoint

    torch.set_num_threads(1)
    return NetworkKernels(load_checkpoint(resolve_model("paper-2x2-gain")).model,
                          on_ood="count", backend="numpy")


def _plant(p):
    return hyperno.paper_2x2_plant(tuple(p[:4]), p[4])


def _exact(p):
    pl = _plant(p)
    return np.concatenate(EXACT.gains(pl.sample(X), pl.r))


def _perturbations(pc, p, g, split):
    """The exact perturbation blocks at ``p`` (network gains ``g``) around the centre ``pc``."""
    n = N + 1
    dc = _plant(p).sample(X) - _plant(pc).sample(X)
    if split == "combined":
        rows = np.concatenate([np.arange(1, n), n + np.arange(N)])
        full = np.block([[np.diag(dc[0]), np.diag(dc[1])], [np.diag(dc[2]), np.diag(dc[3])]])
        coef = [full[rows]]
    else:
        coef = [np.diag(dc[0][1:]), np.diag(dc[1][1:]), np.diag(dc[2][:N]), np.diag(dc[3][:N])]
    d = g - _exact(pc)
    return coef, np.array([[p[4] - pc[4]]]), (d / np.sqrt(N))[None, :]


@pytest.mark.parametrize("split", ["combined", "per-coefficient"])
def test_channels_close_to_the_loop_at_every_point(split):
    """The centre loop closed by the exact perturbations is the loop at p with gains g
    (``loop_matrices``, an independent assembly), to rounding."""
    rng = np.random.default_rng(1)
    pc = LO + 0.5 * (HI - LO)
    ch = centre_channels(_plant(pc), N, *np.split(_exact(pc), 2), split=split)
    for _ in range(3):
        p = pc + rng.uniform(-0.2, 0.2, 5) * (HI - LO)
        g = _exact(p) + 0.05 * rng.standard_normal(2 * N + 2)
        coef, dr, dg = _perturbations(pc, p, g, split)
        Dl = sla.block_diag(*coef, dr, dg)
        A = ch.A + ch.B @ Dl @ np.linalg.solve(np.eye(ch.D.shape[0]) - ch.D @ Dl, ch.C)
        At = loop_matrices(_plant(p), N, "upwind2", g[:N + 1], g[N + 1:])[0]
        assert np.max(np.abs(A - At)) < 1e-12 * np.max(np.abs(At))


def test_directional_channels_close_to_the_loop():
    """With the network's linear part as scalar blocks (eps_i) and the remainder in the gain
    block, the closed centre loop is again the loop at p with gains k(c) + G eps + d_rem."""
    rng = np.random.default_rng(5)
    pc = LO + 0.4 * (HI - LO)
    kc = _exact(pc)
    G = 0.1 * rng.standard_normal((2 * N + 2, 5))
    ch = directional_channels(centre_channels(_plant(pc), N, *np.split(kc, 2)), G)
    assert ch.names == ("coef", "r", "g1", "g2", "g3", "g4", "g5", "gain")
    for _ in range(3):
        p = pc + rng.uniform(-0.1, 0.1, 5) * (HI - LO)
        eps = rng.uniform(-1, 1, 5)
        d_rem = 0.03 * rng.standard_normal(2 * N + 2)
        g = kc + G @ eps + d_rem
        coef, dr, _ = _perturbations(pc, p, g, "combined")
        # the blocks share the gain input: Delta maps every block's output to its input
        Dl = np.zeros((ch.B.shape[1], ch.C.shape[0]))
        Dl[ch.ins[0], ch.outs[0]] = coef[0]
        Dl[ch.ins[1], ch.outs[1]] = dr
        for i in range(5):
            Dl[ch.ins[2 + i], ch.outs[2 + i]] = eps[i]
        Dl[ch.ins[-1], ch.outs[-1]] = d_rem / np.sqrt(N)
        A = ch.A + ch.B @ Dl @ np.linalg.solve(np.eye(ch.D.shape[0]) - ch.D @ Dl, ch.C)
        At = loop_matrices(_plant(p), N, "upwind2", g[:N + 1], g[N + 1:])[0]
        assert np.max(np.abs(A - At)) < 1e-12 * np.max(np.abs(At))


def _cell(centre, width):
    h = 0.5 * width * (HI - LO)
    return centre - h, centre + h


def _certify_cell(net, lo, hi, extra=0.0, split="combined"):
    pc = 0.5 * (lo + hi)
    kc = _exact(pc)
    dev = _network_deviation(
        lambda a, b, c, d: network_interval(net, a, b, c, d),
        lambda a, b: network_affine(net, a, b, X), lo, hi, X, kc)[0]
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, X)
    return cell_certificate(lo, hi, plant_centre=_plant(pc), gains_centre=np.split(kc, 2),
                            c_lo=c_lo, c_hi=c_hi, g_dev=dev + extra, split=split), kc


@pytest.mark.parametrize(("r", "width", "plain_proves"), [(3.5, 0.01, True), (4.8, 0.005, False)])
def test_directional_cell_bounds_contain_dense_samples(net, r, width, plain_proves):
    """The directional certificate: at 300 random points the network's remainder
    ||g(p) - k(c) - G eps|| stays within its delta, and where proved every sampled frozen loop
    is stable; its rho is below the norm bound's, and near r = 5 it proves a cell the norm bound
    does not."""
    rng = np.random.default_rng(int(100 * r))
    centre = np.array([4.0, 0.9, 20.5, 10.5, r])
    lo, hi = _cell(centre, width)
    kc = _exact(centre)
    _, G, rem = _network_deviation(
        lambda a, b, c, d: network_interval(net, a, b, c, d),
        lambda a, b: network_affine(net, a, b, X), lo, hi, X, kc)
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, X)
    kw = {"plant_centre": _plant(centre), "gains_centre": np.split(kc, 2), "c_lo": c_lo,
          "c_hi": c_hi}
    # the norm route disabled (infinite bound), so the directional route decides
    cert = cell_certificate(lo, hi, g_dev=np.full(2 * N + 2, np.inf), g_linear=G,
                            g_remainder=rem, **kw)
    plain, _ = _certify_cell(net, lo, hi)
    assert cert.method == "directional" and plain.method == "norm"
    assert cert.proved and plain.proved == plain_proves and cert.rho < plain.rho
    # both routes together: the better one
    both = cell_certificate(lo, hi, g_dev=_network_deviation(
        lambda a, b, c, d: network_interval(net, a, b, c, d),
        lambda a, b: network_affine(net, a, b, X), lo, hi, X, kc)[0], g_linear=G,
        g_remainder=rem, **kw)
    assert both.proved and both.method == ("norm" if plain_proves else "directional")
    assert np.allclose(cert.norms[[0, 1, -1]][:, [0, 1, -1]], plain.norms)  # norms reused
    worst, absc = 0.0, -np.inf
    for k in range(300):
        e = rng.uniform(-1, 1, 5) if k % 3 else rng.choice([-1.0, 1.0], 5)
        p = centre + e * 0.5 * (hi - lo)
        pl = _plant(p)
        g = np.concatenate(net.gains(pl.sample(X), pl.r))
        d = g - kc - G @ e
        worst = max(worst, float(np.sqrt(np.sum(d ** 2) / N)) / cert.delta)
        A = loop_matrices(pl, N, "upwind2", g[:N + 1], g[N + 1:])[0]
        absc = max(absc, float(np.max(np.linalg.eigvals(A).real)))
    assert worst <= 1.0 and absc < 0.0


@pytest.mark.parametrize(("r", "width"), [(2.2, 0.02), (3.5, 0.01), (4.8, 0.01)])
def test_cell_bounds_contain_dense_samples_and_proved_cells_are_stable(net, r, width):
    """At 300 random points of a cell: the coefficient blocks' norms <= a, |r - r_c| <= a_r,
    ||g(p) - k(c)|| <= delta; where the cell is proved, every sampled frozen loop (exact
    eigenvalues of the loop with the network's gains) is stable."""
    rng = np.random.default_rng(int(10 * r))
    centre = np.array([4.0, 0.9, 20.5, 10.5, r])
    lo, hi = _cell(centre, width)
    cert, kc = _certify_cell(net, lo, hi)
    per, _ = _certify_cell(net, lo, hi, split="per-coefficient")
    assert per.delta == cert.delta
    worst = np.zeros(3)
    worst_per = np.zeros(5)
    absc = -np.inf
    for k in range(300):
        e = rng.uniform(-1, 1, 5) if k % 3 else rng.choice([-1.0, 1.0], 5)
        p = centre + e * 0.5 * (hi - lo)
        pl = _plant(p)
        g = np.concatenate(net.gains(pl.sample(X), pl.r))
        coef, dr, dg = _perturbations(centre, p, g, "combined")
        worst = np.maximum(worst, [np.linalg.norm(coef[0], 2) / cert.a[0],
                                   abs(dr[0, 0]) / cert.a[1], np.linalg.norm(dg) / cert.delta])
        blocks = _perturbations(centre, p, g, "per-coefficient")
        worst_per = np.maximum(worst_per, [np.linalg.norm(b, 2) / a for b, a in
                                           zip([*blocks[0], blocks[1]], per.a, strict=True)])
        if cert.proved:
            A = loop_matrices(pl, N, "upwind2", g[:N + 1], g[N + 1:])[0]
            absc = max(absc, float(np.max(np.linalg.eigvals(A).real)))
    assert np.all(worst <= 1.0) and np.all(worst_per <= 1.0)
    assert worst[2] > 0.2  # and delta is not vacuous: samples reach a fifth of it
    if cert.proved:
        assert absc < 0.0
    # the plant near r = 2 at 2 % per side is proved (measured: rho 0.80); near r = 5 at 1 %
    # it is not (delta_c is 0.2 % of ||k|| there)
    assert cert.proved == (r < 4)


def test_injected_error_above_the_bound_is_not_proved(net):
    """A cell that proves becomes unproved when the network carries an extra error of norm
    above delta_allowed: along the centre's worst real direction beyond delta_r the centre loop
    itself is unstable, and a bound that still proved it would be wrong."""
    centre = np.array([4.0, 0.9, 20.5, 10.5, 2.2])
    lo, hi = _cell(centre, 0.01)
    cert, kc = _certify_cell(net, lo, hi)
    assert cert.proved
    m = stability_margin(_plant(centre), N, discrete=False)
    worst = np.concatenate(m.worst)
    bad = kc + 1.1 * worst
    A = loop_matrices(_plant(centre), N, "upwind2", bad[:N + 1], bad[N + 1:])[0]
    assert np.max(np.linalg.eigvals(A).real) > 0  # the injected network's loop is unstable
    cert2, _ = _certify_cell(net, lo, hi, extra=np.abs(1.1 * worst))
    assert not cert2.proved and cert2.delta > cert2.delta_allowed
    # an extra error within the room the cell leaves still proves (||dev + x|| <= delta +
    # ||x||), one whose norm alone exceeds delta_allowed does not (dev, x >= 0 componentwise)
    room = cert.delta_allowed - cert.delta
    e = np.abs(worst) / np.sqrt(np.sum(worst ** 2) / N)  # unit norm
    assert _certify_cell(net, lo, hi, extra=0.9 * room * e)[0].proved
    assert not _certify_cell(net, lo, hi, extra=1.05 * cert.delta_allowed * e)[0].proved


def test_channel_norms_against_a_sweep_and_the_hamiltonian():
    """Every gamma_ij is above the dense frequency sweep of sigma_max (an upper bound), and
    the Hamiltonian at 0.99 gamma_ij / (1 + tol) has imaginary-axis eigenvalues (so the bound
    is within 1 % + tol of the true norm)."""
    pc = np.array([4.2, 0.85, 20.7, 10.3, 4.0])
    ch = centre_channels(_plant(pc), N, *np.split(_exact(pc), 2), split="combined")
    tol = 1e-3
    norms, ok = channel_norms(ch, tol=tol)
    assert ok
    omegas = np.concatenate([[0.0], np.geomspace(1e-3, 300, 1500)])
    for i in range(3):
        for j in range(3):
            A, B = ch.A, ch.B[:, ch.ins[j]]
            C, D = ch.C[ch.outs[i]], ch.D[ch.outs[i], ch.ins[j]]
            sweep = max(sigma_max(A, B, C, D, float(w)) for w in omegas)
            assert sweep <= norms[i, j]
            gam = 0.99 * norms[i, j] / (1 + tol)
            if gam > np.linalg.norm(D, 2):
                H = _hamiltonian(A, B, C.T @ C, D.T @ C, D.T @ D, gam)
                assert _axis_frequencies(H).size > 0


def test_allowed_deviation_is_the_threshold_of_rho():
    """delta_allowed from the Schur complement equals the delta at which rho(N) reaches 1
    (bisection), and the two-block closed form."""
    rng = np.random.default_rng(3)
    for K in (1, 2, 4):
        norms = rng.uniform(0.5, 5, (K + 1, K + 1))
        a = rng.uniform(0.0, 0.5 / (K * norms[:K, :K].max()), K)
        d = allowed_gain_deviation(norms, a)
        lo, hi = 0.0, 10.0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if spectral_radius(np.concatenate([a, [mid]])[:, None] * norms) < 1:
                lo = mid
            else:
                hi = mid
        assert d == pytest.approx(lo, rel=1e-9)
        if K == 1:
            g11, g12, g21, g22 = norms.ravel()
            t = 1 - a[0] * g11
            assert d == pytest.approx(t / (g22 * t + a[0] * g12 * g21), rel=1e-12)
    assert allowed_gain_deviation(np.ones((2, 2)), np.array([1.5])) == 0.0


def test_network_jacobian_against_central_differences(net):
    from hyperno.learn._provider import NetworkKernels
    from hyperno.verify.margin._adversarial import network_jacobian

    f64 = NetworkKernels(net.model, on_ood="count", backend="float64")  # the MLPSpec in float64
    p = np.array([4.1, 0.93, 20.4, 10.6, 3.3])
    J = network_jacobian(net, p, X)
    h = 1e-5
    for i in range(5):
        e = np.zeros(5)
        e[i] = h
        gp = np.concatenate(f64.gains(_plant(p + e).sample(X), p[4] + e[4]))
        gm = np.concatenate(f64.gains(_plant(p - e).sample(X), p[4] - e[4]))
        fd = (gp - gm) / (2 * h)
        # the float32 weights' values in float64 both ways: agreement to the step's O(h^2)
        assert np.max(np.abs(J[:, i] - fd)) < 1e-5 * max(1.0, np.max(np.abs(J[:, i])))


# --- cell_certificate checks its input up front (one ParameterError naming the argument) ---

def _valid_cell_kwargs() -> dict:
    """A small valid cell around the box's centre with no gain deviation."""
    pc = 0.5 * (LO + HI)
    lo, hi = pc - 0.001 * (HI - LO), pc + 0.001 * (HI - LO)
    c_lo, c_hi = paper_coefficient_ranges(lo, hi, X)
    return {"lo": lo, "hi": hi, "plant_centre": _plant(pc),
            "gains_centre": tuple(np.split(_exact(pc), 2)), "c_lo": c_lo, "c_hi": c_hi,
            "g_dev": np.zeros(2 * N + 2)}


def _swap(v: np.ndarray, i: tuple, value: float) -> np.ndarray:
    out = np.array(v, dtype=float)
    out[i] = value
    return out


def test_valid_cell_input_is_accepted_and_proved():
    """The checks refuse nothing valid: the small central cell with the exact gains (no gain
    deviation) is proved, with an infinite g_dev bound too (the norm route disabled)."""
    cert = cell_certificate(**_valid_cell_kwargs())
    assert cert.proved and cert.delta == 0.0
    kw = _valid_cell_kwargs()
    kw["lo"] = kw["hi"].copy()  # a degenerate cell (lo == hi) is a valid cell
    assert cell_certificate(**kw).proved
    kw = {**_valid_cell_kwargs(), "g_dev": np.full(2 * N + 2, np.inf)}
    assert not cell_certificate(**kw).proved


def _gains(kw: dict, i: int, value: object) -> tuple:
    g = list(kw["gains_centre"])
    g[i] = value
    return tuple(g)


BAD_CELL_INPUT = [
    ("lo", lambda kw: kw["lo"][:4], "shape (5,)"),
    ("hi", lambda kw: np.append(kw["hi"], 1.0), "shape (5,)"),
    ("lo", lambda kw: _swap(kw["lo"], (2,), np.nan), "finite"),
    ("hi", lambda kw: _swap(kw["hi"], (4,), np.inf), "finite"),
    ("lo", lambda kw: _swap(kw["lo"], (4,), kw["hi"][4] + 0.1), "lo <= hi"),
    ("gains_centre[1]", lambda kw: _gains(kw, 1, kw["gains_centre"][1][:-1]), "(21,)"),
    ("gains_centre[0]", lambda kw: _gains(kw, 0, _swap(kw["gains_centre"][0], (3,), np.nan)),
     "finite"),
    ("gains_centre", lambda kw: (np.zeros(2), np.zeros(2)), "N >= 2"),
    ("gains_centre", lambda kw: kw["gains_centre"][0], "pair"),
    ("c_lo", lambda kw: kw["c_lo"][:, :-1], "(4, 21)"),
    ("c_hi", lambda kw: kw["c_hi"][:3], "(4, 21)"),
    ("c_hi", lambda kw: _swap(kw["c_hi"], (0, 0), np.nan), "finite"),
    ("c_lo", lambda kw: _swap(kw["c_lo"], (1, 5), kw["c_hi"][1, 5] + 1.0), "c_lo <= c_hi"),
    ("g_dev", lambda kw: np.zeros(2 * N + 1), "(42,)"),
    ("g_dev", lambda kw: np.zeros(N + 1), "(42,)"),
    ("g_dev", lambda kw: _swap(kw["g_dev"], (7,), -1e-3), ">= 0"),
    ("g_dev", lambda kw: _swap(kw["g_dev"], (0,), np.nan), ">= 0"),
]


@pytest.mark.parametrize(("name", "bad", "allowed"), BAD_CELL_INPUT,
                         ids=[f"{n}-{i}" for i, (n, _, _) in enumerate(BAD_CELL_INPUT)])
def test_bad_cell_input_names_the_argument(monkeypatch, name, bad, allowed):
    """Each rule: one ParameterError naming the argument and what is allowed, raised before
    the centre loop is assembled (``centre_channels`` is not reached)."""
    from hyperno._validation import ParameterError
    from hyperno.verify.margin import _cell

    kw = _valid_cell_kwargs()
    key = name.split("[")[0]
    kw[key] = bad(kw)

    def no_work(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("centre_channels reached before the input was checked")

    monkeypatch.setattr(_cell, "centre_channels", no_work)
    with pytest.raises(ParameterError) as exc:
        _cell.cell_certificate(**kw)
    assert exc.value.name == name
    msg = str(exc.value)
    assert name in msg and allowed in msg and "\n" not in msg


@pytest.mark.parametrize(("extra", "name", "allowed"), [
    ({"g_linear": np.zeros((2 * N + 2, 5))}, "g_remainder", "g_linear"),
    ({"g_remainder": np.zeros(2 * N + 2)}, "g_linear", "g_remainder"),
    ({"g_linear": np.zeros((2 * N + 1, 5)), "g_remainder": np.zeros(2 * N + 2)}, "g_linear",
     "(42, m)"),
    ({"g_linear": np.full((2 * N + 2, 5), np.nan), "g_remainder": np.zeros(2 * N + 2)},
     "g_linear", "finite"),
    ({"g_linear": np.zeros((2 * N + 2, 5)), "g_remainder": -np.ones(2 * N + 2)},
     "g_remainder", ">= 0"),
    ({"scheme": "upwind9"}, "scheme", "upwind2"),
    ({"split": "blocks"}, "split", "combined"),
    ({"tol": 0.0}, "tol", "> 0"),
    ({"tol": 1.5}, "tol", "< 1"),
    ({"plant_centre": "paper-2x2"}, "plant_centre", "Plant2x2"),
])
def test_bad_cell_options_name_the_argument(monkeypatch, extra, name, allowed):
    from hyperno._validation import ParameterError
    from hyperno.verify.margin import _cell

    def no_work(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("centre_channels reached before the input was checked")

    monkeypatch.setattr(_cell, "centre_channels", no_work)
    with pytest.raises(ParameterError) as exc:
        _cell.cell_certificate(**{**_valid_cell_kwargs(), **extra})
    assert exc.value.name == name
    assert name in str(exc.value) and allowed in str(exc.value)
