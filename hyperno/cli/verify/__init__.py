"""The subcommands over :mod:`hyperno.verify`: ``hyperno bounds`` (``_bounds``: the proof's
constants and epsilon_0) and ``hyperno certify`` (``_certify``: a verdict for a trained network
against the loop's stability margin)."""
