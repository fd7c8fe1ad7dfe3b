r"""The discretized 2x2 loop (method of lines) as a linear system :math:`\dot q = A q + B v`.

The plant of :func:`hyperno.discretize.simulate` on the node grid :math:`x_i = i/N`,

.. math::

    \dot u_i = -\lambda (D_r u)_i + c_1(x_i) u_i + c_2(x_i) m_i \ (i = 1..N), \qquad
    \dot m_i = \mu (D_l m)_i + c_3(x_i) u_i + c_4(x_i) m_i \ (i = 0..N-1),

    u_0 = r m_0, \qquad m_N = U + v, \qquad
    U = \mathrm{trapz}\big(K^u(1, \cdot)\, u + K^m(1, \cdot)\, m\big) \ \text{or} \ U = 0,

with :math:`D_r, D_l` the upwind differences of the scheme (``upwind1`` or ``upwind2``,
:mod:`hyperno.discretize.plants._transport`) and the gains of the exact (compiled) kernel
solver. The
state is :math:`q = (u_1..u_N, m_0..m_{N-1})`, shape (2N,): the boundary nodes are algebraic.
Because :math:`m_N` enters its own trapezoid (weight :math:`\Delta x\, K^m(1, 1)/2`), :math:`U` is
the solution of that scalar linear equation; ``simulate`` uses the previous stage's :math:`m_N`
there (a lag of one stage, :math:`O(\Delta t)`), whose limit :math:`\Delta t \to 0` is this
system. :math:`v` is an additive actuator input (the input of the open loop).

The right-hand side is built by applying the scheme's own ``d_right``/``d_left`` to arrays of
CasADi ``SX`` scalars, and :math:`A, B` are ``casadi.jacobian`` of it (not assembled by hand).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, check_choice
from hyperno.symbolic import Plant2x2

from .._simulate import ExactKernels, KernelProvider
from ..kernels._goursat import check_grid_size
from ..loop._controllers import checked_gains
from ..plants._transport import TransportScheme, get_scheme, trapezoid

if TYPE_CHECKING:
    import control

LOOPS: tuple[str, ...] = ("open-loop", "backstepping")


def _trapezoid_weights(N: int) -> NDArray[np.float64]:
    w = np.full(N + 1, 1.0 / N)
    w[[0, -1]] *= 0.5
    return w


@dataclass(frozen=True, kw_only=True, eq=False)
class LinearLoop:
    r"""The method-of-lines loop as matrices.

    Attributes
    ----------
    A : ndarray, shape (2N, 2N)
        1/s.
    B : ndarray, shape (2N, 1)
        Response to the actuator input :math:`v` (added to :math:`m(1)`).
    N : int
    scheme : str
    loop : str
        "open-loop" or "backstepping".
    plant : Plant2x2
    gains : (Ku1, Km1) or None
        The gains :math:`K(1, x_j)`, shape (N+1,) each (backstepping).
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    N: int
    scheme: str
    loop: str
    plant: Plant2x2
    gains: tuple[NDArray[np.float64], NDArray[np.float64]] | None
    rhs_function: ca.Function
    """CasADi Function ``(q, v) -> q_dot`` the matrices are the Jacobians of."""

    @property
    def x(self) -> NDArray[np.float64]:
        return np.arange(self.N + 1) / self.N

    def eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of ``A`` (1/s), sorted by decreasing real part."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.argsort(-ev.real, kind="stable")]

    def spectral_abscissa(self) -> float:
        r""":math:`\max \mathrm{Re}\, \sigma(A)` (1/s): asymptotic growth (> 0) or decay rate."""
        return float(np.max(np.linalg.eigvals(self.A).real))

    def state_space(self) -> control.StateSpace:
        """A python-control ``StateSpace``: input :math:`v`, output the state ``q`` (C = I)."""
        import control

        n = self.A.shape[0]
        return control.StateSpace(self.A, self.B, np.eye(n), np.zeros((n, 1)))

    def full_state(self, q: NDArray[np.float64], v: float = 0.0
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Node values ``(u, m)``, shape (N+1,) each, with the boundary nodes filled in."""
        return _full_state_numpy(self, np.asarray(q, dtype=float), v)

    def reduce(self, u: NDArray[np.float64], m: NDArray[np.float64]) -> NDArray[np.float64]:
        """The state ``q`` (2N,) of node arrays ``u, m`` (their boundary nodes are dropped)."""
        return np.concatenate([np.asarray(u, float)[1:], np.asarray(m, float)[:-1]])

    def discrete_step_matrix(self, dt: float) -> NDArray[np.float64]:
        r"""The one-step matrix of the scheme's time stepper: :math:`I + \Delta t A` (forward
        Euler) or :math:`\sum_{j \le 4} (\Delta t A)^j / j!` (RK4), shape (2N, 2N)."""
        sch = get_scheme(self.scheme)
        n = self.A.shape[0]
        M = np.eye(n)
        term = np.eye(n)
        for j in range(1, sch.stages + 1):
            term = term @ (dt * self.A) / j
            M = M + term
        return M


def _full_state_numpy(loop: LinearLoop, q: NDArray[np.float64], v: float
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    N, r = loop.N, loop.plant.r
    u = np.empty(N + 1)
    m = np.empty(N + 1)
    u[1:], m[:-1] = q[:N], q[N:]
    u[0] = r * m[0]
    if loop.gains is None:
        m[-1] = v
        return u, m
    # Fixed point of simulate's control map U <- trapz(Ku u + Km m) with m(1) = U + v
    # (contraction factor dx |Km(1,1)| / 2).
    Ku, Km = loop.gains
    U = 0.0
    for _ in range(10_000):
        m[-1] = U + v
        U_new = trapezoid(Ku * u + Km * m, 1.0 / N)
        done = abs(U_new - U) <= 1e-15 * (1.0 + abs(U_new))
        U = U_new
        if done:
            break
    else:
        raise RuntimeError("the control map U <- trapz(Ku u + Km m) did not converge in 10000 "
                           "iterations (dx |Km(1, 1)| / 2 is close to 1); refine the grid.")
    m[-1] = U + v
    return u, m


def numpy_rhs(loop: LinearLoop, q: NDArray[np.float64], v: float = 0.0) -> NDArray[np.float64]:
    """The right-hand side with ``simulate``'s numpy expressions, shape (2N,).

    Boundary nodes as in ``simulate``'s ``bc`` (:math:`u_0 = r m_0`, :math:`m_N = U + v` with
    :math:`U` the fixed point of its ``control`` map), then its ``rhs`` formula; independent of the
    CasADi expression, for checking :attr:`LinearLoop.A` by finite differences.
    """
    sch = get_scheme(loop.scheme)
    N = loop.N
    dx = 1.0 / N
    c = loop.plant.sample(loop.x)
    u, m = _full_state_numpy(loop, np.asarray(q, dtype=float), v)
    du = -loop.plant.lam * sch.d_right(u, dx) + c[0] * u + c[1] * m
    dm = loop.plant.mu * sch.d_left(m, dx) + c[2] * u + c[3] * m
    return np.concatenate([du[1:], dm[:-1]])


def _symbolic_rhs(plant: Plant2x2, N: int, sch: TransportScheme,
                  gains: tuple[NDArray[np.float64], NDArray[np.float64]] | None
                  ) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``(q, v, q_dot)`` as SX: the scheme's numpy code evaluated on object arrays of SX."""
    q = ca.SX.sym("q", 2 * N)
    v = ca.SX.sym("v")
    dx = 1.0 / N
    x = np.arange(N + 1) / N
    c = plant.sample(x)
    u = np.empty(N + 1, dtype=object)
    m = np.empty(N + 1, dtype=object)
    for i in range(N):
        u[i + 1] = q[i]
        m[i] = q[N + i]
    u[0] = plant.r * m[0]
    if gains is None:
        m[N] = v
    else:
        Ku, Km = gains
        w = _trapezoid_weights(N)
        rest = sum(w[j] * (Ku[j] * u[j] + Km[j] * m[j]) for j in range(N)) + w[N] * Ku[N] * u[N]
        # U = rest + w_N Km_N (U + v)  =>  solve the scalar linear equation for U
        U = (rest + w[N] * Km[N] * v) / (1.0 - w[N] * Km[N])
        m[N] = U + v
    du = -plant.lam * sch.d_right(u, dx) + c[0] * u + c[1] * m
    dm = plant.mu * sch.d_left(m, dx) + c[2] * u + c[3] * m
    qdot = ca.vertcat(*[du[i] for i in range(1, N + 1)], *[dm[i] for i in range(N)])
    return q, v, qdot


def linear_loop(plant: Plant2x2, N: int, *, scheme: str = "upwind2", loop: str = "open-loop",
                provider: KernelProvider | None = None) -> LinearLoop:
    r"""The method-of-lines loop of ``plant`` on ``N`` intervals as :math:`(A, B)`.

    Parameters
    ----------
    plant : Plant2x2
    N : int
        Grid intervals (>= 2).
    scheme : {"upwind2", "upwind1"}
        Spatial differences of :func:`simulate`'s schemes (the time stepper does not enter
        :math:`A`; see :meth:`LinearLoop.discrete_step_matrix`).
    loop : {"open-loop", "backstepping"}
        :math:`U = 0`, or exact backstepping with the true parameters.
    provider : KernelProvider, optional
        Source of the gains for ``"backstepping"`` (default: the exact compiled solver on the
        grid, as ``simulate`` uses).

    Returns
    -------
    LinearLoop
    """
    if not isinstance(plant, Plant2x2):
        raise TypeError(f"plant must be a Plant2x2; got {type(plant).__name__}.")
    N = check_grid_size(N)
    sch = get_scheme(scheme)
    check_choice("loop", loop, LOOPS)
    gains = None
    if loop == "backstepping":
        prov = provider or ExactKernels.for_grid(plant.lam, plant.mu, N)
        x = np.arange(N + 1) / N
        Ku, Km = checked_gains(prov, plant.sample(x), plant.r)
        gains = (np.asarray(Ku, dtype=float).copy(), np.asarray(Km, dtype=float).copy())
        if abs(gains[1][-1]) / (2 * N) >= 1.0:
            raise ParameterError("dx Km(1, 1) / 2 >= 1: the trapezoidal control law has no "
                                 "unique solution on this grid; refine the grid.", name="N",
                                 value=N, allowed=f"N > |Km(1, 1)| / 2 = {abs(gains[1][-1]) / 2:g}")
    q, v, qdot = _symbolic_rhs(plant, N, sch, gains)
    f = ca.Function("mol_rhs", [q, v], [qdot])
    zq, zv = np.zeros(2 * N), 0.0
    A = np.asarray(ca.Function("A", [q, v], [ca.jacobian(qdot, q)])(zq, zv), dtype=float)
    B = np.asarray(ca.Function("B", [q, v], [ca.jacobian(qdot, v)])(zq, zv), dtype=float)
    return LinearLoop(A=A, B=B.reshape(2 * N, 1), N=N, scheme=scheme, loop=loop, plant=plant,
                      gains=gains, rhs_function=f)
