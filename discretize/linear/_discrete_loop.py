r"""The linearized discretized 2x2 loop: CasADi's Jacobian of one time step.

One step of the plant of :func:`simulate` (upwind differences and forward Euler or RK4, see
:func:`hyperno.discretize.compiled._casadi_step.plant_step_expressions`) maps the state
:math:`q_n = (u_1..u_N, m_0..m_{N-1})` (the boundary nodes are algebraic) and an additive
actuator input :math:`v` to :math:`q_{n+1}`; for the open loop :math:`m_N = v`, for exact
backstepping :math:`m_N = U + v` with :math:`U = \mathrm{trapz}(K^u(1,\cdot) u + K^m(1,\cdot) m)`
solved for :math:`U` at every stage (the algebraic constraint of :func:`linear_loop`). The
matrices are ``casadi.jacobian`` of that step,

.. math::

    q_{n+1} = A_d q_n + B_d v_n ,

not assembled by hand; for this linear plant the RK4 step's :math:`A_d` is the RK4 polynomial
:math:`\sum_{j \le 4} (\Delta t A)^j / j!` of :func:`linear_loop`'s :math:`A` and Euler's
:math:`I + \Delta t A` (``tests/test_discrete_loop.py`` checks both to 1e-12).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import check_choice, check_positive
from hyperno.symbolic import Plant2x2

from ..compiled._casadi_step import plant_step_expressions
from ..kernels._goursat import check_grid_size
from ..loop._controllers import KernelProvider
from ..plants._transport import get_scheme
from ._linear_loop import LOOPS, LinearLoop, linear_loop

if TYPE_CHECKING:
    import control


@dataclass(frozen=True, kw_only=True, eq=False)
class DiscreteLoop:
    r"""The one-step map of the discretized loop, :math:`q_{n+1} = A_d q_n + B_d v_n`.

    Attributes
    ----------
    Ad : ndarray, shape (2N, 2N), or (2N + 2, 2N + 2) for ``boundary="as_simulated"``
        Dimensionless.
    Bd : ndarray, shape (2N, 1) or (2N + 2, 1)
        Response to the actuator input :math:`v` (added to :math:`m(1)`).
    dt : float
        Time step (s).
    continuous : LinearLoop
        The method-of-lines system :math:`\dot q = A q + B v` of the same grid, scheme, loop
        and gains (:func:`linear_loop`), for comparison.
    step_function : casadi.Function
        ``(q, v) -> q_next``, the step the matrices are the Jacobians of.
    boundary : str
        "solved" or "as_simulated" (see :func:`discrete_loop`).
    """

    Ad: NDArray[np.float64]
    Bd: NDArray[np.float64]
    dt: float
    continuous: LinearLoop
    step_function: ca.Function
    boundary: str = "solved"

    @property
    def N(self) -> int:
        return self.continuous.N

    @property
    def scheme(self) -> str:
        return self.continuous.scheme

    @property
    def loop(self) -> str:
        """"open-loop" or "backstepping"."""
        return self.continuous.loop

    @property
    def gains(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """:math:`K(1, x_j)`, shape (N+1,) each (backstepping), else None."""
        return self.continuous.gains

    def eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of ``Ad``, sorted by decreasing modulus."""
        ev = np.linalg.eigvals(self.Ad)
        return ev[np.argsort(-np.abs(ev), kind="stable")]

    def spectral_radius(self) -> float:
        r""":math:`\max |\sigma(A_d)|`: the asymptotic growth factor per step."""
        return float(np.max(np.abs(np.linalg.eigvals(self.Ad))))

    def spectral_abscissa(self) -> float:
        r""":math:`\ln(\max |\sigma(A_d)|) / \Delta t` (1/s): the asymptotic growth (> 0) or
        decay rate of the discrete loop, comparable with
        :meth:`LinearLoop.spectral_abscissa`."""
        return float(np.log(self.spectral_radius()) / self.dt)

    def state_space(self) -> control.StateSpace:
        """A discrete-time python-control ``StateSpace`` (sampling time ``dt``): input
        :math:`v`, output the state ``q`` (C = I)."""
        import control

        n = self.Ad.shape[0]
        return control.StateSpace(self.Ad, self.Bd, np.eye(n), np.zeros((n, 1)), self.dt)


BOUNDARY_FORMS: tuple[str, ...] = ("solved", "as_simulated")
"""How the step treats the boundary values: the algebraic constraint solved at every stage
(the state :math:`q` of :func:`linear_loop`), or as :func:`simulate` runs it."""


def discrete_loop(plant: Plant2x2, N: int, dt: float, *, scheme: str = "upwind2",
                  loop: str = "open-loop", provider: KernelProvider | None = None,
                  boundary: str = "solved") -> DiscreteLoop:
    r"""The linearized one-step map of the discretized loop, from CasADi's Jacobian.

    Parameters
    ----------
    plant : Plant2x2
    N : int
        Grid intervals (>= 2).
    dt : float
        Time step (s), > 0 and within the scheme's CFL limit.
    scheme : {"upwind2", "upwind1"}
        Upwind differences with RK4, or first-order upwind with forward Euler.
    loop : {"open-loop", "backstepping"}
    provider : KernelProvider, optional
        Source of the backstepping gains (default: the exact compiled solver on the grid).
    boundary : {"solved", "as_simulated"}
        ``"solved"``: the state is :math:`q = (u_1..u_N, m_0..m_{N-1})` (2N) and the control
        law is solved with :math:`u_0 = r m_0`, :math:`m_N = U + v` at every stage, the system
        whose :math:`\Delta t \to 0` limit is :func:`linear_loop`'s. ``"as_simulated"``: the
        state is the node arrays ``(u, m)`` (2N + 2) as :func:`simulate` carries them from one
        step to the next, and ``U`` is its trapezoid of the incoming boundary values (a lag of
        one step in :math:`u_0, m_N`); this is the map ``simulate`` iterates, exactly.

    Returns
    -------
    DiscreteLoop
    """
    dt = check_positive("dt", dt)
    check_choice("loop", loop, LOOPS)
    check_choice("boundary", boundary, BOUNDARY_FORMS)
    N = check_grid_size(N)
    if isinstance(plant, Plant2x2):  # else linear_loop says what is wrong
        get_scheme(scheme).check_cfl(max(plant.lam, plant.mu), dt, 1.0 / N)
    # validates the plant, the scheme and the provider's gains
    lin = linear_loop(plant, N, scheme=scheme, loop=loop, provider=provider)
    gains = lin.gains
    n = N + 1
    solved = boundary == "solved"
    q, v = ca.SX.sym("q", 2 * N if solved else 2 * n), ca.SX.sym("v")
    if solved:
        u = ca.vertcat(0.0, q[:N])  # u_0 and m_N are set by the step's boundary values
        m = ca.vertcat(q[N:], 0.0)
    else:
        u, m = q[:n], q[n:]
    c = [ca.SX(ci) for ci in plant.sample(np.arange(n) / N)]
    kw: dict = {"u": u, "m": m, "c": c, "r": ca.SX(plant.r), "dt": float(dt), "U": v}
    if gains is None:
        ex = plant_step_expressions(plant.lam, plant.mu, N, scheme, "input", **kw)
    else:
        ex = plant_step_expressions(plant.lam, plant.mu, N, scheme, "gains",
                                    gains=(ca.SX(gains[0]), ca.SX(gains[1])),
                                    solve_boundary=solved, **kw)
    q_next = ca.vertcat(ex["u"][1:], ex["m"][:N]) if solved else ca.vertcat(ex["u"], ex["m"])
    f = ca.Function("discrete_step", [q, v], [q_next], ["q", "v"], ["q_next"])
    jac = ca.Function("step_jacobians", [q, v], [ca.jacobian(q_next, q), ca.jacobian(q_next, v)])
    Ad, Bd = (np.asarray(a, dtype=float) for a in jac(np.zeros(q.numel()), 0.0))
    return DiscreteLoop(Ad=Ad, Bd=Bd.reshape(q.numel(), 1), dt=dt, continuous=lin,
                        step_function=f, boundary=boundary)
