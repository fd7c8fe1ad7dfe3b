"""The public kernel solve: one run of the scheme, or with ``extrapolate`` / ``error_estimate``
the Richardson layer over it (this module sits above both, so neither imports the other's
caller)."""

from __future__ import annotations

from pathlib import Path

from hyperno.symbolic import KernelForm, Plant2x2

from ._goursat import check_grid_size
from ._richardson import richardson_solution
from ._solver import Backend, KernelSolution, solve_plain


def solve_kernels(plant: Plant2x2, N: int, *, kernel_form: KernelForm = "corrected",
                  backend: Backend = "compiled", cache_dir: str | Path | None = None,
                  extrapolate: bool = False, error_estimate: bool = False) -> KernelSolution:
    r"""Solve the backstepping kernel equations (ERRATA item 1) on the triangle.

    .. math::

        \mu K^u_x = \lambda K^u_\xi + (c_1(\xi) - c_4(x)) K^u + c_3(\xi) K^m, \quad
        \mu K^m_x = -\mu K^m_\xi + c_2(\xi) K^u + (c_4(\xi) - c_4(x)) K^m,

        K^u(x, x) = -c_3(x)/(\lambda + \mu), \qquad K^m(x, 0) = \lambda r K^u(x, 0)/\mu.

    Parameters
    ----------
    plant : Plant2x2
    N : int
        Grid intervals (>= 2); the scheme is second order in ``1/N``.
    kernel_form : {"corrected", "as_printed"}
        ``"as_printed"`` is the paper's eq. (kernel_1), wrong for non-constant ``c4``.
    backend : {"compiled", "numpy"}
        Generated C (compiled once, cached on disk) or plain numpy; same answers.
    cache_dir : path, optional
        Directory of compiled libraries (default ``$HYPERNO_CACHE_DIR`` or ``~/.cache/hyperno``).
    extrapolate : bool
        Return the Richardson-extrapolated kernels (from grids ``N`` and ``N/2``) on the full
        ``N`` grid (``N`` even): the solver work of 1.25 solves plus the class-wise correction,
        one C pass with both marches for ``lam = mu`` or a fractional ``lam/mu`` (more numpy
        passes for an integer ratio ``> 1``): see ``benchmarks/RESULTS.md`` for the measured
        cost; for the gains alone, ``hyperno.discretize.extrapolated_gains``;
        measured fourth order for integer ``lam/mu``, third otherwise (see
        ``hyperno.discretize.kernels._richardson``).
    error_estimate : bool
        Attach an a posteriori estimate of the solver's own error (sup norm over the grid) from
        the ``N/2`` grid (and ``N/4`` if ``N`` is divisible by 4) as ``.error_estimate``.

    Returns
    -------
    KernelSolution
        ``.x`` (N+1,), ``.Ku`` and ``.Km`` (N+1, N+1); with ``extrapolate`` or
        ``error_estimate`` a ``RichardsonKernelSolution`` with ``.extrapolated`` and
        ``.error_estimate`` too.
    """
    if extrapolate or error_estimate:
        return richardson_solution(plant, check_grid_size(N), kernel_form=kernel_form,
                                   backend=backend, cache_dir=cache_dir,
                                   extrapolate=bool(extrapolate),
                                   error_estimate=bool(error_estimate))
    return solve_plain(plant, N, kernel_form=kernel_form, backend=backend, cache_dir=cache_dir)
