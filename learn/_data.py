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
LOSSES: tuple[str, ...] = ("relative_l2", "relative_l2_squared", "relative_lp")
"""The batch losses of :class:`hyperno.learn.TrainOptions`; here, free of torch, for the CLI."""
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


def holdout_split(data: KernelData, *, omega_band: tuple[float, float] | None = (5.0, 7.0),
                  r_band: tuple[float, float] | None = None, test_fraction: float = 0.1,
                  seed: int = 0) -> dict[str, KernelData]:
    """Split a loop set (:class:`~hyperno.learn.LoopSet`) into training and two held-out parts.

    Parameters
    ----------
    data : KernelData
        A loaded loop set: ``meta["truth"]`` maps each group (trajectory) to its plant,
        initial-state family and ``omega0`` (:func:`~hyperno.learn.load_dataset`).
    omega_band : (float, float), optional
        Trajectories of the ``"sine"`` family with ``omega0`` in this closed interval form
        ``"test_family"``: an initial-state family the training never sees.
    r_band : (float, float), optional
        Trajectories whose true ``r`` lies in this interval join ``"test_family"`` too
        (plants of a band the training never sees).
    test_fraction : float
        Fraction in ``(0, 1)`` of the remaining trajectories held out as ``"test_trajectories"``
        (new runs, from new random plants, of the training's families).
    seed : int
        Seed of the choice of ``"test_trajectories"``.

    Returns
    -------
    dict
        ``"train"``, ``"test_trajectories"``, ``"test_family"``: whole trajectories only, no
        trajectory in two parts. Each part's ``meta`` holds the split (``"holdout"``) and a
        ``content_hash`` derived from the dataset's and the split's, so a checkpoint trained on
        ``"train"`` records what it saw.
    """
    import hashlib
    import json

    from hyperno._validation import check_interval, check_real

    truth = data.meta.get("truth")
    if not isinstance(truth, dict) or not truth or "family" not in next(iter(truth.values())):
        raise DatasetError("holdout_split needs a loop set (hyperno dataset --set loop): its "
                           "meta['truth'] gives each trajectory's initial-state family.")
    check_real("test_fraction", test_fraction, low=0, high=1, low_open=True, high_open=True)
    band = None if omega_band is None else check_interval("omega_band", omega_band)
    rb = None if r_band is None else check_interval("r_band", r_band)
    groups = np.array(sorted(truth))

    def held(g: int) -> bool:
        d = truth[g]
        in_omega = (band is not None and d["family"] == "sine"
                    and band[0] <= d["omega0"] <= band[1])
        return bool(in_omega or (rb is not None and rb[0] <= d["r"] <= rb[1]))

    fam = np.array([held(int(g)) for g in groups], dtype=bool)
    rest = groups[~fam]
    n_test = max(1, int(round(test_fraction * rest.size)))
    if rest.size < 2 or not fam.any():
        raise DatasetError(f"holdout_split: {int(fam.sum())} trajectories in the held-out family "
                           f"and {rest.size} others; each part needs at least one (more draws, "
                           "or another band).")
    traj = np.random.default_rng(seed).choice(rest, size=min(n_test, rest.size - 1),
                                              replace=False)
    spec = {"omega_band": None if band is None else list(band),
            "r_band": None if rb is None else list(rb), "test_fraction": float(test_fraction),
            "seed": int(seed)}
    base = str(data.meta.get("content_hash", ""))
    out = {}
    for name, sel in (("test_family", np.isin(data.group, groups[fam])),
                      ("test_trajectories", np.isin(data.group, traj))):
        out[name] = sel
    out["train"] = ~(out["test_family"] | out["test_trajectories"])
    parts = {}
    for name, sel in out.items():
        part = data.subset(sel)
        h = hashlib.sha256(json.dumps({"data": base, "split": spec, "part": name},
                                      sort_keys=True).encode()).hexdigest()
        part.meta.update(holdout={**spec, "part": name}, content_hash=f"split:{h}")
        parts[name] = part
    return parts


def drop_zero_gains(data: KernelData) -> KernelData:
    """``data`` without its samples whose gains are exactly zero (in a trajectory set, the zero
    estimates at t = 0 of each run): their relative error is undefined."""
    nrm = np.abs(data.Ku1).sum(axis=1) + np.abs(data.Km1).sum(axis=1)
    return data.subset(nrm > 0)
