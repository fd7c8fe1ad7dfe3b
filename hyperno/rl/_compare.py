"""The comparison of issue 18: the exact adaptive loop, the network-based adaptive loop and
PPO at the paper's test frequencies, on one plant, grid, scheme, ``dt``, ``T`` and blow-up rule.

All runs start from :math:`u_0 = \\sin(\\omega_0 \\pi x)`, :math:`m_0 = x` on ``paper-2x2``
(the environment ``Hyperbolic2x2-v0``'s plant). The adaptive loops run through
:func:`hyperno.simulate` (numpy backend, ``U`` recomputed at each Runge-Kutta stage); PPO
runs on the environment (``U`` held over each step). Per run: the norm at ``T``, its peak,
the control effort :math:`(\\int_0^T U^2 dt)^{1/2}` and the wall and CPU time of the run.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hyperno.envs._hyperbolic import Hyperbolic2x2Options

from ._ppo import TEST_OMEGAS, Run, rollout_adaptive, rollout_ppo

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Row:
    """One controller at one ``omega0``: the run and its numbers.

    Attributes
    ----------
    label : str
        What ran (``"adaptive, exact kernels"``, ``"adaptive, network NAME"``, ``"PPO ..."``).
    run : Run
        The recorded run (states, ``U``, blow-up time).
    wall_s, cpu_s : float
        Wall and process CPU time of the run (s), the controller's evaluations included.
    ood, calls : int or None
        The network's out-of-distribution inputs and calls (network rows only).
    note : str
        Budget or model (the PPO training steps and time, the model's name).
    """

    label: str
    run: Run
    wall_s: float
    cpu_s: float
    ood: int | None = None
    calls: int | None = None
    note: str = ""

    def numbers(self) -> dict[str, float | None]:
        """``final_norm`` (NaN after a blow-up), ``peak_norm``, ``effort``, ``blowup_t``."""
        res = self.run.result
        m = self.run.metrics()
        U = np.asarray(res.U, dtype=np.float64)
        effort = float(np.sqrt(np.trapezoid(U * U, res.t)))
        return {"final_norm": m["final_norm"], "peak_norm": m["peak_norm"], "effort": effort,
                "blowup_t": None if self.run.blowup_t is None else float(self.run.blowup_t)}


def _timed(label: str, f: Any, **extra: Any) -> Row:
    w0, c0 = time.perf_counter(), time.process_time()
    run = f()
    return Row(label, run, time.perf_counter() - w0, time.process_time() - c0, **extra)


def network_provider(model: str, *, N: int) -> Any:
    """A :class:`hyperno.learn.NetworkKernels` of ``model`` (a shipped name, or a checkpoint
    file), counting out-of-distribution inputs (``on_ood="count"``) with the ``paper-2x2``
    projection box as its range (as the loop uses it)."""
    from hyperno._scenarios import paper_2x2_scenario
    from hyperno.learn import NetworkKernels, pretrained

    sc = paper_2x2_scenario()
    box = (sc.adaptation.c_bounds, sc.adaptation.r_bound)
    if Path(model).is_file():
        return NetworkKernels.from_checkpoint(model, N=N, on_ood="count", box=box)
    return pretrained(model, on_ood="count", box=box)


def compare(*, model: str | None, ppo: list[tuple[str, str | Path, str]],
            omegas: tuple[float, ...] = TEST_OMEGAS, T: float = 20.0, N: int = 20,
            record_every: int = 1) -> list[Row]:
    """Run every controller at every ``omega0``.

    Parameters
    ----------
    model : str or None
        The network of the network-based adaptive loop (a shipped name such as
        ``"paper-2x2-loop"``, or a checkpoint file); None leaves that row out.
    ppo : list of (label, model file, note)
        PPO checkpoints (``model.zip``; a ``vecnormalize.pkl`` beside it is used, frozen).
    omegas : tuple of float
        Test frequencies.
    T : float
        Horizon (s) of every run (a multiple of the environment's ``dt`` = 0.005 s).
    N : int
        Grid intervals (the network's grid).
    record_every : int
        Record every this many steps (1: the control effort is exact for the held ``U``).

    Returns
    -------
    list of Row
        Per ``omega0``: the exact adaptive loop, the network's, then each PPO checkpoint.
    """
    import torch

    torch.set_num_threads(1)
    options = Hyperbolic2x2Options(N=N, T=T)
    rows: list[Row] = []
    for w in omegas:
        rows.append(_timed("adaptive, exact kernels", lambda w=w: rollout_adaptive(
            options, w, record_every=record_every), note="exact kernels (numpy solver)"))
        if model is not None:
            net = network_provider(model, N=N)
            row = _timed(f"adaptive, network {Path(model).name}", lambda w=w, net=net:
                         rollout_adaptive(options, w, record_every=record_every, provider=net,
                                          name="adaptive-no"), note=str(model))
            rows.append(dataclasses.replace(row, ood=int(net.ood_count), calls=int(net.calls)))
        for label, path, note in ppo:
            rows.append(_timed(label, lambda w=w, path=path: rollout_ppo(
                path, options, w, record_every=record_every), note=note))
    return rows


def _fmt(v: float | None) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.3g}"


def caption(rows: list[Row]) -> str:
    """The table's caption line: the horizon ``T`` of "final norm at T", ``dt`` and ``N`` of
    the rows' runs (each distinct value, should the rows differ)."""
    def values(field: str) -> str:
        seen = dict.fromkeys(f"{getattr(r.run.options, field):g}" for r in rows)
        return " / ".join(seen) if seen else "-"

    return (f"paper-2x2, final norm at T = {values('T')} s, dt = {values('dt')} s, "
            f"N = {values('N')}:")


def table(rows: list[Row]) -> str:
    """The markdown table of the rows, after its :func:`caption` line."""
    lines = [caption(rows), "",
             "| omega0 | controller | final norm at T | peak norm | blow-up t (s) | control "
             "effort (int U^2 dt)^1/2 | out of distribution | wall s | CPU s | budget / "
             "model |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        n = r.numbers()
        ood = "-" if r.ood is None else f"{r.ood} of {r.calls}"
        lines.append(f"| {r.run.omega0:g} | {r.label} | {_fmt(n['final_norm'])} | "
                     f"{_fmt(n['peak_norm'])} | {_fmt(n['blowup_t'])} | {_fmt(n['effort'])} "
                     f"| {ood} | {r.wall_s:.2f} | {r.cpu_s:.2f} | {r.note} |")
    return "\n".join(lines)


STYLES = ("k-", "C1--", "C0-", "C3:", "C2-.", "C4-")


def figure(rows: list[Row], path: str | Path, *, title: str = "") -> Path:
    """Norms (top) and control inputs (bottom) over time, one column per ``omega0``."""
    from hyperno._plots import _plt, _save

    plt = _plt()
    omegas = sorted({r.run.omega0 for r in rows})
    labels = list(dict.fromkeys(r.label for r in rows))
    fig, axs = plt.subplots(2, len(omegas), figsize=(6.4 * len(omegas), 7.6), squeeze=False,
                            sharex=True)
    for j, w in enumerate(omegas):
        for r in rows:
            if r.run.omega0 != w:
                continue
            st = STYLES[labels.index(r.label) % len(STYLES)]
            res = r.run.result
            n = r.numbers()
            end = (f"blew up at {n['blowup_t']:.2f} s" if n["blowup_t"] is not None else
                   f"final {n['final_norm']:.2e}")
            axs[0, j].semilogy(res.t, res.norm() + 1e-300, st, lw=1.2,
                               label=f"{r.label} ({end})")
            axs[1, j].plot(res.t, res.U, st, lw=0.9, label=r.label)
        axs[0, j].set_title(rf"$u_0 = \sin({w:g}\pi x)$, $m_0 = x$", fontsize=10)
        axs[0, j].set_ylabel(r"$\|(u, m)\|_{L^2}$")
        axs[0, j].grid(True, which="both", alpha=0.3)
        axs[0, j].legend(fontsize=7)
        axs[1, j].set_ylabel("U(t)")
        axs[1, j].set_xlabel("t (s)")
        axs[1, j].grid(True, alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path, dpi=90)
