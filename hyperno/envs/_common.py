"""What the two environments share: their errors, option parsing and action checks.

gymnasium is imported here (the envs room needs it); ``import hyperno`` never imports this room.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from hyperno._validation import HypernoError, ParameterError


class EnvOptionError(ParameterError):
    """An environment option is unknown or out of range (raised before any work)."""


class EnvActionError(HypernoError, gym.error.InvalidAction, ValueError):
    """The action given to ``step`` is not in the action space (wrong shape, NaN, ...)."""


class EnvResetNeeded(HypernoError, gym.error.ResetNeeded):
    """``step`` was called before ``reset`` or after the episode ended."""


Opt = TypeVar("Opt")


def make_options(cls: type[Opt], given: Mapping[str, Any], *, env_id: str,
                 per_episode: tuple[str, ...] = (), base: Opt | None = None) -> Opt:
    """Build the frozen options ``cls`` from keyword arguments, refusing unknown names.

    Parameters
    ----------
    cls : dataclass type
        The options class; its ``__post_init__`` validates the values.
    given : mapping
        ``gymnasium.make(..., **given)`` keywords, or ``reset(options=given)``.
    env_id : str
        For the messages.
    per_episode : tuple of str
        When not empty, only these names may be given (the ``reset`` options); the others
        fix the spaces and must be given to ``gymnasium.make``.
    base : options, optional
        The options to update (``reset``); the class defaults when omitted.
    """
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    allowed = per_episode or tuple(names)
    for key in given:
        if key not in allowed:
            where = ("reset(options=...)" if per_episode else f"gymnasium.make({env_id!r}, ...)")
            extra = ""
            if per_episode and key in names:
                extra = (f" {key!r} fixes the spaces or the episode length; give it to "
                         f"gymnasium.make({env_id!r}, {key}=...) instead.")
            raise EnvOptionError(
                f"unknown option {key!r} for {where}; allowed: "
                + ", ".join(repr(a) for a in allowed) + "." + extra,
                name=str(key), value=given[key], allowed=", ".join(allowed))
    if base is None:
        return cls(**given)
    return dataclasses.replace(base, **given)  # type: ignore[type-var]


def check_action(action: object, space: gym.spaces.Box) -> float:
    """The scalar action as a float, or :class:`EnvActionError` naming what is wrong.

    An action inside the box's shape but outside its bounds is clipped (as the usual
    ``ClipAction`` wrapper would), so a Gaussian policy's sample is accepted; a wrong shape,
    a non-number, NaN or infinity is refused.
    """
    if (isinstance(action, np.ndarray) and action.shape == space.shape
            and action.dtype.kind == "f"):
        value = float(action[0])  # the fast path: a float array of the right shape
        if math.isfinite(value):
            return min(max(value, float(space.low[0])), float(space.high[0]))
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise EnvActionError(f"action must be a number array of shape {space.shape}; got "
                             f"{action!r} of type {type(action).__name__}.") from None
    if a.shape != space.shape:
        raise EnvActionError(f"action must have shape {space.shape}; got shape {a.shape} "
                             f"({action!r}).")
    value = float(a.reshape(-1)[0])
    if not math.isfinite(value):
        raise EnvActionError(f"action = {value!r} must be finite.")
    return float(np.clip(value, space.low[0], space.high[0]))


def require_running(done: bool | None, env_id: str) -> None:
    """Raise :class:`EnvResetNeeded` before the first ``reset`` or after the episode ended."""
    if done is None:
        raise EnvResetNeeded(f"{env_id}: call reset() before step().")
    if done:
        raise EnvResetNeeded(f"{env_id}: the episode has ended (terminated or truncated); call "
                             "reset() before step().")


def whole_steps(T: float, dt: float) -> int:
    """``T / dt`` as an integer, or :class:`EnvOptionError` when ``T`` is not a whole number of
    steps (no silently shorter or longer episode)."""
    n = round(T / dt)
    if n < 1 or abs(n * dt - T) > 1e-9 * T:
        lo, hi = max(1, math.floor(T / dt)), math.ceil(T / dt)
        raise EnvOptionError(
            f"T = {T:g} s is not a whole number of steps dt = {dt:g} s (T/dt = {T / dt:.6g}); "
            f"use T = {lo * dt:.6g} or {hi * dt:.6g}, or a dt that divides T.",
            name="T", value=T, allowed=f"a multiple of dt = {dt:g}")
    return int(n)


def step_times(n: int, dt: float) -> tuple[float, ...]:
    """The times ``k * dt`` (s) after ``k = 0..n`` steps, rounded to 12 significant digits so
    that the float product shows as the time it is (6 * 0.1 is 0.6, not 0.6000000000000001);
    computed once per environment, since rounding costs more than a table look-up per step."""
    return tuple(float(f"{k * dt:.12g}") for k in range(n + 1))


def as_observation(values: NDArray[np.float64]) -> NDArray[np.float32]:
    """The observation array: float32, flattened (the blow-up limit keeps it finite)."""
    return values.astype(np.float32).reshape(-1)
