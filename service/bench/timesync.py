"""Benchmark of TIMESYNC against the emulator: an emulator-in-the-loop landing on
``configs/sensor_paths/dry-mavlink-50hz-link.toml`` (an autopilot clock 1234.567 s ahead and
80 ppm fast, behind a 5 ms link with 1 ms of jitter a leg; WHEEL_DISTANCE 20 ms old on
arrival), once in lockstep and then in real time (threads, one process), each time with the
recovered offset against the emulator's clock (the truth) and each wheel-speed sample's
measured age on arrival against the configured 20 ms plus half the 50 Hz period (the speed is
the mean between two WHEEL_DISTANCE: it stands for the instant midway between them;
docs/integration.md "Sample ages")."""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path
from typing import Any

from plant_emulator.node import EmulatorNode
from plant_emulator.scenario import load_scenario
from protocols.mcap_log import TOPIC_CLOCK, TOPIC_LOOP, read_log
from service.config import load_service_config
from service.core.resources import config_file
from service.daemon.service import Service
from service.harness.in_process import run_landing

SCENARIO = "dry-mavlink-50hz-link.toml"
SETTINGS = ('sensors.wheel_speed_sources=["mavlink"]', "sensors.min_wheel_speed_rate_hz=0",
            "sensors.max_wheel_speed_arrival_age_s=0",
            "sensors.wheel_speed_rate_hz=50")
"""The service brakes on the 50 Hz MAVLink wheel speed (its arming floors off) and asks for
that rate."""
SETTLED_S = 1.0
"""Arrival ages count from this long after the start [s]: the first answers are in by then."""


def measure(log_dir: Path, virtual_time: bool) -> dict[str, Any]:
    """One landing: ``offset_error_s`` (estimate minus truth at the end), its ``bound_s``, the
    ``rtt_s`` it comes from, the drift and its bound [ppm], ``answers``, and the arrival ages'
    error against the configured latency (``age_error_s``: median, min, max, over the loops
    that read a WHEEL_DISTANCE within half a period of its arrival, after ``SETTLED_S``); the
    landing's efficiency and lock. In real time an age also holds the emulator's own lateness
    on this machine: the age is then true, and longer than configured."""
    scenario = load_scenario(str(config_file("sensor_paths") / SCENARIO))
    cfg = load_service_config(settings=list(SETTINGS))
    nodes: list[EmulatorNode] = []

    def keep(node: EmulatorNode, _service: Service) -> None:
        if not nodes:
            nodes.append(node)

    run = run_landing(scenario, cfg, log_dir, virtual_time=virtual_time, on_tick=keep)
    service, node = run.service, nodes[0]
    now_s = service.clock_s()
    est = service.inputs.clock
    if est is None:
        raise RuntimeError("no TIMESYNC answer in the whole landing")
    msgs, _ = read_log(run.log_paths[-1])
    period_s = 1.0 / cfg.loop.rate_hz
    # The wheel speed stands for the instant midway between its two WHEEL_DISTANCE: on
    # arrival it is the latency plus half the stream's period old.
    latency_s = (scenario.plant.sensors.wheel_speed_latency_s
                 + 0.5 / cfg.sensors.wheel_speed_rate_hz)
    errors = [
        m.data["aircraft"]["sample_ages_s"]["wheel_distance"]
        - m.data["wheels"][0]["wheel_speed_age_s"] - latency_s for m in msgs[TOPIC_LOOP]
        if m.data["t_s"] > SETTLED_S and m.data["aircraft"].get("clock_synced")
        and m.data["wheels"][0]["wheel_speed_age_s"] is not None
        and m.data["wheels"][0]["wheel_speed_age_s"] < 0.5 * period_s]
    e = run.emulator
    return {
        "offset_error_s": est.offset_at(now_s) - (node.autopilot_clock_s(now_s) - now_s),
        "bound_s": est.bound_at(now_s), "rtt_s": est.rtt_s, "drift_ppm": est.drift * 1e6,
        "drift_bound_ppm": est.drift_bound * 1e6, "answers": service.timesync.answers,
        "clock_records": len(msgs[TOPIC_CLOCK]),
        "age_error_s": {"median": statistics.median(errors), "min": min(errors),
                        "max": max(errors), "samples": len(errors)},
        "braking_efficiency": e.braking_efficiency, "wheel_lock_time_s": e.wheel_lock_time_s}


def run(quick: bool) -> dict[str, Any]:
    """``lockstep``: one landing; ``real_time``: 1 (quick) or 5 landings, each as
    ``measure``, and the worst absolute offset error among them."""
    with tempfile.TemporaryDirectory() as tmp:
        lockstep = measure(Path(tmp) / "lockstep", virtual_time=True)
        real_time = [measure(Path(tmp) / f"real-time-{k}", virtual_time=False)
                     for k in range(1 if quick else 5)]
    return {"scenario": SCENARIO, "lockstep": lockstep, "real_time": real_time,
            "real_time_worst_offset_error_s": max(abs(r["offset_error_s"])
                                                  for r in real_time)}
