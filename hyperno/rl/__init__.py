"""Reinforcement learning against the adaptive controller: PPO training on the gymnasium
environments of :mod:`hyperno.envs` and the paper's comparison (stable-baselines3 and torch are
imported only by the functions that need them).

:func:`require_rl` is the one check of the optional extra ``rl`` (``hyperno rl`` and the PPO
benchmarks call it before any work); importing this package imports neither gymnasium nor
stable-baselines3.
"""

from __future__ import annotations

from hyperno._validation import require_extra

__all__ = ["RL_MODULES", "require_rl"]

#: The top-level modules of the extra ``rl``.
RL_MODULES = ("gymnasium", "stable_baselines3")


def require_rl(what: str) -> None:
    """Raise :class:`~hyperno._validation.MissingExtraError` (one line naming
    ``pip install -e '.[rl]'``) unless gymnasium and stable-baselines3 import.

    Parameters
    ----------
    what : str
        What needs them, as the message's subject (``"hyperno rl train"``, a benchmark).
    """
    require_extra("rl", *RL_MODULES, what=what)
