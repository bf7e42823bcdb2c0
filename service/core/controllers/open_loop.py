"""``open-loop``: a constant motor current whatever the wheel does (a test baseline: on dry it
locks the wheel, which the physical-consistency tests rely on), at most the static current of a
brake mode's force ceiling."""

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
        self.amps_per_n = model.current_limit_a / model.stall_clamp_force_n
        self.gains = gains
        self.slip_reference = slip_reference.value if slip_reference.mode == "fixed" else 0.0

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        # The brake mode's ceiling as the static current that holds it (K_T i = a P / eta).
        top = min(self.limit_a, self.amps_per_n * inp.force_ceiling_n)
        current = min(max(self.gains.current_a, -self.limit_a), top)
        return WheelCommand(current, self.slip_reference,
                            at_ceiling=top < min(self.gains.current_a, self.limit_a))

    def state(self) -> dict[str, float]:
        return {}

    def resume(self, slip: float, gap_s: float) -> None:
        self.restart()

    def restart(self) -> None:
        pass  # no state
