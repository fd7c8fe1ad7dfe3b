"""Problem definitions: the general 2x2 linear hyperbolic plant and parameter rates."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hyperno._validation import ParameterError, check_finite, check_positive

Coefficient = float | Callable[[NDArray[np.float64]], ArrayLike] | ArrayLike
"""A spatial coefficient on [0, 1]: a constant, a vectorised callable ``f(x)``, or samples.

Samples are an array of length ``M + 1`` on the uniform grid ``x = linspace(0, 1, M + 1)``;
they are resampled with a cubic spline when a solver uses another grid.
"""


class PlantParameterError(ParameterError):
    """A plant or rate parameter is out of its allowed range; the message names the field."""


COEFFICIENT_KINDS = ("a finite real number, a callable on [0, 1] or a 1-D array of at least 2 "
                     "finite samples")
"""What a :data:`Coefficient` may be, in words (for error messages)."""


def _check_coefficient(name: str, value: object) -> Coefficient:
    if callable(value):
        return value
    if isinstance(value, bool):
        raise PlantParameterError(f"{name} must be a number, a callable or an array; got a bool.",
                                  name=name, value=value, allowed=COEFFICIENT_KINDS)
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise PlantParameterError(
            f"{name} must be a real number, a callable on [0, 1] or a 1-D array of samples; "
            f"got {value!r}.", name=name, value=value, allowed=COEFFICIENT_KINDS
        )
    if arr.ndim == 0:
        return check_finite(name, float(arr), error=PlantParameterError)
    if arr.ndim != 1 or arr.size < 2:
        raise PlantParameterError(
            f"{name} samples must be a 1-D array of length >= 2 on linspace(0, 1, M + 1); "
            f"got shape {arr.shape}.", name=name, value=value, allowed=COEFFICIENT_KINDS
        )
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise PlantParameterError(f"{name} samples must be finite; entry {bad} is {arr[bad]!r}.",
                                  name=f"{name}[{bad}]", value=float(arr[bad]),
                                  allowed="finite")
    arr.setflags(write=False)
    return arr


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _returned_samples(name: str, returned: object, x: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
    """What the coefficient callable ``name`` returned at ``x``, as floats of ``x.shape``;
    a :class:`PlantParameterError` saying what it returned otherwise."""
    want = (f"it must return an array of shape {x.shape} (one real number per point of x) "
            f"or a real scalar")
    if returned is None:
        raise PlantParameterError(
            f"{name}(x) returned None (a missing return statement?); {want}."
        )
    if isinstance(returned, (bool, np.bool_)):
        raise PlantParameterError(f"{name}(x) returned the bool {returned!r}; {want}.")
    arr = np.asarray(returned)
    if arr.dtype.kind == "O":
        try:
            arr = arr.astype(np.float64)
        except (TypeError, ValueError):
            pass
    if arr.dtype.kind not in "fiu":
        what = ("complex values" if arr.dtype.kind == "c"
                else f"{type(returned).__name__} {_short(returned)}")
        raise PlantParameterError(f"{name}(x) returned {what}; {want}.")
    if arr.ndim == 0:
        return np.full_like(x, float(arr))
    if arr.shape != x.shape:
        raise PlantParameterError(
            f"{name}(x) returned an array of shape {arr.shape} for x of shape {x.shape}; "
            f"{want}."
        )
    return arr.astype(np.float64)


def sample_coefficient(name: str, value: Coefficient,
                       x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sample a coefficient on grid points.

    Parameters
    ----------
    name : str
        Field name, used in error messages.
    value : Coefficient
        Constant, callable or samples on a uniform grid of [0, 1].
    x : ndarray, shape (n,)
        Points in [0, 1] (dimensionless, the unit interval).

    Returns
    -------
    ndarray, shape (n,)
        The coefficient at ``x``; raises :class:`PlantParameterError` if not finite.
    """
    if callable(value):
        try:
            returned = value(x)
        except Exception as exc:  # the user's callable failed: say which field
            raise PlantParameterError(f"{name}(x) raised {type(exc).__name__}: {exc}",
                                      name=name, value=value,
                                      allowed="a callable on [0, 1] that returns finite "
                                              "numbers") from exc
        out = _returned_samples(name, returned, x)
    else:
        try:
            samples = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            samples = None
        if samples is None or isinstance(value, (bool, str, bytes)):
            raise PlantParameterError(
                f"{name} must be a real number, a callable on [0, 1] or a 1-D array of "
                f"samples; got {value!r} of type {type(value).__name__}.", name=name,
                value=value, allowed=COEFFICIENT_KINDS)
        if samples.ndim == 0:
            out = np.full_like(x, float(samples))
        elif samples.ndim != 1 or samples.size < 2:
            raise PlantParameterError(
                f"{name} samples must be a 1-D array of at least 2 values; got shape "
                f"{samples.shape}.", name=name, value=value, allowed=COEFFICIENT_KINDS)
        else:
            grid = np.linspace(0.0, 1.0, samples.size)
            if samples.size == x.size and np.allclose(grid, x, rtol=0, atol=1e-14):
                out = samples.copy()
            elif samples.size >= 4:
                from scipy.interpolate import CubicSpline

                out = CubicSpline(grid, samples)(x)
            else:
                out = np.interp(x, grid, samples)
    if not np.all(np.isfinite(out)):
        bad = int(np.flatnonzero(~np.isfinite(out))[0])
        raise PlantParameterError(
            f"{name}(x) must be finite on [0, 1]; it is {float(out[bad])!r} at "
            f"x = {x[bad]:.6g}.", name=name, value=float(out[bad]),
            allowed="finite values on [0, 1]")
    return out


@dataclass(frozen=True, kw_only=True, eq=False)
class Plant2x2:
    r"""The 2x2 linear hyperbolic plant of the paper's eq. (3) on the unit interval.

    .. math::

        u_t + \lambda u_x = c_1(x) u + c_2(x) m, \qquad
        m_t - \mu m_x = c_3(x) u + c_4(x) m, \qquad
        u(0, t) = r\, m(0, t), \qquad m(1, t) = U(t).

    Parameters
    ----------
    lam, mu : float
        Transport speeds (1/s on the unit interval), finite and > 0.
    c1, c2, c3, c4 : Coefficient
        In-domain coupling coefficients (1/s): constants, callables on [0, 1], or samples.
    r : float
        Boundary coefficient at x = 0 (dimensionless), finite.
    """

    lam: float
    mu: float
    c1: Coefficient = 0.0
    c2: Coefficient = 0.0
    c3: Coefficient = 0.0
    c4: Coefficient = 0.0
    r: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "lam", check_positive("lam", self.lam,
                                                         error=PlantParameterError))
        object.__setattr__(self, "mu", check_positive("mu", self.mu,
                                                        error=PlantParameterError))
        object.__setattr__(self, "r", check_finite("r", self.r, error=PlantParameterError))
        for name in ("c1", "c2", "c3", "c4"):
            object.__setattr__(self, name, _check_coefficient(name, getattr(self, name)))

    def sample(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Coefficients on the points ``x``.

        Returns
        -------
        ndarray, shape (4, n)
            Rows ``c1(x), c2(x), c3(x), c4(x)`` in 1/s.
        """
        names = ("c1", "c2", "c3", "c4")
        return np.stack([sample_coefficient(n, getattr(self, n), x) for n in names])


@dataclass(frozen=True, kw_only=True, eq=False)
class ParameterRates:
    r"""Time derivatives of the plant parameters, the direction of the kernels' time derivative.

    Parameters
    ----------
    c1_t, c2_t, c3_t, c4_t : Coefficient
        :math:`\partial_t \hat c_i(x, t)` (1/s^2) as constants, callables or samples.
    r_t : float
        :math:`\dot{\hat r}(t)` (1/s), finite.
    """

    c1_t: Coefficient = 0.0
    c2_t: Coefficient = 0.0
    c3_t: Coefficient = 0.0
    c4_t: Coefficient = 0.0
    r_t: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_t", check_finite("r_t", self.r_t,
                                                       error=PlantParameterError))
        for name in ("c1_t", "c2_t", "c3_t", "c4_t"):
            object.__setattr__(self, name, _check_coefficient(name, getattr(self, name)))

    def sample(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Rates on the points ``x``; shape (4, n), rows ``c1_t .. c4_t``."""
        names = ("c1_t", "c2_t", "c3_t", "c4_t")
        return np.stack([sample_coefficient(n, getattr(self, n), x) for n in names])
