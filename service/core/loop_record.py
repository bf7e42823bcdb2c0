"""The ``/uavbrake/loop`` log record (``protocols/log_schema.json``): one per control loop, built
here for the daemon and the lockstep simulator alike. Pure: values in, the record out."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from service.core.pipeline import WheelOutput, WheelSensors


def loop_record(*, t_s: float, index: int, start_ns: int, compute_us: float,
                lateness_us: float, overruns: int, reference_speed_mps: float | None,
                speed_age_s: float, accel_mps2: float, accel_age_s: float, mode: str,
                sensors: Sequence[WheelSensors], wheel_speed_age_s: float | Sequence[float],
                ema_age_s: Sequence[float], outputs: Sequence[WheelOutput],
                controller_states: Sequence[Mapping[str, float]], faults: int | None = None,
                truth: Mapping[str, Any] | None = None,
                command_us: float | None = None,
                wheel_speed_sources: Sequence[str | None] | None = None,
                sample_ages_s: tuple[float, float, float] | None = None,
                clock_synced: bool | None = None,
                brake: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """One loop record.

    ``t_s``: time since the run started [s]; ``index``: loop counter; ``start_ns``: loop start
    on the monotonic clock [ns]; ``compute_us``, ``lateness_us``: the loop's work and how late
    it started [us]; ``overruns``: ticks skipped so far. ``reference_speed_mps``: the
    pipeline's reference speed [m/s] (None before the first ground-speed sample: logged as
    NaN); ``speed_age_s``, ``accel_age_s``: age of the last ground-speed and acceleration
    inputs [s]; ``accel_mps2``: the acceleration used [m/s^2]; ``mode``: the aircraft's
    ``Mode``.
    Per wheel, in wheel order: ``sensors`` (the values used), ``ema_age_s`` (age of the last
    EMA status [s]), ``outputs`` and ``controller_states`` (``WheelController.state()``);
    ``wheel_speed_age_s``: the wheel speed's age [s], one for every wheel or one per wheel;
    ``wheel_speed_sources``: per wheel, the source its wheel speed came from (``can``,
    ``mavlink``, None: none fresh and valid; omitted when None). ``faults``: the BRAKE_STATUS
    fault bits (the daemon's; omitted when None). ``truth``: the plant's truth (the
    simulator's; omitted when None). ``command_us``: loop start to the last EMA command sent
    [us] (the daemon's; omitted when None). ``sample_ages_s``: since their measurement, the
    last WHEEL_DISTANCE, ground-speed and acceleration samples [s], and ``clock_synced``:
    whether TIMESYNC placed them (the daemon's; omitted when None). ``brake``: the brake mode
    (``ModeGovernor.record``; omitted when None, which is ``max``); each wheel's
    ``force_ceiling_n`` is there while its ceiling is finite."""
    aircraft: dict[str, Any] = {
        "speed_mps": math.nan if reference_speed_mps is None else reference_speed_mps,
        "speed_age_s": speed_age_s, "accel_mps2": accel_mps2, "accel_age_s": accel_age_s,
        "mode": mode}
    if faults is not None:
        aircraft["faults"] = faults
    if sample_ages_s is not None:
        wheel_distance_s, ground_speed_s, accel_s = sample_ages_s
        aircraft["sample_ages_s"] = {"wheel_distance": wheel_distance_s,
                                     "ground_speed": ground_speed_s, "accel": accel_s}
    if clock_synced is not None:
        aircraft["clock_synced"] = clock_synced
    if brake is not None:
        aircraft["brake"] = dict(brake)
    loop: dict[str, Any] = {"index": index, "start_ns": start_ns, "compute_us": compute_us,
                            "lateness_us": lateness_us, "overruns": overruns}
    if command_us is not None:
        loop["command_us"] = command_us
    ages = [float(wheel_speed_age_s)] * len(sensors) \
        if isinstance(wheel_speed_age_s, (int, float)) else list(wheel_speed_age_s)
    wheels: list[dict[str, Any]] = [{
        "wheel_speed_radps": s.wheel_speed_radps, "wheel_speed_age_s": ws_age,
        "motor_current_a": s.motor_current_a, "clamp_force_n": s.clamp_force_n,
        "motor_speed_radps": s.motor_speed_radps, "ema_age_s": ema_s, "slip": o.slip,
        "slip_reference": o.command.slip_reference, "current_cmd_a": o.command.current_a,
        "mode": o.mode, "controller": state}
        for s, ws_age, ema_s, o, state in zip(sensors, ages, ema_age_s, outputs,
                                              controller_states, strict=True)]
    for wheel, o in zip(wheels, outputs, strict=True):
        if not math.isnan(o.observed_radps):
            wheel["observer_wheel_speed_radps"] = o.observed_radps
        if not math.isinf(o.force_ceiling_n):
            wheel["force_ceiling_n"] = o.force_ceiling_n
    if wheel_speed_sources is not None:
        for wheel, source in zip(wheels, wheel_speed_sources, strict=True):
            wheel["wheel_speed_source"] = source
    record: dict[str, Any] = {
        "t_s": t_s,
        "loop": loop,
        "aircraft": aircraft,
        "wheels": wheels,
    }
    if truth is not None:
        record["truth"] = truth
    return record
