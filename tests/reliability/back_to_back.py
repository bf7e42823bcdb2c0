"""Several landings on one service in lockstep on a virtual clock: the service's loop runs on
between them, as a daemon outlives its landings, and each landing is a new emulator (a new
aircraft touching down), on the same virtual bus and MAVLink port. The one-landing version is
``service.harness.in_process.run_landing(virtual_time=True)``; the same in real time across
processes is ``service.bench.soak``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from plant_emulator.node import EmulatorNode, EmulatorResult, EmulatorSettings
from plant_emulator.scenario import Scenario
from service.config import ServiceConfig, override
from service.daemon.counters import Counters
from service.daemon.service import Service, make_links
from service.harness.in_process import (
    VirtualClock,
    emulator_endpoint,
    free_udp_port,
    land_in_lockstep,
)
from service.runtime.transports import MavlinkLink, open_can_bus

GAP_S = 2.0
"""Virtual time the service runs alone before each landing [s]."""


def land_back_to_back(scenarios: Sequence[Scenario], cfg: ServiceConfig, log_dir: Path,
                      seed: int = 0) -> tuple[list[EmulatorResult], Counters]:
    """Land each of ``scenarios`` in turn against one service built from ``cfg`` (its links
    replaced by loopback ones), ``GAP_S`` apart; the emulators' results and the service's
    counters."""
    port = free_udp_port()
    cfg = override(cfg, mavlink={"connection": f"udpin:127.0.0.1:{port}", "gcs_connection": ""},
                   can={"interface": "virtual", "channel": f"uavbrake-back-to-back-{port}"},
                   loop={"sched_fifo_priority": 0})
    clock = VirtualClock(1000.0)
    links = make_links(cfg)
    bus = open_can_bus("virtual", cfg.can.channel)
    service = Service(cfg, links, bus, log_dir, clock_s=clock)
    control = service.loop()
    results: list[EmulatorResult] = []
    try:
        service.poll_io()
        control_due_s = next(control)
        for scenario in scenarios:
            end_s = clock.now_s + GAP_S
            while control_due_s < end_s:
                clock.now_s = max(clock.now_s, control_due_s)
                service.poll_io()
                control_due_s = next(control)
            emu_bus = open_can_bus("virtual", cfg.can.channel)
            emu_link = MavlinkLink(f"udpout:127.0.0.1:{port}", emulator_endpoint(None))
            try:
                node = EmulatorNode(scenario, emu_link, emu_bus, EmulatorSettings(
                    rate_hz=cfg.loop.rate_hz, nodes=cfg.can.nodes,
                    cutoff_speed_mps=cfg.pipeline.cutoff_speed_mps), seed=seed, clock_s=clock)
                emulator = node.steps()
                result, control_due_s = land_in_lockstep(service, control, control_due_s,
                                                         emulator, next(emulator), clock)
                results.append(result)
            finally:
                emu_bus.shutdown()
                emu_link.close()
    finally:
        service.stop()
        for _ in control:  # the loop sees stop(): it releases the brakes and closes its log
            pass
        bus.shutdown()
        for link in links:
            link.close()
    return results, service.counters

