"""Gymnasium environments of hyperno: ``Hyperbolic2x2-v0`` and ``ARZ-v0``.

Importing this room registers both ids with gymnasium::

    import gymnasium as gym
    import hyperno.envs  # noqa: F401  (registers the ids)
    env = gym.make("Hyperbolic2x2-v0", omega0=2.0, N=20)

``import hyperno`` does not import this room (nor gymnasium).
"""

import gymnasium as _gym

from ._arz import ARZEnv as ARZEnv
from ._arz import ARZOptions as ARZOptions
from ._common import EnvActionError as EnvActionError
from ._common import EnvOptionError as EnvOptionError
from ._common import EnvResetNeeded as EnvResetNeeded
from ._hyperbolic import Hyperbolic2x2Env as Hyperbolic2x2Env
from ._hyperbolic import Hyperbolic2x2Options as Hyperbolic2x2Options

ENV_IDS = ("Hyperbolic2x2-v0", "ARZ-v0")
"""The registered ids."""

for _id, _entry in (("Hyperbolic2x2-v0", "hyperno.envs._hyperbolic:Hyperbolic2x2Env"),
                    ("ARZ-v0", "hyperno.envs._arz:ARZEnv")):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point=_entry)
