r"""``hyperno simulate --controller adaptive-no --model CKPT``: the adaptive loop with the gains of
a trained network (:class:`hyperno.learn.NetworkKernels`) beside the exact-kernel adaptive loop,
the gain error along the network's run, and the paper's comparison figures.

The gain error at a recorded time is the error of the network at the estimates the network's
loop had then: :math:`\|\hat K_{NO}(1, \cdot) - K(1, \cdot)\| / \|K(1, \cdot)\|` with
:math:`K` the exact gains of the same :math:`(\hat c(t), \hat r(t))` (both kernels together, the
Euclidean norm of the grid values; the norm is floored at :data:`NORM_FLOOR` times its median
over the run, since zero estimates have zero gains): the perturbation
:math:`\hat K(1, \xi) - K(1, \xi)` of the proof. Its maximum over the run is printed with the
out-of-distribution count.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._plots import _arz_note, _heat, _l2, _plt, _save
from hyperno.discretize.loop._compare import NORM_FLOOR as NORM_FLOOR
from hyperno.discretize.loop._compare import gain_errors_along as gain_errors_along
from hyperno.discretize.loop._compare import loop_mse_percent as loop_mse_percent

from ._common import CLIError

NO = "adaptive-no"
ON_OOD_CLI: tuple[str, ...] = ("count", "fallback")
"""The choices of ``simulate --on-ood`` (of :data:`hyperno.learn._provider.ON_OOD`, those that
let the run go on)."""


def check_model_options(args: argparse.Namespace) -> None:
    """Refuse ``--model`` without ``adaptive-no`` and ``adaptive-no`` without ``--model``."""

    if args.model is not None and args.controller != NO:
        raise CLIError(f"--model {args.model} is for --controller {NO} (the network's gains in "
                       f"the adaptive loop); --controller {args.controller} does not use it.")
    if getattr(args, "on_ood", "count") != "count" and args.controller != NO:
        raise CLIError(f"--on-ood {args.on_ood} is for --controller {NO}.")
    if args.controller == NO and args.model is None:
        raise CLIError(f"--controller {NO} needs --model CKPT, a checkpoint written by "
                       "'hyperno train' or the name of a shipped model "
                       "(hyperno.learn.pretrained()).")


def network_provider(path: str, *, N: int, lam: float, mu: float, scenario: str,
                     on_ood: str = "count") -> Any:
    """The checkpoint's :class:`NetworkKernels` (counting out-of-distribution inputs), after
    checking that it was trained on this run's grid and transport speeds. torch runs on one
    thread: a batch-1 evaluation gains nothing from more, and on shared cores extra threads
    spin (a 600-step loop at N = 20 took 20 s instead of 3 s with two threads)."""
    import torch

    from hyperno.learn._pretrained import resolve_model
    from hyperno.learn._provider import NetworkKernels
    from hyperno.learn._train import load_checkpoint


    # a file, or a shipped model's name (its checksum checked; its version pinned by it)
    file = resolve_model(path)
    shipped = str(file) != path
    # missing, truncated, another format or version: CheckpointError
    ck = load_checkpoint(file, check_version=not shipped)
    g = ck.grid
    # the plant first: a model of another plant is not fixed by another --N
    for name, want in (("lam", lam), ("mu", mu)):
        if not np.isclose(float(g[name]), want, rtol=1e-9, atol=0.0):
            raise CLIError(f"--model {path} was trained for {name} = {g[name]:g}; scenario "
                           f"{scenario} has {name} = {want:g} (a model of another plant).")
    if int(g["N"]) != N:
        raise CLIError(f"--model {path} was trained on a grid of N = {g['N']} intervals; this run "
                       f"uses N = {N}. Pass --N {g['N']}, or train a model on N = {N}.")
    torch.set_num_threads(1)
    return NetworkKernels(ck.model, on_ood=on_ood, name=path if shipped else str(file),
                          lam=float(g["lam"]), mu=float(g["mu"]))


def _tri_masked(K: NDArray[np.float64]) -> Any:
    return np.ma.masked_invalid(np.asarray(K, dtype=float))


def _positive(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` with its zeros (the two loops agree exactly at t = 0) as NaN, for a log axis: a
    floor such as ``+ 1e-300`` would stretch the axis over 300 decades."""
    a = np.asarray(a, dtype=float)
    return np.where(a > 0, a, np.nan)


def kernels_figure(loop: Any, net: Any, exact: Any, errors: dict, *, title: str) -> Any:
    """Kernels at the final time: the exact triangles of the network run's final estimates, the
    network's gains against the exact gains and their error (the triangle error too for a
    full-kernel model), and the relative gain error over the run."""
    import torch

    plt = _plt()
    c, r = loop.c_hat[-1], float(loop.r_hat[-1])
    Ku, Km = exact.solver.triangle(c, r)
    gu, gm = net.gains(c, r)
    eu, em = exact.gains(c, r)
    x = loop.x
    full = net.model.config.preset == "paper"
    fig, axs = plt.subplots(2, 3, figsize=(16, 8.4))
    for k, (name, K) in enumerate((("K^u", Ku), ("K^m", Km))):
        _heat(axs[0, k], x, x, _tri_masked(K), rf"exact ${name}(x, \xi)$ at $t = {loop.t[-1]:g}$ s",
              xlabel=r"$\xi$", cmap="viridis", label=rf"${name}$")
        axs[0, k].set_ylabel("x")
    if full:
        with torch.no_grad():
            out = net.model(torch.as_tensor(c[None], dtype=torch.float32),
                            torch.as_tensor([r], dtype=torch.float32))[0].double().numpy()
        i, j = np.tril_indices(len(x))
        err = np.full((len(x), len(x)), np.nan)
        err[i, j] = out[0] - Ku[i, j]
        _heat(axs[0, 2], x, x, _tri_masked(err), r"network $-$ exact, $K^u(x, \xi)$",
              xlabel=r"$\xi$", label="error")
        axs[0, 2].set_ylabel("x")
    else:
        axs[0, 2].axis("off")
        axs[0, 2].text(0.02, 0.5, "gain-only model: it predicts K(1, xi) only;\nthe control "
                       "law and the proof's perturbation\nneed nothing else", fontsize=11,
                       va="center")
    ax = axs[1, 0]
    ax.plot(x, eu, "k-", lw=2, label=r"$K^u(1, \xi)$ exact")
    ax.plot(x, gu, "C1--", lw=1.5, label=r"$K^u(1, \xi)$ network")
    ax.plot(x, em, "C7-", lw=2, label=r"$K^m(1, \xi)$ exact")
    ax.plot(x, gm, "C0--", lw=1.5, label=r"$K^m(1, \xi)$ network")
    ax.set_xlabel(r"$\xi$")
    ax.set_title("gains at the final estimates")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax = axs[1, 1]
    ax.plot(x, gu - eu, "C1", label=r"$K^u$: network $-$ exact")
    ax.plot(x, gm - em, "C0", label=r"$K^m$: network $-$ exact")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(r"$\xi$")
    ax.set_title("gain error at the final time")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax = axs[1, 2]
    ax.semilogy(errors["t"], np.maximum(errors["rel"], 1e-16), "C3")
    if errors["ood"].any():
        ax.semilogy(errors["t"][errors["ood"]], np.maximum(errors["rel"][errors["ood"]], 1e-16),
                    "kx", ms=4, label="input out of distribution")
        ax.legend(fontsize=8)
    ax.set_xlabel("t (s)")
    ax.set_title(r"$\|\hat K_{NO}(1,\cdot) - K(1,\cdot)\| / \|K(1,\cdot)\|$ along the run")
    ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def common_samples(exact: Any, net: Any) -> int:
    """How many leading recorded samples the two runs share: all of them, or fewer when one
    run stopped at the blow-up limit (a partial run). Both record at the same times, so the
    first ``n`` samples of each are at the same ``t``; a mismatch is a ``ValueError``."""
    n = min(exact.t.size, net.t.size)
    if not np.allclose(exact.t[:n], net.t[:n], rtol=0.0, atol=1e-9):
        raise ValueError("the exact and network runs were not recorded at the same times.")
    return n


def _stopped(exact: Any, net: Any) -> str:
    """A title suffix naming the run that stopped early (blow-up), or ''."""
    te, tn = float(exact.t[-1]), float(net.t[-1])
    if tn < te:
        return f" (the network's loop blew up at t = {tn:g} s; differences up to then)"
    if te < tn:
        return f" (the exact loop blew up at t = {te:g} s; differences up to then)"
    return ""


def states_2x2_compare_figure(exact: Any, net: Any, *, title: str) -> Any:
    """u, m of the network's loop and their differences from the exact-kernel loop, and both
    norms; after a blow-up of either run, the differences cover the times both reached."""
    plt = _plt()
    n = common_samples(exact, net)
    title += _stopped(exact, net)
    fig, axs = plt.subplots(2, 3, figsize=(16, 8.4))
    _heat(axs[0, 0], net.x, net.t, net.u, "u(x, t), network gains", label="u")
    _heat(axs[0, 1], net.x, net.t, net.m, "m(x, t), network gains", label="m")
    t = net.t[:n]
    _heat(axs[1, 0], net.x, t, net.u[:n] - exact.u[:n], r"$u_{NO} - u_{exact}$", label="error")
    _heat(axs[1, 1], net.x, t, net.m[:n] - exact.m[:n], r"$m_{NO} - m_{exact}$", label="error")
    ax = axs[0, 2]
    ax.semilogy(exact.t, exact.norm() + 1e-300, "k", label="exact kernels")
    ax.semilogy(net.t, net.norm() + 1e-300, "C1--", label="network")
    ax.set_xlabel("t (s)")
    ax.set_title(r"$\|(u, m)\|_{L^2}$")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax = axs[1, 2]
    dx = float(net.x[1] - net.x[0])
    diff = np.sqrt(_l2(net.u[:n] - exact.u[:n], dx) ** 2 + _l2(net.m[:n] - exact.m[:n], dx) ** 2)
    ax.semilogy(t, _positive(diff), "C3")
    ax.set_xlabel("t (s)")
    ax.set_title(r"$\|(u, m)_{NO} - (u, m)_{exact}\|_{L^2}$")
    ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def states_arz_compare_figure(exact: Any, net: Any, arz: Any, *, title: str) -> Any:
    """rho, v of the network's ARZ loop, their differences from the exact-kernel loop, and both
    deviations from equilibrium."""
    plt = _plt()
    n = common_samples(exact, net)
    title += _stopped(exact, net)
    t = net.t[:n]
    d_rho, d_v = net.rho[:n] - exact.rho[:n], net.v[:n] - exact.v[:n]
    fig, axs = plt.subplots(2, 3, figsize=(16, 8.4))
    _heat(axs[0, 0], net.x, net.t, 1000 * net.rho, r"$\rho(x, t)$ (veh/km), network gains",
          "x (m)", "viridis", label="veh/km")
    _heat(axs[0, 1], net.x, net.t, net.v, "v(x, t) (m/s), network gains", "x (m)", "viridis",
          label="m/s")
    _heat(axs[1, 0], net.x, t, 1000 * d_rho,
          r"$\rho_{NO} - \rho_{exact}$ (veh/km)", "x (m)", label="veh/km")
    _heat(axs[1, 1], net.x, t, d_v, r"$v_{NO} - v_{exact}$ (m/s)", "x (m)",
          label="m/s")
    ax = axs[0, 2]
    ax.semilogy(exact.t, exact.deviation(arz) + 1e-300, "k", label="exact kernels")
    ax.semilogy(net.t, net.deviation(arz) + 1e-300, "C1--", label="network")
    ax.set_xlabel("t (s)")
    ax.set_title(r"relative deviation from $(\rho^*, v^*)$")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax = axs[1, 2]
    ax.semilogy(t, _positive(np.sqrt(np.mean(d_rho ** 2, axis=1)) / arz.rho_star),
                "C3", label=r"rms$_x(\rho_{NO} - \rho_{exact}) / \rho^*$")
    ax.semilogy(t, _positive(np.sqrt(np.mean(d_v ** 2, axis=1)) / arz.v_star),
                "C0", label=r"rms$_x(v_{NO} - v_{exact}) / v^*$")
    ax.set_xlabel("t (s)")
    ax.set_title("difference of the two closed loops")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.text(0.5, 0.01, _arz_note(arz), ha="center", fontsize=8.5, style="italic")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return fig


def estimates_compare_figure(exact: Any, net: Any, c_true: NDArray[np.float64], r_true: float,
                             adapted: tuple[bool, ...], *, x_scale: float = 1.0,
                             x_label: str = "x", title: str, note: str | None = None) -> Any:
    r"""Final estimates of both loops against the truth (the adapted coefficients), and the
    relative estimate errors of both loops over time (``x_scale`` scales the plotted x, for
    ARZ in metres; ``note``, a line under the panels)."""
    plt = _plt()
    idx = [i for i in range(4) if adapted[i]]
    n = len(idx) + 1
    fig, axs = plt.subplots(1, n, figsize=(4.2 * n, 4.0), squeeze=False)
    x = net.x
    dx = float(x[1] - x[0])
    for a, i in zip(axs[0], idx, strict=False):
        a.plot(x * x_scale, c_true[i], "k--", lw=2, label="true")
        a.plot(x * x_scale, exact.c_hat[-1, i], "C7", lw=1.5, label="exact kernels")
        a.plot(x * x_scale, net.c_hat[-1, i], "C1--", lw=1.5, label="network")
        a.set_xlabel(x_label)
        a.set_title(rf"$\hat c_{i + 1}$ at $t = {net.t[-1]:g}$ s")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    a = axs[0, -1]
    for res, style, lab in ((exact, "-", "exact kernels"), (net, "--", "network")):
        for i in idx:
            err = _l2(c_true[i][None, :] - res.c_hat[:, i], dx) / max(_l2(c_true[i], dx), 1e-300)
            a.semilogy(res.t, np.maximum(err, 1e-8), style, label=rf"$c_{i + 1}$, {lab}")
        if adapted[4]:
            a.semilogy(res.t, np.maximum(np.abs(r_true - res.r_hat) / abs(r_true), 1e-8),
                       "k" + style, label=rf"$r$, {lab}")
    a.set_xlabel("t (s)")
    a.set_title("relative estimate errors")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=7, ncol=2)
    fig.suptitle(title)
    if note:
        fig.text(0.5, 0.01, note, ha="center", fontsize=8.5, style="italic")
    fig.tight_layout(rect=(0, 0.05 if note else 0, 1, 1))
    return fig


def write_figures(scenario: str, sc: Any, runs: dict, net: Any, exact: Any, errors: dict,
                  out: Path) -> list[Path]:
    """The comparison figures of the exact (``runs["adaptive"]``) and network
    (``runs["adaptive-no"]``) loops into ``out``; returns the files written."""
    arz = scenario == "paper-arz"
    e_run, n_run = runs["adaptive"], runs[NO]
    e_loop, n_loop = (e_run.loop, n_run.loop) if arz else (e_run, n_run)
    stem = out / f"{scenario}_{NO}"
    files = [_save(kernels_figure(n_loop, net, exact, errors,
                                  title=f"{scenario}: kernels of the network loop's final "
                                        f"estimates ({Path(net.name).name})"),
                   f"{stem}_kernels.png")]
    if arz:
        files.append(_save(states_arz_compare_figure(e_run, n_run, sc.arz,
                                                     title="ARZ: network gains against exact "
                                                           "kernels"), f"{stem}_states.png"))
        plant = sc.arz.to_plant2x2()
        c_true, r_true, scale, xl = plant.sample(n_loop.x), plant.r, sc.arz.length, "x (m)"
    else:
        files.append(_save(states_2x2_compare_figure(e_run, n_run,
                                                     title="paper-2x2: network gains against "
                                                           "exact kernels"), f"{stem}_states.png"))
        c_true, r_true, scale, xl = sc.plant.sample(n_loop.x), sc.plant.r, 1.0, "x"
    files.append(_save(estimates_compare_figure(e_loop, n_loop, c_true, r_true,
                                                tuple(sc.adaptation.adapt), x_scale=scale,
                                                x_label=xl,
                                                title=f"{scenario}: estimates of both loops",
                                                note=_arz_note(sc.arz) if arz else None),
                       f"{stem}_estimates.png"))
    return files
