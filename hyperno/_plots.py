"""Figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hyperno.discretize import KernelSolution


def plot_kernels(sol: KernelSolution, path: str | Path, *, title: str = "") -> Path:
    """Plot ``Ku`` and ``Km`` on the triangle (as the paper's kernel figure) into ``path``.

    Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 4.6))
    X, XI = np.meshgrid(sol.x, sol.x, indexing="ij")
    for k, (name, K) in enumerate((("K^u", sol.Ku), ("K^m", sol.Km))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        Z = np.ma.masked_invalid(np.array(K))
        ax.plot_surface(XI, X, Z, cmap="viridis", linewidth=0, antialiased=True,
                        rstride=max(1, sol.N // 60), cstride=max(1, sol.N // 60))
        ax.set_xlabel(r"$\xi$")
        ax.set_ylabel(r"$x$")
        ax.set_title(rf"${name}(x, \xi)$")
        ax.view_init(elev=28, azim=-125)
    fig.suptitle(title or f"Backstepping kernels, N = {sol.N} ({sol.kernel_form} form)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _heat(ax, x, t, Z, title: str, xlabel: str = "x", cmap: str = "RdBu_r") -> None:
    im = ax.pcolormesh(x, t, Z, shading="auto", cmap=cmap)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("t (s)")
    ax.set_title(title)
    ax.figure.colorbar(im, ax=ax)


def plot_states_2x2(res, path: str | Path, *, title: str) -> Path:
    """u(x, t) and m(x, t) of a :class:`SimulationResult` as space-time maps, plus the norm."""
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.2))
    _heat(axs[0], res.x, res.t, res.u, "u(x, t)")
    _heat(axs[1], res.x, res.t, res.m, "m(x, t)")
    axs[2].semilogy(res.t, res.norm() + 1e-300)
    axs[2].set_xlabel("t (s)")
    axs[2].set_title(r"$\|(u, m)\|_{L^2}$")
    axs[2].grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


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


def plot_estimates_2x2(res, c_true: np.ndarray, r_true: float, path: str | Path) -> Path:
    """Final estimates c_hat_i(x, T) against c_i(x), and r_hat(t) against r."""
    plt = _plt()
    fig, axs = plt.subplots(1, 5, figsize=(18, 3.4))
    for i in range(4):
        axs[i].plot(res.x, c_true[i], "b--", label=f"$c_{i + 1}$")
        axs[i].plot(res.x, res.c_hat[-1, i], "r-", label=rf"$\hat c_{i + 1}(x, T)$")
        axs[i].set_xlabel("x")
        axs[i].legend()
    axs[4].axhline(r_true, color="b", ls="--", label="r")
    axs[4].plot(res.t, res.r_hat, "r-", label=r"$\hat r(t)$")
    axs[4].set_xlabel("t (s)")
    axs[4].legend()
    fig.tight_layout()
    return _save(fig, path)


def plot_arz_states(res, arz, path: str | Path, *, title: str) -> Path:
    """Density (veh/km) and speed (m/s) maps of an :class:`ARZResult`, plus the deviation."""
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.2))
    _heat(axs[0], res.x, res.t, 1000 * res.rho, r"$\rho(x, t)$ (veh/km)", "x (m)", "viridis")
    _heat(axs[1], res.x, res.t, res.v, "v(x, t) (m/s)", "x (m)", "viridis")
    axs[2].semilogy(res.t, res.deviation(arz) + 1e-300)
    axs[2].set_xlabel("t (s)")
    axs[2].set_title("relative deviation from equilibrium")
    axs[2].grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_arz_estimate(res, arz, path: str | Path) -> Path:
    """c_hat(x, t) at a few times against the true c(x) (unit interval)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    x = res.loop.x
    c_true = arz.to_plant2x2().sample(x)[2]
    ax.plot(x * arz.length, c_true, "b--", lw=2, label="c(x), true")
    idx = np.unique(np.linspace(0, res.t.size - 1, 5).astype(int))
    for k in idx:
        ax.plot(x * arz.length, res.loop.c_hat[k, 2], label=rf"$\hat c$ at t = {res.t[k]:.0f} s")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("1/s")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
