"""The lockstep simulator: the plant, its sensors and the service's pure pipeline in one loop.

Each control tick: sample the sensors, run ``BrakePipeline.step``, hold the commands for
``plant_rate / controller_rate`` plant steps. No threads, no clock but the wall time it reports.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping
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
from service.config import DEFAULT_CONFIG
from service.core import controllers
from service.core.controllers.base import NominalModel, SlipReference
from service.core.loop_record import loop_record
from service.core.metrics import STOP_SPEED_MPS, controller_steps, landing_metrics, lock_slip
from service.core.pipeline import BrakePipeline, PipelineConfig, WheelOutput, WheelSensors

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
             service_config: Path = DEFAULT_CONFIG,
             loop_sink: LoopSink | None = None,
             progress: Callable[[float, float], None] | None = None) -> SimResult:
    """Run one landing to the stop (or ``scenario.max_time_s``).

    ``progress(t_s, speed_mps)`` is called about once per simulated second.
    """
    params = scenario.plant
    ref = slip_reference or scenario.slip_reference
    model = nominal_model(scenario.nominal_plant)      # [model_error]: the plant differs
    config = PipelineConfig.load(service_config)
    controllers.create(controller, model, ref, gains)  # fail on bad gains before any work
    pipeline = BrakePipeline(model, config, lambda: controllers.create(controller, model, ref,
                                                                       gains),
                             params.aircraft.braked_wheels)
    plant = Plant(params)
    sensors = Sensors(params.sensors, plant, seed)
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
    mode_rec: list[str] = []
    states: dict[str, list[object]] = {}
    currents = [0.0] * nw
    onset_index: int | None = None
    onset_state = (0.0, 0.0, 0.0)
    wall0 = time.perf_counter()
    next_progress = 1.0
    tick = 0
    while True:
        frame = sensors.sample(plant)
        gs = frame.ground_speed
        allowed = plant.t_s >= params.initial.brake_onset_s - 1e-12
        if allowed and onset_index is None:
            onset_index = tick
            onset_state = (plant.t_s, plant.position_m, plant.speed_mps)
        outputs = pipeline.step(
            [WheelSensors(frame.wheel_speed_radps[w], frame.motor_current_a[w],
                          frame.clamp_force_n[w], frame.motor_speed_radps[w])
             for w in range(nw)],
            frame.accel_mps2, dt_ctrl, allowed,
            None if gs is None else gs.speed_mps,
            0.0 if gs is None else plant.t_s - gs.measured_at_s)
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
        for o in outputs:
            slip_measured_rec.append(o.slip)
            slip_reference_rec.append(o.command.slip_reference)
            current_cmd_rec.append(o.command.current_a)
            load_rec.append(plant.load_per_wheel_n)
            mode_rec.append(o.mode)
        wheel_states = [c.state() for c in pipeline.controllers]
        for key in wheel_states[0]:
            column = states.setdefault(key, [])
            for s in wheel_states:
                row: Mapping[str, object] = s  # the float objects as they are, not re-boxed
                column.append(row[key])
        if loop_sink is not None:
            loop_sink(_loop_record(tick, plant, frame, v_ref, outputs, wheel_states))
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
        "position_m": np.asarray(position_rec), "v_ref_mps": np.asarray(v_ref_rec)}
    for key, flat in (("slip", slip_rec), ("slip_measured", slip_measured_rec),
                      ("slip_reference", slip_reference_rec),
                      ("current_cmd_a", current_cmd_rec),
                      ("motor_current_a", motor_current_rec),
                      ("clamp_force_n", clamp_force_rec), ("mu", mu_rec), ("load_n", load_rec),
                      ("mode", mode_rec)):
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
    if scenario.model_error:
        metrics["model_error"] = dict(scenario.model_error)
    return SimResult(metrics, trace, plant)


def _loop_record(tick: int, plant: Plant, frame: SensorFrame, v_ref: float | None,
                 outputs: list[WheelOutput], wheel_states: list[dict[str, float]]
                 ) -> dict[str, Any]:
    """One ``/uavbrake/loop`` record (``service.core.loop_record``), with the plant's truth. The
    sensors are sampled without delay, so every age is 0; the aircraft's mode is wheel 0's."""
    return loop_record(
        t_s=plant.t_s, index=tick, start_ns=round(plant.t_s * 1e9), compute_us=0.0,
        lateness_us=0.0, overruns=0, reference_speed_mps=v_ref, speed_age_s=0.0,
        accel_mps2=frame.accel_mps2, accel_age_s=0.0, mode=outputs[0].mode,
        sensors=[WheelSensors(*vals) for vals in zip(
            frame.wheel_speed_radps, frame.motor_current_a, frame.clamp_force_n,
            frame.motor_speed_radps, strict=True)],
        wheel_speed_age_s=0.0, ema_age_s=[0.0] * len(outputs), outputs=outputs,
        controller_states=wheel_states,
        truth={"position_m": plant.position_m, "speed_mps": plant.speed_mps,
               "wheels": [{"slip": plant.slip[w], "mu": plant.mu[w],
                           "load_n": plant.load_per_wheel_n,
                           "clamp_force_n": plant.clamp_force_n[w]}
                          for w in range(plant.n_wheels)]})
