"""Why a simulation stopped: one exception family for every failed closed-loop run.

:class:`SimulationError` is the base (a :class:`~hyperno._validation.HypernoError`, and a
``RuntimeError`` as the blow-up always was); :class:`SimulationBlowUp` is the driver's blow-up
rule, :class:`PositivityLoss` a plant whose state left its physical domain (the ARZ density).
Each carries ``result``: what was recorded up to the failure (or None).
"""

from __future__ import annotations

from hyperno._validation import HypernoError


class SimulationError(HypernoError, RuntimeError):
    """A closed-loop run failed; ``result`` holds what was recorded up to the failure (or None).
    """

    def __init__(self, message: str, result: object = None) -> None:
        super().__init__(message)
        self.result = result


class SimulationBlowUp(SimulationError):
    """The simulated state left every sensible bound; the message gives the time and the size."""


class PositivityLoss(SimulationError):
    """The plant's state left its physical domain (for ARZ: a density <= 0 or not finite)."""


class ControllerOutputError(SimulationError):
    """A controller returned a ``U`` that is not a finite real number (a bug in the
    controller, not an unstable loop)."""
