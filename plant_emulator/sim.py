"""The lockstep simulator: the plant, its sensors and the service's pure pipeline in one loop.

Each control tick: sample the sensors, run ``BrakePipeline.step``, hold the commands for
``plant_rate / controller_rate`` plant steps. No threads, no clock but the wall time it reports.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.oracle import ideal_stop
from plant_emulator.params import PlantParams
from plant_emulator.plant import Plant
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import SensorFrame, Sensors
from plant_emulator.surfaces import runway_optimal_slip
from service.config import (
    DEFAULT_CONFIG,
    SensorsConfig,
    ServiceConfig,
    load_service_config,
    staleness_limits,
)
from service.core import controllers
from service.core.brake_modes import BrakeMode, BrakeModeKind, mode_at, timeline_text
from service.core.controllers.base import NominalModel, SlipReference
from service.core.freshness import (
    StalenessLimits,
    WheelSpeedChoice,
    accel_or_zero,
    arming_refused_for_age,
    arming_refused_for_rate,
    choose_wheel_speed,
    fresh,
)
from service.core.loop_record import loop_record
from service.core.metrics import STOP_SPEED_MPS, controller_steps, landing_metrics, lock_slip
from service.core.pipeline import BrakePipeline, WheelOutput, WheelSensors

LoopSink = Callable[[dict[str, Any]], None]
"""Receives one loop record per tick (the MCAP schema's ``/uavbrake/loop`` message)."""


def nominal_model(params: PlantParams) -> NominalModel:
    """What the controller is allowed to know of this plant: everything but the runway. The
    simulator passes ``Scenario.nominal_plant``, which differs from the plant it integrates by
    the scenario's ``[model_error]`` factors."""
    a, w, e = params.aircraft, params.wheel, params.ema
    return NominalModel(
        mass_kg=a.mass_kg, braked_wheels=a.braked_wheels, wheel_radius_m=w.radius_m,
        wheel_inertia_kgm2=w.inertia_kgm2, axle_friction_nmps=w.axle_friction_nmps,
        torque_per_force_m=e.torque_per_force_m, torque_constant_nmpa=e.torque_constant_nmpa,
        rotor_inertia_kgm2=e.rotor_inertia_kgm2, viscous_damping_nmps=e.viscous_damping_nmps,
        screw_lead_m=e.screw_lead_m, gear_ratio=e.gear_ratio,
        gear_efficiency=e.gear_efficiency, disc_stiffness_npm=e.disc_stiffness_npm,
        current_limit_a=e.current_limit_a)


def plant_summary(params: PlantParams) -> dict[str, Any]:
    """The resolved physical parameters, for ``--json`` and the log header."""
    return {
        "mass_kg": params.aircraft.mass_kg,
        "braked_wheels": params.aircraft.braked_wheels,
        "v0_mps": params.initial.speed_mps,
        "load_per_braked_wheel_n": params.static_load_per_braked_wheel_n(),
        "load_model": "(m*g - lift(v, t)) * braked_load_fraction / braked_wheels",
        "aircraft": dataclasses.asdict(params.aircraft),
        "wheel": dataclasses.asdict(params.wheel),
        "ema": {**dataclasses.asdict(params.ema),
                "stall_clamp_force_n": params.ema.stall_clamp_force_n},
        "sensors": dataclasses.asdict(params.sensors),
        "initial": dataclasses.asdict(params.initial),
        "disturbance": dataclasses.asdict(params.disturbance),
        "runway": [[{"start_m": p.start_m, "surface": p.surface, "model": p.model,
                     "coefficients": list(p.coefficients)} for p in patches]
                   for patches in params.runway.patches_by_wheel],
        "plant_rate_hz": params.plant_rate_hz,
        "headwind_mps": params.headwind_mps,
    }


@dataclass
class SimResult:
    metrics: dict[str, Any]
    """The ``uavbrake sim --json`` object."""
    trace: dict[str, np.ndarray]
    """Per-tick arrays: scalars [n]; per wheel [n, wheels]; controller state ``state.KEY``."""
    plant: Plant
    """The plant at the end of the run (energies, final state)."""


def simulate(scenario: Scenario, controller: str = "adaptive-optimal",
             slip_reference: SlipReference | None = None, seed: int = 0,
             gains: Mapping[str, Any] | None = None,
             service_config: Path | ServiceConfig = DEFAULT_CONFIG,
             loop_sink: LoopSink | None = None,
             progress: Callable[[float, float], None] | None = None,
             record_state: bool = True, true_tyre_law: bool = False,
             brake_modes: Sequence[tuple[float, BrakeMode]] | None = None) -> SimResult:
    """Run one landing to the stop (or ``scenario.max_time_s``).

    ``record_state`` False: the trace has no ``state.KEY`` columns (no metric reads them; a
    campaign keeps only the metrics, and recording them is about a fifth of the loop's time).

    ``progress(t_s, speed_mps)`` is called about once per simulated second.
    ``service_config``: the service configuration whose ``[pipeline]``, staleness limits,
    requested rates and arming floor the landing runs with (a file, or one already loaded).
    ``true_tyre_law``: the wheel-speed observer (``[pipeline] wheel_speed_observer``) predicts
    with the plant's friction law and load instead of its bank of shapes: the shapes' share
    of what the observer leaves.
    ``brake_modes``: the brake mode's timeline, as (seconds after the brake onset, mode) in
    time order (None: the scenario's ``brake_mode`` from the onset). A timeline that starts in
    ``rto`` starts it armed: the plant starts at the reject's speed, and the brake onset is the
    reject.
    """
    params = scenario.plant
    ref = slip_reference or scenario.slip_reference
    model = nominal_model(scenario.nominal_plant)      # [model_error]: the plant differs
    service = service_config if isinstance(service_config, ServiceConfig) \
        else load_service_config(service_config)
    config = service.pipeline
    # The EMA status's bound is in loops: the scenario's.
    limits = dataclasses.replace(staleness_limits(service), ema_status_s=(
        service.can.max_status_age_loops / scenario.controller_rate_hz))
    # The gains read and checked once (a bad one fails here, before any work), then one
    # controller per wheel from them: what controllers.create does, without reading the gains
    # file again for every wheel.
    make = controllers.controller_class(controller)
    loaded = controllers.load_gains(controller, gains)
    plant = Plant(params)
    pipeline = BrakePipeline(model, config, lambda: make(model, ref, loaded),
                             params.aircraft.braked_wheels,
                             [_true_tyre_force(plant, w) for w in range(plant.n_wheels)]
                             if true_tyre_law else None, service.modes)
    timeline = list(brake_modes) if brake_modes is not None \
        else [(0.0, scenario.brake_mode)]
    if not timeline or any(b[0] < a[0] for a, b in itertools.pairwise(timeline)):
        raise ValueError("brake_modes: a non-empty timeline in time order")
    brake_mode = timeline[0][1]
    if brake_mode.kind == BrakeModeKind.RTO:
        pipeline.governor.arm_rto()  # armed before the take-off roll the plant cannot fly
    mode_rec: list[str] = []
    ceiling_rec: list[float] = []
    antiskid_rec: list[bool] = []
    decel_rec: list[float] = []
    target_rec: list[float] = []
    sensors = Sensors(params.sensors, plant, seed, requested_rates_hz(service.sensors),
                      scenario.controller_rate_hz)
    can_wheel = sensors.can_wheel_speed
    wheel_rate = sensors.rate_hz("wheel_speed")
    mavlink_rate_hz = scenario.controller_rate_hz if wheel_rate is None else wheel_rate
    # The median age on arrival of the MAVLink wheel speed, as the daemon measures it: the
    # latency, half the jitter, and half a period (the speed stands for midway between two
    # samples).
    arrival_age_s = (params.sensors.wheel_speed_latency_s
                     + 0.5 * params.sensors.wheel_speed_jitter_s + 0.5 / mavlink_rate_hz)
    # The record names each wheel's source unless the sensors are the model every stream on
    # time at the control rate (the golden log's, written before there were sources).
    name_sources = can_wheel or not (sensors.wheel.immediate and sensors.accel.immediate
                                     and sensors.ema.immediate)
    coast_from_s = -math.inf
    """Measurement time of the last ground-speed sample [s]: the reference coasts from it."""
    refused = False
    n_sub = round(params.plant_rate_hz / scenario.controller_rate_hz)
    dt_plant = 1.0 / params.plant_rate_hz
    dt_ctrl = n_sub * dt_plant
    nw = plant.n_wheels

    # Per tick: the scalars, and nw values a tick of each per-wheel column in one flat list,
    # shaped [n, nw] at the end. A list per tick and column would be ~40 objects a tick for
    # the garbage collector to scan again and again (docs/profile.md); floats are not tracked.
    t_rec: list[float] = []
    speed_rec: list[float] = []
    position_rec: list[float] = []
    v_ref_rec: list[float] = []
    slip_rec: list[float] = []
    slip_measured_rec: list[float] = []
    slip_reference_rec: list[float] = []
    current_cmd_rec: list[float] = []
    motor_current_rec: list[float] = []
    clamp_force_rec: list[float] = []
    mu_rec: list[float] = []
    load_rec: list[float] = []
    wheel_mode_rec: list[str] = []
    states: dict[str, list[object]] = {}
    currents = [0.0] * nw
    onset_index: int | None = None
    onset_state = (0.0, 0.0, 0.0)
    wall0 = time.perf_counter()
    next_progress = 1.0
    tick = 0
    # The instant each wheel speed stands for, for the observer: a MAVLink one is the mean
    # between its last two WHEEL_DISTANCE samples, the EMA board's the mean over its last
    # control period before the status was measured.
    sample_times_s: deque[float] = deque(maxlen=2)
    ema_latency_s = params.sensors.ema_status_latency_s
    while True:
        frame = sensors.sample(plant)
        gs = frame.ground_speed
        allowed = plant.t_s >= params.initial.brake_onset_s - 1e-12
        if allowed and onset_index is None:
            onset_index = tick
            onset_state = (plant.t_s, plant.position_m, plant.speed_mps)
        # The daemon's staleness checks (service.core.freshness), on the ages the sensor
        # model gives: what arrived when.
        choices = wheel_choices(frame, can_wheel, limits)
        ema_ok = fresh(frame.ema_age_s, limits.ema_status_s)
        gs_speed: float | None = None
        gs_age_s = 0.0
        position_fix: tuple[float, float] | None = None
        if gs is not None:
            coast_from_s = gs.measured_at_s
            if fresh(plant.t_s - gs.measured_at_s, limits.ground_speed_s):
                gs_speed, gs_age_s = gs.speed_mps, plant.t_s - gs.measured_at_s
                position_fix = (gs.position_m, gs_age_s)
        coasting = not fresh(plant.t_s - coast_from_s, limits.ground_speed_coast_s)
        usable = [c.source is not None and ema_ok and not coasting for c in choices]
        if arming_refused_for_rate(choices, mavlink_rate_hz, limits) or \
                arming_refused_for_age(choices, arrival_age_s, limits):
            refused, allowed = True, False   # the service refuses to arm: STANDBY, released
        accel = accel_or_zero(frame.accel_mps2, frame.accel_age_s, limits)
        for sample in frame.wheel_samples:
            sample_times_s.append(sample.measured_at_s)
        mavlink_age_s = plant.t_s - 0.5 * (sample_times_s[0] + sample_times_s[-1]) \
            if sample_times_s else math.inf
        ema_sample_age_s = frame.ema_age_s + ema_latency_s + 0.5 * dt_ctrl
        if onset_index is not None:
            brake_mode = mode_at(timeline, plant.t_s - onset_state[0])
        outputs = pipeline.step(
            [WheelSensors(c.speed_radps if c.source is not None else 0.0,
                          _finite(frame.motor_current_a[w]), _finite(frame.clamp_force_n[w]),
                          _finite(frame.motor_speed_radps[w]),
                          ema_sample_age_s if c.source == "can" else mavlink_age_s,
                          frame.ema_new if c.source == "can" else bool(frame.wheel_samples))
             for w, c in enumerate(choices)],
            accel, dt_ctrl, allowed, gs_speed, gs_age_s, usable, brake_mode=brake_mode,
            position_fix=position_fix)
        # A negative command is the EMA's RELEASE mode, as the daemon sends it on CAN.
        currents = [plant.release_current_a(w) if o.command.current_a < 0.0
                    else o.command.current_a for w, o in enumerate(outputs)]
        v_ref = pipeline.reference.speed_mps
        t_rec.append(plant.t_s)
        speed_rec.append(plant.speed_mps)
        position_rec.append(plant.position_m)
        v_ref_rec.append(math.nan if v_ref is None else v_ref)
        slip_rec.extend(plant.slip)
        motor_current_rec.extend(plant.motor_current_a)
        clamp_force_rec.extend(plant.clamp_force_n)
        mu_rec.extend(plant.mu)
        governor = pipeline.governor
        mode_rec.append(str(governor.mode) if allowed else str(brake_mode))
        decel_rec.append(governor.decel_mps2)
        # The RMS error is decel's: stop-at's target moves with the distance left.
        target_rec.append(governor.target_mps2 if brake_mode.kind == BrakeModeKind.DECEL
                          else math.nan)
        for o in outputs:
            slip_measured_rec.append(o.slip)
            slip_reference_rec.append(o.command.slip_reference)
            current_cmd_rec.append(o.command.current_a)
            load_rec.append(plant.load_per_wheel_n)
            wheel_mode_rec.append(o.mode)
            ceiling_rec.append(o.force_ceiling_n)
            antiskid_rec.append(o.antiskid)
        if record_state or loop_sink is not None:
            wheel_states = [c.state() for c in pipeline.controllers]
            if record_state:
                for key in wheel_states[0]:
                    column = states.setdefault(key, [])
                    for s in wheel_states:
                        row: Mapping[str, object] = s  # the float objects as they are
                        column.append(row[key])
            if loop_sink is not None:
                loop_sink(_loop_record(tick, plant, frame, accel, v_ref, outputs,
                                       wheel_states, choices, name_sources,
                                       pipeline.governor.record(brake_mode)))
        if (onset_index is not None and plant.speed_mps <= STOP_SPEED_MPS) or \
                plant.t_s >= scenario.max_time_s:
            break
        for _ in range(n_sub):
            plant.step(currents, dt_plant)
        tick += 1
        if progress is not None and plant.t_s >= next_progress:
            progress(plant.t_s, plant.speed_mps)
            next_progress += 1.0
    wall = time.perf_counter() - wall0

    trace: dict[str, np.ndarray] = {
        "t_s": np.asarray(t_rec), "speed_mps": np.asarray(speed_rec),
        "position_m": np.asarray(position_rec), "v_ref_mps": np.asarray(v_ref_rec),
        "brake_mode": np.asarray(mode_rec), "decel_mps2": np.asarray(decel_rec),
        "decel_target_mps2": np.asarray(target_rec)}
    for key, flat in (("slip", slip_rec), ("slip_measured", slip_measured_rec),
                      ("slip_reference", slip_reference_rec),
                      ("current_cmd_a", current_cmd_rec),
                      ("motor_current_a", motor_current_rec),
                      ("clamp_force_n", clamp_force_rec), ("mu", mu_rec), ("load_n", load_rec),
                      ("mode", wheel_mode_rec), ("force_ceiling_n", ceiling_rec),
                      ("antiskid", antiskid_rec)):
        trace[key] = np.asarray(flat).reshape(-1, nw)
    for key, values in states.items():
        trace[f"state.{key}"] = np.asarray(values, dtype=float).reshape(-1, nw)
    onset = onset_index if onset_index is not None else len(trace["t_s"]) - 1
    ideal = ideal_stop(params, *onset_state)
    metrics: dict[str, Any] = {"scenario": scenario.name, "controller": controller,
                               "slip_reference": str(ref), "seed": seed}
    metrics.update(landing_metrics(
        trace["t_s"], trace["speed_mps"], trace["position_m"], trace["slip"],
        trace["slip_reference"], trace["motor_current_a"], trace["mode"], onset,
        config.cutoff_speed_mps, ideal.distance_m, lock_slip(runway_optimal_slip(params))))
    metrics.update({
        "controller_steps": controller_steps(trace["mode"]),
        "wall_time_s": wall,
        "realtime_factor": plant.t_s / wall if wall > 0 else float("inf"),
        "plant": plant_summary(params),
    })
    metrics.update(mode_metrics(trace, timeline, onset))
    metrics["stop_position_m"] = params.initial.touchdown_position_m + float(
        trace["position_m"][-1])
    if scenario.model_error:
        metrics["model_error"] = dict(scenario.model_error)
    metrics["sensor_path"] = sensor_path(sensors, scenario.controller_rate_hz, refused)
    return SimResult(metrics, trace, plant)


DECEL_SETTLE_S = 1.0
"""The deceleration metrics start this long after the brake onset [s] (the mode's ramp and the
governor's settling before)."""


def mode_metrics(trace: Mapping[str, np.ndarray], timeline: Sequence[tuple[float, BrakeMode]],
                 onset: int) -> dict[str, Any]:
    """``brake_mode``, and from the plant's truth, from ``DECEL_SETTLE_S`` after the onset to
    the stop: ``mean_deceleration_mps2`` (the speed lost over the time), and
    ``deceleration_rms_error_mps2`` against the ``decel`` target over the ticks that had one
    (None without one)."""
    t, v = trace["t_s"], trace["speed_mps"]
    after = np.nonzero(t >= t[onset] + DECEL_SETTLE_S)[0]
    out: dict[str, Any] = {"brake_mode": timeline_text(timeline),
                           "mean_deceleration_mps2": None, "deceleration_rms_error_mps2": None}
    if len(after) < 2:
        return out
    i0 = int(after[0])
    out["mean_deceleration_mps2"] = float((v[i0] - v[-1]) / (t[-1] - t[i0]))
    decel = -np.gradient(v[i0:], t[i0:])
    target = trace["decel_target_mps2"][i0:]
    has = np.isfinite(target)
    if np.any(has):
        out["deceleration_rms_error_mps2"] = float(np.sqrt(np.mean(
            (decel[has] - target[has]) ** 2)))
    return out


def requested_rates_hz(sensors: SensorsConfig) -> dict[str, float]:
    """The rates the service asks the autopilot for, by sensor stream (``Sensors``'
    ``STREAMS``) [Hz]; a rate of 0 asks for none and is left out."""
    rates = {"wheel_speed": sensors.wheel_speed_rate_hz,
             "ground_speed": sensors.ground_speed_rate_hz, "accel": sensors.accel_rate_hz}
    return {k: v for k, v in rates.items() if v > 0.0}


def sensor_path(sensors: Sensors, control_rate_hz: float, refused: bool) -> dict[str, Any]:
    """What the run's sensors delivered: the wheel-speed source, each stream's rate [Hz] (the
    lower of the scenario's and the service's request), latency and jitter [s], and whether
    the service refused to arm on too slow a wheel speed."""
    p = sensors.params
    can = sensors.can_wheel_speed

    def rate(stream: str) -> float:
        r = sensors.rate_hz(stream)
        return control_rate_hz if r is None else r

    return {
        "wheel_speed_source": p.wheel_speed_source,
        "wheel_speed_rate_hz": control_rate_hz if can else rate("wheel_speed"),
        "wheel_speed_latency_s": p.ema_status_latency_s if can else p.wheel_speed_latency_s,
        "wheel_speed_jitter_s": p.ema_status_jitter_s if can else p.wheel_speed_jitter_s,
        "ground_speed_rate_hz": rate("ground_speed"),
        "ground_speed_latency_s": p.ground_speed_latency_s,
        "accel_rate_hz": rate("accel"), "accel_latency_s": p.accel_latency_s,
        "ema_status_latency_s": p.ema_status_latency_s,
        "arming_refused": refused,
    }


def wheel_choices(frame: SensorFrame, can_wheel: bool, limits: StalenessLimits
                  ) -> list[WheelSpeedChoice]:
    """Each wheel's wheel speed as the daemon would choose it from what has arrived."""
    inf, nan = math.inf, math.nan
    if can_wheel:
        return [choose_wheel_speed(limits, omega, frame.ema_age_s, nan, inf)
                for omega in frame.wheel_speed_radps]
    return [choose_wheel_speed(limits, nan, inf, omega, frame.wheel_speed_age_s)
            for omega in frame.wheel_speed_radps]


def _true_tyre_force(plant: Plant, wheel: int) -> Callable[[float, float], float]:
    """The tyre force [N] of slip [-] and ground speed [m/s] on ``wheel``'s surface now, with
    its load now."""
    def force_n(slip: float, speed_mps: float) -> float:
        law = plant.friction_law(wheel)
        return law.mu_and_slope(slip, speed_mps)[0] * plant.load_per_wheel_n
    return force_n


def _finite(value: float) -> float:
    """A reading for the pipeline: 0 before the first one arrived (the wheel is then
    unusable), as the daemon does."""
    return value if math.isfinite(value) else 0.0


def _loop_record(tick: int, plant: Plant, frame: SensorFrame, accel_mps2: float,
                 v_ref: float | None,
                 outputs: list[WheelOutput], wheel_states: list[dict[str, float]],
                 choices: list[WheelSpeedChoice], name_sources: bool,
                 brake: dict[str, Any] | None) -> dict[str, Any]:
    """One ``/uavbrake/loop`` record (``service.core.loop_record``), with the plant's truth.
    The ages of wheel speed, acceleration and EMA status are those of the sensor model (0 for
    a stream on time at the control rate); ``speed_age_s`` is 0 (the ground speed's age at
    use is in the reference's history); the aircraft's mode is wheel 0's. ``name_sources``:
    each wheel says which wheel-speed source it used; ``brake``: the brake mode's
    (``ModeGovernor.record``)."""
    return loop_record(
        t_s=plant.t_s, index=tick, start_ns=round(plant.t_s * 1e9), compute_us=0.0,
        lateness_us=0.0, overruns=0, reference_speed_mps=v_ref, speed_age_s=0.0,
        accel_mps2=accel_mps2, accel_age_s=frame.accel_age_s, mode=outputs[0].mode,
        sensors=[WheelSensors(*vals) for vals in zip(
            frame.wheel_speed_radps, frame.motor_current_a, frame.clamp_force_n,
            frame.motor_speed_radps, strict=True)],
        wheel_speed_age_s=frame.wheel_speed_age_s, ema_age_s=[frame.ema_age_s] * len(outputs),
        outputs=outputs, controller_states=wheel_states,
        wheel_speed_sources=[c.source for c in choices] if name_sources else None,
        brake=brake,
        truth={"position_m": plant.position_m, "speed_mps": plant.speed_mps,
               "wheels": [{"slip": plant.slip[w], "mu": plant.mu[w],
                           "load_n": plant.load_per_wheel_n,
                           "clamp_force_n": plant.clamp_force_n[w]}
                          for w in range(plant.n_wheels)]})
