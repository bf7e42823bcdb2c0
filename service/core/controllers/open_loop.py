"""``open-loop``: a constant motor current whatever the wheel does (a test baseline: on dry it
locks the wheel, which the physical-consistency tests rely on)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from service.core.controllers.base import NominalModel, SlipReference, WheelCommand, WheelInput


@dataclass(frozen=True, slots=True)
class OpenLoopGains:
    current_a: float
    """The constant current command [A], clipped to the EMA limit."""


class OpenLoopController:
    # A module-level class named here: mypyc compiles no class nested in a class.
    Gains: ClassVar[type[OpenLoopGains]] = OpenLoopGains

    def __init__(self, model: NominalModel, slip_reference: SlipReference,
                 gains: OpenLoopGains) -> None:
        self.limit_a = model.current_limit_a
        self.gains = gains
        self.slip_reference = slip_reference.value if slip_reference.mode == "fixed" else 0.0

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        current = min(max(self.gains.current_a, -self.limit_a), self.limit_a)
        return WheelCommand(current, self.slip_reference)

    def state(self) -> dict[str, float]:
        return {}

    def resume(self, slip: float, gap_s: float) -> None:
        self.restart()

    def restart(self) -> None:
        pass  # no state
