"""Reliability test support: a controller wrapper that proves nothing unvalidated reaches the
slip controllers."""

from __future__ import annotations

import math
from typing import Any

from service.core.controllers.base import WheelCommand, WheelInput
from service.daemon.service import Service
from service.daemon.validation import MAX_CLAMP_FORCE_MARGIN, MAX_WHEEL_SPEED_RADPS

MAX_ACCEL_MPS2 = 16 * 9.80665


def input_violations(inp: WheelInput, stall_clamp_force_n: float) -> list[str]:
    """Why ``inp`` should never have reached a controller (empty: it is fine)."""
    checks = {
        "aircraft_speed_mps": 0.0 <= inp.aircraft_speed_mps <= 150.0,
        "aircraft_accel_mps2": abs(inp.aircraft_accel_mps2) <= MAX_ACCEL_MPS2,
        "wheel_speed_radps": 0.0 <= inp.wheel_speed_radps <= MAX_WHEEL_SPEED_RADPS,
        "motor_current_a": abs(inp.motor_current_a) <= 50.0,
        "clamp_force_n": -1000.0 <= inp.clamp_force_n
        <= stall_clamp_force_n * MAX_CLAMP_FORCE_MARGIN,
        "motor_speed_radps": abs(inp.motor_speed_radps) <= 1000.0,
    }
    # A NaN fails every comparison above, so non-finite values are caught too.
    return [f"{name}={getattr(inp, name)!r}" for name, good in checks.items()
            if not good or not math.isfinite(getattr(inp, name))]


class CheckedController:
    """Delegates to a real controller and records every input it would not have accepted."""

    def __init__(self, inner: Any, stall_clamp_force_n: float) -> None:
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "_stall_n", stall_clamp_force_n)
        object.__setattr__(self, "steps", 0)
        object.__setattr__(self, "violations", [])

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        object.__setattr__(self, "steps", self.steps + 1)
        bad = input_violations(inp, self._stall_n)
        if bad:
            self.violations.append(bad)
        return self._inner.step(inp, dt_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._inner, name, value)  # BrakePipeline.set_gains sets ``gains``


def check_controllers(service: Service) -> list[CheckedController]:
    """Wrap every wheel controller of ``service``; returns the wrappers."""
    stall = service.cfg.model.stall_clamp_force_n
    wrapped = [CheckedController(c, stall) for c in service.pipeline.controllers]
    service.pipeline.controllers = wrapped  # type: ignore[assignment]
    return wrapped
