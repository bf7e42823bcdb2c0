"""The hard real-time part of a control loop: check the inputs, run the pipeline, command the
EMAs. It owns the CAN side (``EmaBus``); from the I/O around it (MAVLink, parameters, STATUSTEXT,
the log) it takes only ``Inputs`` and gain updates, and gives back a ``ControlStep``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from service.core.pipeline import BrakePipeline, WheelOutput
from service.daemon.ema_bus import EmaBus
from service.daemon.inputs import Inputs
from service.daemon.validation import CheckedInputs, InputCheck


@dataclass(frozen=True, slots=True)
class ControlStep:
    """What one loop read and commanded."""

    inputs: CheckedInputs
    outputs: tuple[WheelOutput, ...]
    """Per wheel: the mode, slip and command sent."""
    reference_speed_mps: float | None
    """The pipeline's reference speed after the step [m/s] (None before any ground speed)."""


class BrakeControl:
    """One ``step`` per loop, ``period_s`` [s] apart."""

    def __init__(self, pipeline: BrakePipeline, check: InputCheck, ema: EmaBus, inputs: Inputs,
                 period_s: float) -> None:
        self.pipeline = pipeline
        self.check = check
        self.ema = ema
        self.inputs = inputs
        self.period_s = period_s
        self._last_step_s = float("nan")
        self._landed_since_armed = False
        """Whether the aircraft reported itself on the ground since the pipeline was armed."""

    def step(self, now_s: float) -> ControlStep:
        """The loop at ``now_s`` [s]: the EMAs have their commands when it returns."""
        self._rearm_in_the_air()
        checked = self.check.check(self.inputs, now_s)
        # A loop that comes more than a period late (a loop missed: the service stalled) is a
        # gap, and the pipeline re-enters from what is measured; less is the schedule's jitter.
        gap_s = now_s - self._last_step_s - self.period_s
        self._last_step_s = now_s
        outputs = tuple(self.pipeline.step(
            checked.sensors, checked.accel_mps2, self.period_s, checked.braking_allowed,
            checked.ground_speed_mps, checked.ground_speed_age_s, checked.usable,
            gap_s if gap_s > self.period_s else 0.0, checked.brake_mode, checked.on_ground,
            checked.position_fix))
        v_ref = self.pipeline.reference.speed_mps
        pipeline = self.pipeline
        self.check.track_stuck_wheels(outputs, v_ref, [pipeline.lock_threshold(w)
                                                       for w in range(len(outputs))])
        self.ema.send_commands(outputs)
        return ControlStep(checked, outputs, v_ref)

    def _rearm_in_the_air(self) -> None:
        """A daemon outlives its landings: once the aircraft is in the air after one, the
        pipeline is armed afresh (``BrakePipeline.rearm``), so that the next runway starts from
        nothing the last one taught. In the air every wheel is in STANDBY, released, so
        re-arming changes no command."""
        landed = self.inputs.landed
        if landed is None:
            return
        if landed.value:
            self._landed_since_armed = True
        elif self._landed_since_armed:
            self.pipeline.rearm()
            self._landed_since_armed = False

    def set_gains(self, gains: Any) -> None:
        """New gains for every wheel's controller, between two steps."""
        self.pipeline.set_gains(gains)

    def release_all(self) -> None:
        """Release every brake (at shutdown)."""
        self.ema.release_all()
