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
