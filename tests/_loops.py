"""Shared by the tests of a network inside the compiled adaptive step (``test_network_loop.py``,
``test_network_loop_scaled.py``): one adaptive run of the paper-2x2 plant with a
``NetworkKernels`` provider on either loop backend, and the largest difference between two runs'
records. (A plain module beside the tests: pytest puts ``tests/`` on ``sys.path``.)"""

from __future__ import annotations

from typing import Any

import numpy as np

from hyperno import AdaptationOptions, AdaptiveBackstepping, paper_2x2_plant, simulate

FIELDS = ("u", "m", "U", "u_hat", "m_hat", "c_hat", "r_hat", "Ku1", "Km1", "V1")
"""The records compared: states, input, estimates, gains at x = 1 and the Lyapunov value."""


def run_network_loop(model: Any, backend: str, provider_backend: str = "torch", *,
                     options: AdaptationOptions, T: float = 2.0, N: int = 20,
                     **provider_kw: Any) -> tuple[Any, Any]:
    """``(result, provider)`` of the adaptive loop on the paper-2x2 plant with the network
    ``model`` as its kernel provider (``NetworkKernels(model, backend=provider_backend,
    **provider_kw)``), kernels every second step, ``dt = 0.005``, ``u0 = sin(2 pi x)``,
    ``m0 = x``, every fifth step recorded, on the loop ``backend`` ("numpy" or "compiled")."""
    from hyperno.learn._provider import NetworkKernels

    prov = NetworkKernels(model, backend=provider_backend, **provider_kw)
    ctrl = AdaptiveBackstepping(provider=prov, options=options, kernel_every=2)
    res = simulate(paper_2x2_plant(), ctrl, T=T, dt=0.005, N=N,
                   u0=lambda x: np.sin(2 * np.pi * x), m0=lambda x: x, record_every=5,
                   backend=backend)
    return res, prov


def record_difference(a: Any, b: Any, fields: tuple[str, ...] = FIELDS) -> float:
    """The largest absolute difference between two runs over ``fields``."""
    return max(float(np.max(np.abs(getattr(a, f) - getattr(b, f)))) for f in fields)
