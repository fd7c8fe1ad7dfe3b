"""The record of a closed-loop run: :class:`SimulationResult` and the :class:`Recorder` that
collects it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..plants._transport import trapezoid
from ._identifier import ClipCount
from ._loop_api import ControllerRecord, Measurement


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """A closed-loop run, recorded every ``record_every`` steps.

    Attributes
    ----------
    t : (n_t,) s
    x : (N+1,) grid of [0, 1]
    u, m : (n_t, N+1) plant states (for ARZ: the measured :math:`u_1, m_1`)
    U : (n_t,) control input applied at ``t``
    controller : str
        The controller's name.
    scheme : str
        The plant's scheme (for ARZ ``arz-<finite volumes>/<identifier scheme>``).
    u_hat, m_hat : (n_t, N+1) identifier states (adaptive runs; else None)
    c_hat : (n_t, 4, N+1) estimates of c1..c4 (adaptive runs; else None)
    r_hat : (n_t,) estimate of r (adaptive runs; else None)
    Ku1, Km1 : (n_t, N+1) gains K(1, xi, t) used (closed-loop runs; else None)
    V1 : (n_t,) identifier Lyapunov functional, paper eq. (V_1) (adaptive runs; else None)
    clips : ClipCount or None
        How often the discrete projection clipped an estimate back onto its bound, and whether
        it ever had to do the projection law's work (adaptive runs; else None).
    dt : float or None
        The time step of the run (s).

    The sample at t = 0 is the initial data ``u0, m0`` as given, **before** the first boundary
    update (which depends on the controller through ``m(1, 0) = U(0)``); every later sample is
    the state after the boundary values of its time have been set. Identifier samples (``u_hat,
    m_hat, c_hat, r_hat, V1``) of the 2x2 plant are exact at t = 0 and t = T; in between they
    are the identifier state that the step from ``t`` starts from, half a local step (dt/2)
    ahead of ``t`` (see :func:`~._closed_loop.simulate`).
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    m: NDArray[np.float64]
    U: NDArray[np.float64]
    controller: str
    scheme: str
    u_hat: NDArray[np.float64] | None = None
    m_hat: NDArray[np.float64] | None = None
    c_hat: NDArray[np.float64] | None = None
    r_hat: NDArray[np.float64] | None = None
    Ku1: NDArray[np.float64] | None = None
    Km1: NDArray[np.float64] | None = None
    V1: NDArray[np.float64] | None = None
    clips: ClipCount | None = None
    dt: float | None = None

    def norm(self) -> NDArray[np.float64]:
        """:math:`(\\int_0^1 u^2 + m^2 dx)^{1/2}` (trapezoidal rule) of the recorded samples,
        shape (n_t,).

        The value at t = 0 is the norm of the initial data before the first boundary update, so
        it is the same for every controller; for the 2x2 plant it is the value the blow-up rule
        is relative to and that its message quotes.
        """
        dx = self.x[1] - self.x[0]
        return np.sqrt(np.array([trapezoid(a**2 + b**2, dx) for a, b in zip(self.u, self.m,
                                                                              strict=True)]))


_KEYS = ("t", "u", "m", "U", "uh", "mh", "ch", "rh", "Ku1", "Km1", "V1")


class Recorder:
    """Collects the recorded samples of a run: measurement, input, controller record and the
    plant's extras."""

    def __init__(self) -> None:
        self.data: dict[str, list] = {k: [] for k in _KEYS}
        self.extras: dict[str, list] = {}

    def add(self, t: float, y: Measurement, U: float, rec: ControllerRecord,
            extras: dict[str, NDArray[np.float64]]) -> None:
        d = self.data
        d["t"].append(t)
        d["u"].append(np.array(y.u, copy=True))
        d["m"].append(np.array(y.m, copy=True))
        d["U"].append(U)
        if rec.gain is not None:
            d["Ku1"].append(np.array(rec.gain[0], copy=True))
            d["Km1"].append(np.array(rec.gain[1], copy=True))
        if rec.u_hat is not None:
            d["uh"].append(rec.u_hat)
            d["mh"].append(rec.m_hat)
            d["ch"].append(rec.c_hat)
            d["rh"].append(rec.r_hat)
            d["V1"].append(rec.V1)
        for k, v in extras.items():
            self.extras.setdefault(k, []).append(v)

    def result(self, x: NDArray[np.float64], controller: str, scheme: str,
               clips: ClipCount | None, dt: float) -> SimulationResult:
        def arr(key: str) -> NDArray[np.float64] | None:
            return np.array(self.data[key]) if self.data[key] else None

        return SimulationResult(t=np.array(self.data["t"]), x=x, u=arr("u"), m=arr("m"),
                                U=arr("U"), controller=controller, scheme=scheme,
                                u_hat=arr("uh"), m_hat=arr("mh"), c_hat=arr("ch"),
                                r_hat=arr("rh"), Ku1=arr("Ku1"), Km1=arr("Km1"), V1=arr("V1"),
                                clips=clips, dt=dt)

    def extra_arrays(self) -> dict[str, NDArray[np.float64]]:
        """The plant's recorded extras, each stacked to (n_t, ...)."""
        return {k: np.array(v) for k, v in self.extras.items()}
