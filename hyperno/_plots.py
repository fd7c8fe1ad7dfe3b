"""Figures.

Each ``plot_*`` function writes one PNG and returns its path; the matching ``*_figure`` function
builds the same :class:`matplotlib.figure.Figure` without writing it (what the tests inspect).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno.discretize import KernelSolution


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    _plt().close(fig)
    return path


def _l2(f: NDArray[np.float64], dx: float) -> NDArray[np.float64]:
    """Trapezoidal L2 norm over the last axis."""
    sq = f**2
    return np.sqrt(dx * (sq.sum(axis=-1) - 0.5 * (sq[..., 0] + sq[..., -1])))


def change_times(t: NDArray[np.float64], history: NDArray[np.float64], n: int = 6
                 ) -> NDArray[np.intp]:
    """Indices of ``n`` times that split the path of ``history`` into equal lengths.

    ``history`` has time on its first axis; the path length is the sum of the norms of its
    increments, so the times crowd where the history changes and thin out where it is frozen
    (an estimate that moves for 20 s of a 300 s run gets most of its curves in those 20 s).
    The first and last times are always included; returns sorted unique indices.
    """
    h = np.asarray(history, dtype=float).reshape(len(t), -1)
    step = np.linalg.norm(np.diff(h, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(step)])
    if s[-1] <= 0:
        return np.array([0, len(t) - 1])
    idx = np.searchsorted(s, np.linspace(0.0, s[-1], n))
    return np.unique(np.clip(np.concatenate([[0], idx, [len(t) - 1]]), 0, len(t) - 1))


def _time_colours(k: int) -> list:
    import matplotlib

    cmap = matplotlib.colormaps["plasma"]
    return [cmap(0.85 * i / max(1, k - 1)) for i in range(k)]


def _fmt_t(t: float) -> str:
    return f"{t:.3g} s"


# kernels -----------------------------------------------------------------------------------
def kernel_figure(sol: KernelSolution, *, title: str = "") -> Any:
    """The figure of :func:`plot_kernels`: ``K^u`` and ``K^m`` as surfaces over the triangle,
    each with a z label and a colour bar spanning the kernel's range."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 4.8))
    X, XI = np.meshgrid(sol.x, sol.x, indexing="ij")
    for k, (name, K) in enumerate((("K^u", sol.Ku), ("K^m", sol.Km))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        Z = np.ma.masked_invalid(np.array(K))
        lo, hi = float(np.nanmin(K)), float(np.nanmax(K))
        surf = ax.plot_surface(XI, X, Z, cmap="viridis", vmin=lo, vmax=hi, linewidth=0,
                               antialiased=True, rstride=max(1, sol.N // 60),
                               cstride=max(1, sol.N // 60))
        ax.set_xlabel(r"$\xi$")
        ax.set_ylabel(r"$x$")
        ax.zaxis.set_rotate_label(False)
        ax.set_zlabel(rf"${name}(x, \xi)$", rotation=90, labelpad=6)
        ax.set_title(rf"${name}(x, \xi)$ on $0 \leq \xi \leq x \leq 1$")
        ax.view_init(elev=28, azim=-125)
        cb = fig.colorbar(surf, ax=ax, shrink=0.6, pad=0.04)
        cb.set_label(rf"${name}$")
    fig.suptitle(title or f"Backstepping kernels, N = {sol.N} ({sol.kernel_form} form)")
    fig.subplots_adjust(left=0.02, right=0.97, wspace=0.15)
    return fig


def plot_kernels(sol: KernelSolution, path: str | Path, *, title: str = "") -> Path:
    """Plot ``Ku`` and ``Km`` on the triangle (as the paper's kernel figure) into ``path``.

    Returns the path written.
    """
    return _save(kernel_figure(sol, title=title), path, dpi=130)


# 2x2 runs ----------------------------------------------------------------------------------
LOG_GROWTH = 100.0
"""A state map whose amplitude grows by more than this factor over the run (an unstable open
loop) gets a symmetric log colour scale: on a linear one only its last moments would show."""


def symlog_ticks(linthresh: float, vmax: float, most: int = 4) -> list[float]:
    """Colour-bar ticks of a symmetric log scale: 0 and at most ``most`` powers of ten on each
    side, none closer to 0 than 1.5 decades above ``linthresh`` (matplotlib's default puts
    0 and +-linthresh one decade's length apart, and their labels run into each other)."""
    lo = math.ceil(math.log10(linthresh) + 1.5)
    hi = math.floor(math.log10(vmax))
    decades = list(range(lo, hi + 1))
    if len(decades) > most:
        step = math.ceil(len(decades) / most)
        decades = decades[::-1][::step][::-1]  # keep the largest
    if not decades:
        return [-vmax, 0.0, vmax]
    return [-(10.0**k) for k in reversed(decades)] + [0.0] + [10.0**k for k in decades]


def _power_label(v: float) -> str:
    if v == 0:
        return "0"
    k = math.log10(abs(v))
    if abs(k - round(k)) > 1e-9:
        return f"{v:.2g}"
    return ("$-10^{%d}$" if v < 0 else "$10^{%d}$") % round(k)


def _heat(ax: Any, x: NDArray[np.float64], t: NDArray[np.float64], Z: NDArray[np.float64],
          title: str, xlabel: str = "x", cmap: str = "RdBu_r", label: str = "", *,
          ylabel: str | None = "t (s)", title_size: float | None = None) -> Any:
    """A space-time map; a diverging ``cmap`` gets limits symmetric about zero, so that zero
    is the colormap's neutral centre, and a symmetric log scale (linear up to the initial
    amplitude) if the amplitude grows by more than :data:`LOG_GROWTH`. NaN (a triangle's
    upper half) is left blank; ``ylabel=None`` leaves the axis unlabelled (a panel beside a
    labelled one)."""
    kw: dict = {}
    if cmap in ("RdBu_r", "RdBu", "coolwarm", "seismic", "bwr"):
        amp = np.nanmax(np.abs(Z), axis=1)  # the amplitude at each time
        vmax = float(np.nanmax(amp)) or 1.0
        start = amp[amp > 0]
        if start.size and vmax > LOG_GROWTH * start[0]:
            from matplotlib.colors import SymLogNorm

            kw = {"norm": SymLogNorm(linthresh=float(start[0]), vmin=-vmax, vmax=vmax)}
            title = f"{title} (symmetric log scale)"
        else:
            kw = {"vmin": -vmax, "vmax": vmax}
    im = ax.pcolormesh(x, t, np.ma.masked_invalid(Z), shading="auto", cmap=cmap, **kw)
    ax.set_xlabel(xlabel)
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=title_size)
    cb = ax.figure.colorbar(im, ax=ax)
    if "norm" in kw:
        ticks = symlog_ticks(kw["norm"].linthresh, kw["norm"].vmax)
        cb.set_ticks(ticks, labels=[_power_label(v) for v in ticks])
        cb.minorticks_off()
    if label:
        cb.set_label(label)
    return im


def states_2x2_figure(res: Any, *, title: str) -> Any:
    """The figure of :func:`plot_states_2x2`."""
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.2))
    _heat(axs[0], res.x, res.t, res.u, "u(x, t)", label="u")
    _heat(axs[1], res.x, res.t, res.m, "m(x, t)", label="m")
    axs[2].semilogy(res.t, res.norm() + 1e-300)
    axs[2].set_xlabel("t (s)")
    axs[2].set_ylabel(r"$\|(u, m)\|_{L^2}$")
    axs[2].set_title(r"$\|(u, m)\|_{L^2} = (\int_0^1 u^2 + m^2\,dx)^{1/2}$")
    axs[2].grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_states_2x2(res: Any, path: str | Path, *, title: str) -> Path:
    """u(x, t) and m(x, t) of a :class:`SimulationResult` as space-time maps (colour scale
    centred on zero), plus the norm."""
    return _save(states_2x2_figure(res, title=title), path)


def plot_control(results: dict, path: str | Path, *, ylabel: str = "U(t)") -> Path:
    """Control inputs of several runs over time."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for name, res in results.items():
        ax.plot(res.t, res.U, label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def estimates_2x2_figure(res: Any, c_true: NDArray[np.float64], r_true: float, *,
                         times: int = 6) -> Any:
    r"""The figure of :func:`plot_estimates_2x2`.

    Top row: :math:`\hat c_i(x, t)` at ``times`` times chosen by :func:`change_times` against
    :math:`c_i(x)`, and :math:`\hat r(t)` against :math:`r`. Bottom: the relative estimate
    errors :math:`\|c_i - \hat c_i(\cdot, t)\|_{L^2}/\|c_i\|_{L^2}` and
    :math:`|r - \hat r(t)|/|r|`, and the identifier functional :math:`V_1(t)` with the state
    norm.
    """
    plt = _plt()
    fig = plt.figure(figsize=(18, 7.4))
    gs = fig.add_gridspec(2, 5, height_ratios=(1.0, 0.9))
    x, t = res.x, res.t
    dx = float(x[1] - x[0])
    hist = np.concatenate([res.c_hat.reshape(len(t), -1), res.r_hat[:, None]], axis=1)
    idx = change_times(t, hist, times)
    colours = _time_colours(len(idx))
    for i in range(4):
        ax = fig.add_subplot(gs[0, i])
        ax.plot(x, c_true[i], "k--", lw=2, label=f"$c_{i + 1}(x)$, true")
        for k, col in zip(idx, colours, strict=True):
            ax.plot(x, res.c_hat[k, i], color=col, lw=1.3, label=f"t = {_fmt_t(t[k])}")
        ax.set_xlabel("x")
        ax.set_title(rf"$\hat c_{i + 1}(x, t)$")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    ax = fig.add_subplot(gs[0, 4])
    ax.axhline(r_true, color="k", ls="--", lw=2, label="r, true")
    ax.plot(t, res.r_hat, "r-", label=r"$\hat r(t)$")
    ax.set_xlabel("t (s)")
    ax.set_title(r"$\hat r(t)$")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax = fig.add_subplot(gs[1, 0:3])
    floor = 1e-8
    for i in range(4):
        err = _l2(c_true[i][None, :] - res.c_hat[:, i], dx) / max(_l2(c_true[i], dx), 1e-300)
        ax.semilogy(t, np.maximum(err, floor),
                    label=rf"$\|c_{i + 1} - \hat c_{i + 1}\| / \|c_{i + 1}\|$")
    ax.semilogy(t, np.maximum(np.abs(r_true - res.r_hat) / max(abs(r_true), 1e-300), floor),
                "k", label=r"$|r - \hat r| / |r|$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"relative estimate error (floor {floor:g})")
    ax.set_title(r"estimate errors over time ($L^2$ in $x$)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax = fig.add_subplot(gs[1, 3:5])
    if res.V1 is not None:
        ax.semilogy(t, res.V1 + 1e-300, label=r"$V_1(t)$ (identifier functional)")
    ax.semilogy(t, res.norm() + 1e-300, label=r"$\|(u, m)\|_{L^2}$")
    ax.set_xlabel("t (s)")
    ax.set_title(r"identifier functional $V_1$ and state norm")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_estimates_2x2(res: Any, c_true: np.ndarray, r_true: float, path: str | Path, *,
                       times: int = 6) -> Path:
    """History of the estimates: c_hat_i(x, t) at a few times against c_i(x), r_hat(t)
    against r, and the estimate errors over time (see :func:`estimates_2x2_figure`)."""
    return _save(estimates_2x2_figure(res, c_true, r_true, times=times), path)


# ARZ runs ----------------------------------------------------------------------------------
def arz_open_loop_gain(arz: Any) -> float:
    r"""Loop gain :math:`|r_0| v^*/\mu\,(1 - e^{-L/(\tau v^*)})` of the linearised ARZ open
    loop with constant inflow and the speed actuated at :math:`x = L` (ERRATA item 10): below
    one the open loop decays (slowly), above one it is unstable."""
    v = float(arz.v_star)
    return abs(arz.r0) * v / arz.mu * (1.0 - np.exp(-arz.length / (arz.tau * v)))


def _arz_note(arz: Any) -> str:
    g = arz_open_loop_gain(arz)
    if g < 1:
        return (f"Open loop is stable here: loop gain |r0| v*/mu (1 - exp(-L/(tau v*))) = "
                f"{g:.2f} < 1, it decays slowly (ERRATA 10); the controller's value is the speed "
                "of convergence.")
    return f"Open loop is unstable here: loop gain {g:.2f} >= 1 (ERRATA 10)."


def arz_states_figure(res: Any, arz: Any, *, title: str) -> Any:
    """The figure of :func:`plot_arz_states`."""
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.6))
    _heat(axs[0], res.x, res.t, 1000 * res.rho, r"$\rho(x, t)$ (veh/km)", "x (m)", "viridis",
          label="veh/km")
    _heat(axs[1], res.x, res.t, res.v, "v(x, t) (m/s)", "x (m)", "viridis", label="m/s")
    axs[2].semilogy(res.t, res.deviation(arz) + 1e-300)
    axs[2].set_xlabel("t (s)")
    axs[2].set_ylabel(r"relative deviation $\delta(t)$ from $(\rho^*, v^*)$")
    axs[2].set_title(r"$\delta = \mathrm{rms}_x(\rho/\rho^* - 1) + \mathrm{rms}_x(v/v^* - 1)$",
                     fontsize=10)
    axs[2].grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.text(0.5, 0.01, _arz_note(arz), ha="center", fontsize=8.5, style="italic")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig


def plot_arz_states(res: Any, arz: Any, path: str | Path, *, title: str) -> Path:
    """Density (veh/km) and speed (m/s) maps of an :class:`ARZResult`, plus the relative
    deviation from equilibrium (defined on the figure; see ``relative_deviation``)."""
    return _save(arz_states_figure(res, arz, title=title), path)


def arz_estimate_history(res: Any, arz: Any) -> dict[str, NDArray[np.float64]]:
    r"""What the ARZ estimate figure shows, as arrays over the recorded times.

    Returns a dict with ``t`` (s); ``error`` :math:`\|c - \hat c(\cdot, t)\|_{L^2}` on the
    unit interval (1/s); ``excitation`` :math:`\int_0^1 u_1^2\,dx` (m²/s², the regressor of the
    update law, eq. lawc); ``V1`` the recorded identifier functional.
    """
    lp = res.loop
    dx = float(lp.x[1] - lp.x[0])
    c_true = arz.to_plant2x2().sample(lp.x)[2]
    return {"t": lp.t, "error": _l2(c_true[None, :] - lp.c_hat[:, 2], dx),
            "excitation": _l2(lp.u, dx) ** 2, "V1": lp.V1}


def arz_estimate_figure(res: Any, arz: Any, *, times: int = 6) -> Any:
    """The figure of :func:`plot_arz_estimate`."""
    plt = _plt()
    lp = res.loop
    x = lp.x
    L = arz.length
    c_true = arz.to_plant2x2().sample(x)[2]
    t = lp.t
    ch = lp.c_hat[:, 2]
    idx = change_times(t, ch, times)
    colours = _time_colours(len(idx))
    fig, axs = plt.subplots(1, 3, figsize=(17, 4.6))
    ax = axs[0]
    ax.plot(x * L, c_true, "k--", lw=2, label="c(x), true")
    for k, col in zip(idx, colours, strict=True):
        ax.plot(x * L, ch[k], color=col, lw=1.3, label=rf"$\hat c$ at t = {_fmt_t(t[k])}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("c (1/s)")
    ax.set_title(r"estimate $\hat c(x, t)$ against $c(x) = -e^{-x/(\tau v^*)}/\tau$")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    ax = axs[1]
    for k, col in zip(idx, colours, strict=True):
        ax.plot(x * L, c_true - ch[k], color=col, lw=1.3, label=f"t = {_fmt_t(t[k])}")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel(r"$c - \hat c$ (1/s)")
    ax.set_title(r"estimate error $c(x) - \hat c(x, t)$")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    h = arz_estimate_history(res, arz)
    ax = axs[2]
    rel = h["error"] / max(h["error"][0], 1e-300)
    ax.plot(t, rel, "C3", lw=2, label=r"$\|c - \hat c\|_{L^2} / \|c - \hat c(0)\|_{L^2}$")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel("t (s), linear below 1 s")
    ax.set_ylabel(r"$\|c - \hat c(t)\|_{L^2} / \|c - \hat c(0)\|_{L^2}$", color="C3")
    ax.grid(True, which="both", alpha=0.3)
    tw = ax.twinx()
    tw.semilogy(t, h["excitation"] + 1e-300, "C0", label=r"excitation $\int_0^1 u_1^2 dx$")
    tw.set_ylabel(r"$\int_0^1 u_1^2\,dx$ (m$^2$/s$^2$)", color="C0")
    ax.set_title("the estimate moves only while $u_1$ excites it")
    note = (f"No persistent excitation: the regressor u1 of the update law (eq. lawc) decays "
            f"with the state, so {settling_clause(t, ch)}, with ||c - c-hat|| at "
            f"{rel[-1]:.2f} x its initial value.\n"
            "The update law keeps c-hat bounded and the loop stable; it does not promise "
            "c-hat -> c (parameter drift, not a defect: see README).\n" + _arz_note(arz))
    fig.text(0.5, 0.015, note, ha="center", va="bottom", fontsize=9, style="italic",
             linespacing=1.5)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    return fig


SETTLED_BY = 0.9
"""The ARZ estimate figure says when c-hat settled (99 % of its change done) only if that is
before this fraction of the run; later, the run ends before the estimate has settled."""


def settling_clause(t: NDArray[np.float64], history: NDArray[np.float64]) -> str:
    """Words on when an estimate stopped moving, for a caption.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times (s), increasing.
    history : ndarray, shape (n, m)
        The estimate at each sample.

    Returns
    -------
    str
        ``"c-hat stops moving (99 % of its change is done by t = ... s of the ... s run)"``
        when that time ``t_99`` (the first sample from which the estimate stays within 1 % of
        its largest distance from the final value) is before :data:`SETTLED_BY` of the run;
        otherwise that it is still moving when the run ends (the 99 % time would be trivially
        close to the end).
    """
    moved = np.abs(history - history[-1]).max(axis=1)
    within = moved <= 0.01 * max(moved.max(), 1e-300)
    # the first sample after which the estimate stays within 1 %
    outside = np.flatnonzero(~within)
    k = 0 if outside.size == 0 else min(outside[-1] + 1, len(t) - 1)
    span = t[-1] - t[0]
    if span > 0 and t[k] - t[0] < SETTLED_BY * span:
        return (f"c-hat stops moving (99 % of its change is done by t = {t[k]:.3g} s of the "
                f"{t[-1]:g} s run)")
    return (f"c-hat slows down but is still moving when the run ends at t = {t[-1]:g} s "
            f"(more than 1 % of its change away from its final value at t = "
            f"{t[outside[-1]]:.3g} s; a longer --T shows where it settles)")


def plot_arz_estimate(res: Any, arz: Any, path: str | Path, *, times: int = 6) -> Path:
    """History of the ARZ estimate: c_hat(x, t) at times where it changes against the true
    c(x), the estimate error, and its L2 norm over time with the excitation (unit interval)."""
    return _save(arz_estimate_figure(res, arz, times=times), path)
