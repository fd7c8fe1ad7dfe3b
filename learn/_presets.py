"""The model presets in one registry: each preset's config class, module class and statistics
fit, and the functions that dispatch on a config's ``preset`` (so no preset module imports
another's caller: ``_deeponet`` holds ``gain`` and ``paper``, ``_scaled`` builds on it, and this
module sits above both)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hyperno._validation import check_choice

from ._data import MODEL_PRESETS, KernelData
from ._deeponet import (
    GainDeepONet,
    GainNetConfig,
    KernelOperator,
    ModelConfigError,
    PaperDeepONet,
    PaperNetConfig,
    fit_deeponet_statistics,
)
from ._scaled import ScaledGainNet, ScaledNetConfig, fit_scaled_statistics


@dataclass(frozen=True, kw_only=True)
class Preset:
    """One model preset: what :func:`make_config`, :func:`fit_statistics` and
    :func:`build_model` need to know of it."""

    name: str
    """The preset's name (``config.preset``)."""
    config: type
    """Its frozen config dataclass (keyword-only, ``N`` first)."""
    module: type[KernelOperator]
    """Its torch module, built from a config."""
    fit_statistics: Callable[[Any, KernelData], dict[str, NDArray[np.float64]]]
    """Normalization statistics from training data, ``(config, data) -> dict``."""


PRESET_REGISTRY: dict[str, Preset] = {
    p.name: p for p in (
        Preset(name="gain", config=GainNetConfig, module=GainDeepONet,
               fit_statistics=fit_deeponet_statistics),
        Preset(name="paper", config=PaperNetConfig, module=PaperDeepONet,
               fit_statistics=fit_deeponet_statistics),
        Preset(name="scaled", config=ScaledNetConfig, module=ScaledGainNet,
               fit_statistics=fit_scaled_statistics),
    )
}
assert tuple(sorted(PRESET_REGISTRY)) == tuple(sorted(MODEL_PRESETS))


def preset_of(name: str | None) -> Preset:
    """The registry entry of preset ``name``; an unknown name raises ``ModelConfigError``
    naming the choices."""
    check_choice("preset", name, MODEL_PRESETS, error=ModelConfigError)
    return PRESET_REGISTRY[name]  # type: ignore[index]


def config_from_dict(d: dict) -> Any:
    """Inverse of :func:`~hyperno.learn._deeponet.config_to_dict`; unknown presets or fields
    raise ``ModelConfigError``."""
    d = dict(d)
    preset = d.pop("preset", None)
    cls = preset_of(preset).config
    names = {f.name for f in fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ModelConfigError(f"unknown fields {sorted(unknown)} for preset {preset!r}.")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def make_config(preset: str, *, N: int, **kwargs: object) -> Any:
    """The config of ``preset`` on ``N`` intervals, with ``kwargs`` overriding its defaults."""
    return preset_of(preset).config(N=N, **kwargs)


def _entry_of_config(config: object) -> Preset:
    entry = PRESET_REGISTRY.get(getattr(config, "preset", None))  # type: ignore[arg-type]
    if entry is None or not isinstance(config, entry.config):
        raise ModelConfigError(f"config must be one of the presets' configs "
                               f"({', '.join(p.config.__name__ for p in PRESET_REGISTRY.values())}"
                               f"); got {type(config).__name__}.")
    return entry


def fit_statistics(config: object, data: KernelData) -> dict[str, NDArray[np.float64]]:
    """Normalization statistics of ``config``'s model from training data ``data`` (the preset's
    own fit; see :func:`~hyperno.learn._deeponet.fit_deeponet_statistics` and
    :func:`~hyperno.learn._scaled.fit_scaled_statistics` for the keys and shapes)."""
    return _entry_of_config(config).fit_statistics(config, data)


def build_model(config: object, stats: dict[str, NDArray[np.float64]] | None = None
                ) -> KernelOperator:
    """The module of ``config`` (float32), with its statistics set if ``stats`` is given."""
    model = _entry_of_config(config).module(config)
    if stats is not None:
        model.set_statistics(stats)
    return model
