r"""The public entry to the Richardson-extrapolated gains: the inputs checked up front, each bad
one named with its allowed range (:class:`~hyperno.ParameterError`), before any solver is built
or any march runs; the numerics are :func:`~hyperno.discretize.kernels._richardson.
extrapolated_gains`."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import ParameterError, ParameterTypeError, check_real

from .kernels._richardson import check_richardson_grid
from .kernels._richardson import extrapolated_gains as _extrapolated_gains
from .kernels._solver import KernelSolver


def check_extrapolation_solver(solver: object) -> KernelSolver:
    """``solver`` if it is a :class:`~hyperno.discretize.KernelSolver` whose grid allows the
    extrapolation (``N`` even, >= 4); else a :class:`~hyperno.ParameterTypeError` naming
    ``solver``, or the :class:`~hyperno.discretize.GridError` naming ``N`` with the nearest
    grid that works."""
    if not isinstance(solver, KernelSolver):
        raise ParameterTypeError(
            f"solver must be a hyperno.discretize.KernelSolver (for example KernelSolver(lam, "
            f"mu, N)); got {type(solver).__name__}.", name="solver", value=solver,
            allowed="a hyperno.discretize.KernelSolver")
    check_richardson_grid(solver.N, True, False)
    return solver


def check_extrapolation_inputs(solver: object, c: object, r: object
                               ) -> tuple[KernelSolver, NDArray[np.float64], float]:
    """``(solver, c, r)`` checked for :func:`extrapolated_gains`: ``solver`` as
    :func:`check_extrapolation_solver`; ``c`` real numbers of shape ``(4, N+1)``, all finite (an
    array, or anything ``numpy.asarray`` turns into one: a nested list is converted, a ragged or
    non-numeric one is refused); ``r`` a finite real number (``bool`` refused; a 0-d array
    accepted). Each failure is one :class:`~hyperno.ParameterError` naming the argument."""
    solver = check_extrapolation_solver(solver)
    shape = (4, solver.N + 1)
    if isinstance(c, np.ndarray) and c.dtype == np.float64:
        arr = c
    else:
        try:
            if np.iscomplexobj(c):
                raise TypeError("complex")
            arr = np.asarray(c, dtype=np.float64)
        except (TypeError, ValueError):
            allowed = f"real numbers of shape {shape} (c1..c4 on the grid of N = {solver.N})"
            raise ParameterTypeError(
                f"c must be {allowed}; got {type(c).__name__} that is not an array of real "
                "numbers.", name="c", value=c, allowed=allowed) from None
    if arr.shape != shape:
        raise ParameterError(f"c must have shape {shape} (c1..c4 on the grid of N = "
                             f"{solver.N}); got {arr.shape}.", name="c", value=arr.shape,
                             allowed=f"shape {shape}")
    flat = arr.ravel()
    if not math.isfinite(float(np.vdot(flat, flat))) and not np.isfinite(arr).all():
        # (the sum of squares is finite iff every entry is finite and below ~1e154)
        bad = arr.flat[int(np.flatnonzero(~np.isfinite(arr))[0])]
        raise ParameterError(f"c must be finite; it holds {bad!r}.", name="c", value=bad,
                             allowed="finite entries")
    if isinstance(r, np.ndarray) and r.ndim == 0:
        r = r.item()
    return solver, arr, check_real("r", r)


def extrapolated_gains(solver: KernelSolver, c: NDArray[np.float64], r: float
                       ) -> list[NDArray[np.float64]]:
    r"""The gains :math:`K(1, \xi_j)` Richardson-extrapolated from grids ``N`` and ``N/2``,
    bit for bit the last row of ``solve_kernels(..., extrapolate=True)``, at about 1.25 gain
    solves where the compiled backend has at most two characteristic classes (the method:
    :func:`hyperno.discretize.kernels._richardson.extrapolated_gains`), the inputs checked
    first.

    Parameters
    ----------
    solver : KernelSolver
        Grid ``N`` (even, >= 4), backend and kernel form.
    c : array_like, shape (4, N+1)
        ``c1 .. c4`` on the grid (1/s), finite; converted with ``numpy.asarray`` (a nested list
        of numbers works); grid ``N/2`` takes every second sample.
    r : float
        The boundary coefficient, finite (dimensionless).

    Returns
    -------
    list of ndarray, each (N+1,)
        ``[Ku(1, xi_j), Km(1, xi_j)]``, extrapolated (fourth order for integer ``lam/mu``,
        third otherwise).

    Raises
    ------
    ParameterTypeError
        Before any work: ``solver`` is not a :class:`KernelSolver`; ``c`` is not numeric.
    GridError
        ``N`` is odd or below 4 (the message gives the nearest grid that works).
    ParameterError
        Before any work: ``c`` not of shape ``(4, N+1)`` or not finite; ``r`` not a finite real
        number. The solver's overflow bound (:class:`KernelOverflowError`) as for a solve.
    """
    solver, c, r = check_extrapolation_inputs(solver, c, r)
    return _extrapolated_gains(solver, c, r)
