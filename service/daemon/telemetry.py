"""BRAKE_STATUS: the brake system's state for the autopilot and the ground station, sent at
``[mavlink] brake_status_rate_hz``."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from protocols import mavlink_codec as mc
from service.core.brake_modes import ModeGovernor
from service.core.modes import Mode, aircraft_mode
from service.daemon.control import ControlStep
from service.daemon.standby import Role

ROLE_TO_MAV = {Role.SOLE: mc.ServiceRole.SOLE, Role.PRIMARY: mc.ServiceRole.PRIMARY,
               Role.TOOK_OVER: mc.ServiceRole.TOOK_OVER}
"""BRAKE_STATUS ``role`` of each ``Role``."""


def brake_status(step: ControlStep, controller_states: Sequence[Mapping[str, float]],
                 faults: int, t_s: float, clock: tuple[int, int, float] = (0, 0, math.nan),
                 governor: ModeGovernor | None = None, role: Role = Role.SOLE) -> Any:
    """The BRAKE_STATUS message of a loop at ``t_s`` [s since the start] with the reported
    ``faults`` bits; ``controller_states``: each wheel's ``WheelController.state()``;
    ``clock``: (clock_offset [us], timesync_rtt [us], sample_age_max [s])
    (``TimeSyncClient.status_fields``); ``governor``: the pipeline's, for the brake mode's
    target, deceleration and limit flag (None: the mode alone); ``role``: this process's
    (``service/daemon/standby.py``)."""
    wheels = []
    for out, ema, state in zip(step.outputs, step.inputs.ema, controller_states, strict=True):
        wheels.append(mc.WheelTelemetry(
            slip=out.slip if math.isfinite(out.slip) else math.nan,
            slip_reference=out.command.slip_reference, current_a=out.command.current_a,
            clamp_force_n=ema.clamp_force_n if ema else math.nan,
            peak_friction=state.get("peak_friction", math.nan),
            optimal_slip=state.get("optimal_slip", math.nan),
            mode=Mode(out.mode).to_mav(), ema_faults=int(ema.faults) if ema else 0))
    v_ref = step.reference_speed_mps
    mode = step.inputs.brake_mode
    return mc.build_brake_status(mc.BrakeStatus(
        time_usec=round(t_s * 1e6), reference_speed_mps=v_ref if v_ref is not None
        else math.nan, mode=aircraft_mode(Mode(o.mode) for o in step.outputs).to_mav(),
        faults=mc.BrakeFault(faults), wheels=tuple(wheels), clock_offset_us=clock[0],
        timesync_rtt_us=clock[1], sample_age_max_s=clock[2],
        brake_mode=mode.to_mav(),
        brake_target=governor.target_of(mode) if governor is not None else math.nan,
        deceleration_mps2=governor.decel_mps2 if governor is not None else math.nan,
        stop_position_m=governor.predicted_stop_m if governor is not None else math.nan,
        role=ROLE_TO_MAV[role],
        brake_flags=brake_flags(governor)))


def brake_flags(governor: ModeGovernor | None) -> mc.BrakeFlags:
    """BRAKE_STATUS ``brake_flags`` of the pipeline's governor (none without one)."""
    flags = mc.BrakeFlags.NONE
    if governor is not None:
        if governor.limited:
            flags |= mc.BrakeFlags.LIMITED
        if governor.rto_armed:
            flags |= mc.BrakeFlags.RTO_ARMED
        if governor.rto_triggered:
            flags |= mc.BrakeFlags.RTO_TRIGGERED
        if governor.overrun_m > 0.0:
            flags |= mc.BrakeFlags.STOP_OVERRUN
        if governor.position_lost:
            flags |= mc.BrakeFlags.POSITION_LOST
    return flags

