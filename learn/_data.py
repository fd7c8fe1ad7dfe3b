"""The in-memory form of a kernel dataset: what dataset files load into and what training reads.

Pure numpy, no torch: the on-disk format and its generators (``_dataset.py``) and the models and
training (``_deeponet.py``, ``_train.py``) meet here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import HypernoError

MODEL_PRESETS: tuple[str, ...] = ("gain", "paper", "scaled")
"""The DeepONet presets (:mod:`hyperno.learn._deeponet`, ``scaled`` in
:mod:`hyperno.learn._scaled`); here, free of torch, for the CLI."""
DEVICES: tuple[str, ...] = ("cpu", "cuda")
"""The torch devices training runs on (:mod:`hyperno.learn._train`)."""


class DatasetError(HypernoError, ValueError):
    """A dataset is malformed: a missing field, an inconsistent shape, a non-finite value."""


@dataclass(frozen=True, kw_only=True, eq=False)
class KernelData:
    """Samples of the parameter-to-kernel map on one grid.

    Attributes
    ----------
    x : ndarray, shape (N+1,)
        Grid ``x_i = i/N`` of the unit interval.
    lam, mu : float
        Transport speeds the kernels were solved for.
    c : ndarray, shape (n, 4, N+1)
        Coefficients (estimates) :math:`\\hat c_1..\\hat c_4` sampled on ``x``.
    r : ndarray, shape (n,)
        Boundary coefficient (estimate) :math:`\\hat r`.
    Ku1, Km1 : ndarray, shape (n, N+1)
        Control gains :math:`K^u(1, \\xi_j)`, :math:`K^m(1, \\xi_j)`.
    Ku, Km : ndarray, shape (n, N+1, N+1), or None
        Full kernels, ``K[s, i, j] = K(x_i, xi_j)`` for ``j <= i``, NaN above the diagonal;
        None for a gains-only dataset.
    group : ndarray of int, shape (n,)
        Which trajectory (set (a)) or independent draw (set (b)) each sample belongs to. Train/test
        splits are made by group, never by sample, so correlated snapshots of one trajectory never
        straddle the split.
    meta : dict
        Provenance: kernel form, bounds, generator and its parameters, seed, package version.
    """

    x: NDArray[np.float64]
    lam: float
    mu: float
    c: NDArray[np.float64]
    r: NDArray[np.float64]
    Ku1: NDArray[np.float64]
    Km1: NDArray[np.float64]
    group: NDArray[np.int64]
    Ku: NDArray[np.float64] | None = None
    Km: NDArray[np.float64] | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n1 = np.asarray(self.x).size
        n = np.asarray(self.r).size
        expect = {"c": (n, 4, n1), "r": (n,), "Ku1": (n, n1), "Km1": (n, n1), "group": (n,)}
        if self.Ku is not None or self.Km is not None:
            expect.update(Ku=(n, n1, n1), Km=(n, n1, n1))
        for name, shape in expect.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise DatasetError(f"KernelData.{name} has shape {got}; expected {shape} "
                                   f"(n = {n} samples, N + 1 = {n1} grid points).")
        for name in ("c", "r", "Ku1", "Km1"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise DatasetError(f"KernelData.{name} has non-finite values.")

    @property
    def N(self) -> int:
        """Grid intervals."""
        return int(np.asarray(self.x).size - 1)

    def __len__(self) -> int:
        return int(np.asarray(self.r).size)

    def subset(self, index: NDArray[np.int64] | NDArray[np.bool_]) -> KernelData:
        """The samples selected by ``index`` (an integer or boolean array over samples)."""
        def pick(a: NDArray | None) -> NDArray | None:
            return None if a is None else np.asarray(a)[index]

        return KernelData(x=self.x, lam=self.lam, mu=self.mu, c=pick(self.c), r=pick(self.r),
                          Ku1=pick(self.Ku1), Km1=pick(self.Km1), group=pick(self.group),
                          Ku=pick(self.Ku), Km=pick(self.Km), meta=dict(self.meta))

    def split_by_group(self, test_fraction: float, *, rng: np.random.Generator
                       ) -> tuple[KernelData, KernelData]:
        """``(train, test)`` with whole groups on one side; at least one group in each."""
        if not 0.0 < test_fraction < 1.0:
            raise DatasetError(f"test_fraction = {test_fraction!r} must lie in (0, 1).")
        groups = np.unique(self.group)
        if groups.size < 2:
            raise DatasetError(f"a split by group needs at least 2 groups; this dataset has "
                               f"{groups.size}.")
        n_test = min(groups.size - 1, max(1, int(round(test_fraction * groups.size))))
        test_groups = rng.choice(groups, size=n_test, replace=False)
        is_test = np.isin(self.group, test_groups)
        return self.subset(~is_test), self.subset(is_test)
