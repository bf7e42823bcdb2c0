"""Wiring for ``uavbrake emulator`` and ``uavbrake demo``: open the links, start the threads, and
write what a flight-test engineer reads afterwards (``uavbrake service``: ``service_main.py``)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from plant_emulator.faults import FaultInjector
from plant_emulator.node import EmulatorNode, EmulatorResult, EmulatorSettings
from plant_emulator.scenario import Scenario, load_scenario, with_controller_rate
from protocols.errors import ConfigError
from service.config import DEFAULT_CONFIG, ServiceConfig, load_service_config, override
from service.core.brake_modes import Timeline
from service.harness.in_process import (
    LOOP_FIFO_PRIORITY,
    emulator_endpoint,
    emulator_signing_key,
    free_udp_port,
    run_landing,
)
from service.runtime.transports import MavlinkLink, open_can_bus


def emulator_node(scenario: Scenario, mavlink: str, can_interface: str, can_channel: str,
                  settings: EmulatorSettings, seed: int, signing_key: bytes | None = None,
                  faults: FaultInjector | None = None
                  ) -> tuple[EmulatorNode, Callable[[], None]]:
    link = MavlinkLink(mavlink, emulator_endpoint(signing_key))
    bus = open_can_bus(can_interface, can_channel)
    node = EmulatorNode(scenario, link, bus, settings, seed=seed, faults=faults)

    def close() -> None:
        bus.shutdown()
        link.close()

    return node, close


@dataclasses.dataclass
class DemoResult:
    out_dir: Path
    emulator: EmulatorResult
    lockstep: dict[str, Any]
    service: dict[str, Any]
    log_paths: list[Path]
    gcs_connection: str
    mode: str
    """``DEMO_MODES``: how the emulator and the service ran."""


DEMO_MODES = ("processes", "threads")
"""How ``uavbrake demo`` runs the two nodes: ``processes`` (the default), the service as a
``uavbrake service`` process and the emulator in the demo's own, CAN between them on the
``unix_dgram`` interface, as on the aircraft, where they are different machines; ``threads``,
both in this process on a python-can ``virtual`` bus (``harness.run_landing``)."""


def run_demo(scenario_name: str, controller: str | None, seed: int, out_root: Path,
             config_path: Path | None, progress: Callable[[str], None],
             settings: list[str] | tuple[str, ...] = (), mode: str = "processes",
             brake_modes: Timeline | None = None) -> DemoResult:
    """An emulator-in-the-loop landing (``mode``: ``DEMO_MODES``) with a ground-station port,
    compared with the lockstep simulator; writes result.json, report.md and the analysis of the
    service's log. ``settings``: ``SECTION.KEY=VALUE`` over the service config (``uavbrake
    service --set``); the emulator and the lockstep comparison run at the service's
    ``loop.rate_hz``. MAVLink runs on UDP loopback in both modes. ``brake_modes``: what the
    emulator's BRAKE_COMMAND asks for (None: the scenario's ``brake_mode``), and the lockstep
    twin's."""
    from plant_emulator.sim import simulate
    from service.analysis.analyze import analyze

    if mode not in DEMO_MODES:
        raise ConfigError(f"demo mode {mode!r}: expected one of {', '.join(DEMO_MODES)}")
    scenario = load_scenario(scenario_name)
    cfg = load_service_config(config_path, settings)
    if controller:
        cfg = override(cfg, controller={"name": controller})
    scenario = with_controller_rate(scenario, cfg.loop.rate_hz)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    out_dir = out_root / f"demo-{scenario.name}-{stamp}"
    gcs_port = free_udp_port()
    gcs = f"udpin:127.0.0.1:{gcs_port}"
    if scenario.plant.aircraft.braked_wheels != cfg.model.braked_wheels:
        raise ConfigError(f"scenario {scenario.name} has {scenario.plant.aircraft.braked_wheels}"
                          f" braked wheels, the service config {cfg.model.braked_wheels}")
    progress(f"ground station: connect to the service with `mavproxy.py --master=udpout:"
             f"127.0.0.1:{gcs_port} --target-system {cfg.mavlink.system_id} --target-component "
             f"{cfg.mavlink.component_id}` (pymavlink: mavutil.mavlink_connection("
             f"'udpout:127.0.0.1:{gcs_port}'))")
    if cfg.mavlink.signing_key_file:
        progress(f"signing: the service and the emulator sign with {cfg.mavlink.signing_key_file};"
                 f" a ground station needs the same key (MAVProxy: `module load signing`, then "
                 f"`signing key PASSPHRASE`; pymavlink: setup_signing(key)), or it gets "
                 f"nothing (docs/service.md#signing)")

    def speed(t_s: float, speed_mps: float) -> None:
        progress(f"  t = {t_s:5.1f} s  v = {speed_mps:5.1f} m/s")

    if mode == "threads":
        run = run_landing(scenario, cfg, out_dir, seed=seed, gcs_connection=gcs,
                          status=progress, progress=speed, brake_modes=brake_modes)
        c = run.counters
        emulator, log_paths = run.emulator, run.log_paths
        service_stats: dict[str, Any] = {
            "loops": c.loops, "deadline_misses": c.deadline_misses, "overruns": c.overruns,
            "max_lateness_us": c.max_lateness_us, "mode_transitions": c.transitions,
            "can": run.can_counts, "mavlink": [dataclasses.asdict(m) for m in run.mavlink]}
    else:
        axis = scenario.runway_axis
        runway = [f"modes.threshold_lat_deg={axis.threshold_lat_deg!r}",
                  f"modes.threshold_lon_deg={axis.threshold_lon_deg!r}",
                  f"modes.runway_heading_deg={axis.runway_heading_deg!r}"] \
            if axis.runway else []
        emulator, service_stats, log_paths = _land_across_processes(
            scenario, cfg, config_path, [*settings, *runway,
                                         *([f"controller.name={controller}"]
                                           if controller else [])],
            out_dir, seed, gcs, progress, speed, brake_modes)
    lockstep = simulate(scenario, cfg.controller.name, cfg.slip_reference(), seed,
                        service_config=cfg, brake_modes=brake_modes).metrics
    demo = DemoResult(out_dir, emulator, lockstep, service_stats, log_paths, gcs, mode)
    write_demo_report(demo, scenario, cfg)
    # The post-flight analysis of the service's own log: metrics, health, plots, report.html.
    analyze(log_paths, out_dir / "analysis")
    return demo


def _land_across_processes(scenario: Scenario, cfg: ServiceConfig, config_path: Path | None,
                           settings: list[str], out_dir: Path, seed: int, gcs: str,
                           progress: Callable[[str], None],
                           speed: Callable[[float, float], None],
                           brake_modes: Timeline | None
                           ) -> tuple[EmulatorResult, dict[str, Any], list[Path]]:
    """The demo's ``processes`` mode: ``uavbrake service`` as a child process (READY=1 on a
    notification socket, stopped with SIGTERM after the landing), the emulator on this
    process's own loop thread; returns the emulator's result, the service's figures (from its
    log and exit status) and its log files."""
    from service.analysis.analyze import log_health
    from service.analysis.log_import import load_trace
    from service.harness.processes import Buses, NotifySocket, ServiceProcess

    out_dir.mkdir(parents=True, exist_ok=True)
    # The bus directory holds Unix socket paths (at most 107 bytes): a short one under /tmp.
    work = Path(tempfile.mkdtemp(prefix="uavbrake-demo-"))
    buses = Buses(free_udp_port(), "unix_dgram", str(work / "can"))
    fifo = LOOP_FIFO_PRIORITY if os.geteuid() == 0 else 0
    key = emulator_signing_key(cfg)  # the emulator plays the autopilot: the service's key
    try:
        with NotifySocket(work / "notify") as notify:
            service = ServiceProcess(
                buses, [*settings, f"mavlink.gcs_connection={gcs}",
                        f"loop.sched_fifo_priority={fifo}"],
                out_dir, notify, out_dir / "service.stderr",
                config=config_path or DEFAULT_CONFIG)
            try:
                ready_s = service.wait_ready()
                progress(f"service: process {service.popen.pid} ready after {ready_s:.2f} s "
                         f"(stderr: {service.stderr_path})")
                node, close = emulator_node(
                    scenario, f"udpout:127.0.0.1:{buses.mavlink_port}", buses.can_interface,
                    buses.can_channel, EmulatorSettings(
                        rate_hz=cfg.loop.rate_hz, nodes=cfg.can.nodes,
                        cutoff_speed_mps=cfg.pipeline.cutoff_speed_mps,
                        sched_fifo_priority=fifo, brake_modes=brake_modes), seed, key)
                try:
                    result = node.run(progress=speed)
                finally:
                    close()
            finally:
                status = service.stop()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if status != 0:
        raise RuntimeError(f"the service exited with status {status}: {service.stderr()}")
    log_paths = sorted(out_dir.glob("*.mcap"))
    health = log_health(load_trace(log_paths[-1])) if log_paths else {}
    lateness = health.get("lateness_us") or {}
    stats = {"loops": health.get("loop_records", 0),
             "deadline_misses": health.get("deadline_misses"),
             "overruns": health.get("overruns"), "max_lateness_us": lateness.get("max"),
             "mode_transitions": len(health.get("mode_timeline") or []),
             "can": health.get("can_rejects"), "exit_status": status,
             "cpu_s": (service.rusage.ru_utime + service.rusage.ru_stime
                       if service.rusage else None)}
    return result, stats, log_paths


def write_demo_report(demo: DemoResult, scenario: Scenario, cfg: ServiceConfig) -> Path:
    e, ls = demo.emulator, demo.lockstep
    summary = {"scenario": scenario.name, "controller": cfg.controller.name,
               "slip_reference": cfg.controller.slip_reference,
               "emulator": e.as_dict(), "lockstep": {k: v for k, v in ls.items() if k != "plant"},
               "service": demo.service, "logs": [str(p) for p in demo.log_paths]}
    demo.out_dir.mkdir(parents=True, exist_ok=True)
    (demo.out_dir / "result.json").write_text(json.dumps(summary, indent=2, default=str))
    diff = (e.stopping_distance_m / ls["stopping_distance_m"] - 1.0) * 100.0
    lines = [
        f"# Emulator-in-the-loop landing: {scenario.name}",
        "",
        f"{scenario.description}. Controller `{cfg.controller.name}` "
        f"({cfg.controller.slip_reference}) at {cfg.loop.rate_hz:g} Hz; "
        + ("emulator and service in two processes, CAN on the unix_dgram interface"
           if demo.mode == "processes" else
           "emulator and service in one process, CAN on a python-can virtual bus")
        + ", MAVLink over UDP loopback. Brake mode " + f"`{ls['brake_mode']}`.",
        "",
        "| | emulator-in-the-loop | lockstep sim |",
        "|---|---|---|",
        f"| stopped | {e.stopped} | {ls['stopped']} |",
        f"| stopping distance | {e.stopping_distance_m:.1f} m | "
        f"{ls['stopping_distance_m']:.1f} m |",
        f"| stopping time | {e.stopping_time_s:.2f} s | {ls['stopping_time_s']:.2f} s |",
        f"| ideal distance | {e.ideal_stopping_distance_m:.1f} m | "
        f"{ls['ideal_stopping_distance_m']:.1f} m |",
        f"| braking efficiency | {e.braking_efficiency:.3f} | {ls['braking_efficiency']:.3f} |",
        f"| wheel lock time | {e.wheel_lock_time_s:.3f} s | {ls['wheel_lock_time_s']:.3f} s |",
        "",
        f"Distance differs from the lockstep run by {diff:+.1f} %.",
        "",
        f"Service: {demo.service['loops']} loops, {demo.service['deadline_misses']} deadline "
        f"misses, {demo.service['overruns']} skipped ticks, max lateness "
        f"{(demo.service['max_lateness_us'] or math.nan) / 1000:.2f} ms, "
        f"{demo.service['mode_transitions']} mode changes.",
        f"CAN rejects: {demo.service['can'] if demo.service['can'] is not None else 'not logged'}",
        "",
        "Log: " + ", ".join(f"`{p}`" for p in demo.log_paths),
        "",
        "Post-flight analysis of that log (plots, loop timing, mode timeline): "
        "[analysis/report.html](analysis/report.html), [analysis/report.md](analysis/report.md).",
    ]
    path = demo.out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
