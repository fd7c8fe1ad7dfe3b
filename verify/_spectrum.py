r"""Spectra of the discretized loop: spectral abscissa against N, r, scheme and controller.

The eigenvalues of :func:`hyperno.discretize.linear_loop`'s :math:`A` show the open-loop
instability of ``paper-2x2`` and the slow open-loop stability of the paper's ARZ linearization
(ERRATA item 10: a real root near :math:`-1/90` 1/s) as numbers, not only as runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from hyperno.discretize import linear_loop
from hyperno.symbolic import Plant2x2


@dataclass(frozen=True, kw_only=True)
class SpectrumRow:
    """One linear loop's spectrum summary.

    Attributes
    ----------
    case : str
        Name of the plant.
    scheme, loop : str
    N : int
    r : float
        Boundary coefficient of the plant used.
    abscissa : float
        :math:`\\max \\mathrm{Re}\\,\\sigma(A)` (1/s); > 0 unstable.
    dominant : complex
        An eigenvalue with that real part (1/s).
    seconds : float
        Wall time to build :math:`A` (kernels included) and take its eigenvalues.
    """

    case: str
    scheme: str
    loop: str
    N: int
    r: float
    abscissa: float
    dominant: complex
    seconds: float

    def __str__(self) -> str:
        d = self.dominant
        dom = f"{d.real:+.5g}" + (f" {d.imag:+.4g}i" if abs(d.imag) > 1e-12 else "")
        return (f"| {self.case} | {self.scheme} | {self.loop} | {self.N} | {self.r:g} | "
                f"{self.abscissa:+.5g} | {dom} | {self.seconds:.2f} |")


@dataclass(frozen=True)
class SpectrumTable:
    """Rows of :class:`SpectrumRow`, printed as a markdown table."""

    rows: tuple[SpectrumRow, ...]

    HEADER = ("| case | scheme | loop | N | r | spectral abscissa (1/s) | dominant eigenvalue "
              "(1/s) | s |\n|---|---|---|---|---|---|---|---|")

    def __str__(self) -> str:
        return "\n".join([self.HEADER, *(str(r) for r in self.rows)])

    def select(self, **kw: object) -> list[SpectrumRow]:
        """Rows whose attributes equal the given values."""
        return [r for r in self.rows if all(getattr(r, k) == v for k, v in kw.items())]


def spectrum_row(plant: Plant2x2, N: int, *, case: str = "plant", scheme: str = "upwind2",
                 loop: str = "open-loop") -> SpectrumRow:
    """The spectrum summary of one linear loop (see :func:`hyperno.discretize.linear_loop`)."""
    t0 = time.perf_counter()
    L = linear_loop(plant, N, scheme=scheme, loop=loop)
    ev = L.eigenvalues()
    top = ev.real.max()
    ties = ev[ev.real >= top - 1e-12 * max(1.0, abs(top))]
    dom = ties[np.argmax(ties.imag)]  # of a complex pair, the one with positive imaginary part
    return SpectrumRow(case=case, scheme=scheme, loop=loop, N=N, r=float(plant.r),
                       abscissa=float(ev.real.max()), dominant=complex(dom),
                       seconds=time.perf_counter() - t0)


def spectrum_sweep(plant: Plant2x2, *, case: str = "plant", Ns: Iterable[int] = (20, 40, 80),
                   rs: Sequence[float] | None = None, schemes: Iterable[str] = ("upwind1",
                                                                                   "upwind2"),
                   loops: Iterable[str] = ("open-loop", "backstepping"),
                   progress: Callable[[SpectrumRow], None] | None = None) -> SpectrumTable:
    """Spectral abscissa for every combination of ``Ns`` x ``rs`` x ``schemes`` x ``loops``.

    ``rs`` replaces the plant's boundary coefficient ``r`` (None: the plant's own).
    """
    rows = []
    for r in (rs if rs is not None else (plant.r,)):
        p = replace(plant, r=float(r))
        for scheme in schemes:
            for loop in loops:
                for N in Ns:
                    row = spectrum_row(p, N, case=case, scheme=scheme, loop=loop)
                    rows.append(row)
                    if progress is not None:
                        progress(row)
    return SpectrumTable(tuple(rows))


def paper_spectra(*, Ns: Sequence[int] = (20, 40, 80, 160), rs: Sequence[float] = (1, 2, 3, 4, 5),
                  r_grid: int = 80, arz_Ns: Sequence[int] = (20, 50, 100, 200),
                  progress: Callable[[SpectrumRow], None] | None = None
                  ) -> dict[str, SpectrumTable]:
    """The report's tables: ``paper-2x2`` against N (r = 4) and against r (N = ``r_grid``), both
    schemes, open loop and exact backstepping; the paper's ARZ linearization, open loop,
    against N."""
    from hyperno import paper_2x2_plant
    from hyperno.symbolic import paper_arz

    p = paper_2x2_plant()
    return {
        "paper-2x2 vs N": spectrum_sweep(p, case="paper-2x2", Ns=Ns, progress=progress),
        "paper-2x2 vs r": spectrum_sweep(p, case="paper-2x2", Ns=(r_grid,), rs=rs,
                                         progress=progress),
        "paper-arz vs N": spectrum_sweep(paper_arz().to_plant2x2(), case="paper-arz", Ns=arz_Ns,
                                         loops=("open-loop",), progress=progress),
    }
