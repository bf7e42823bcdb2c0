"""One emulator-in-the-loop landing in this process, with faults injected: the harness of the
reliability tests (tests/reliability/) and of the soak benchmark (``service/soak_bench.py``).

Like ``uavbrake demo`` (``runner.run_demo``): the emulator and the service as threads, CAN on
a python-can ``virtual`` bus, MAVLink over UDP loopback; unlike it, no report files and no
lockstep run, and the service's events are kept with their monotonic time so that detection
times can be measured against the injector's onsets.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from plant_emulator.faults import Fault, FaultInjector
from plant_emulator.node import EmulatorNode, EmulatorResult, EmulatorSettings
from plant_emulator.scenario import Scenario
from protocols import mavlink_codec as mc
from service.config import ServiceConfig, override
from service.daemon import SWITCH_INTERVAL_S, Counters, Service, make_links, read_signing_key
from service.runner import DEMO_FIFO_PRIORITY, emulator_endpoint, free_udp_port
from service.transports import MavlinkLink, open_can_bus


@dataclass
class LandingRun:
    emulator: EmulatorResult
    counters: Counters
    can_counts: dict[str, int]
    """The service's CAN FrameValidator counts by cause."""
    mavlink: list[mc.MavlinkCounters]
    """The service's MAVLink endpoint counters, per link."""
    events: list[tuple[float, str]]
    """(monotonic time [s], text) of every service event (the STATUSTEXT it sent)."""
    onsets_s: dict[int, float]
    """Monotonic time [s] at which fault i first took effect in the emulator."""
    log_paths: list[Path]
    wall_s: float
    """Wall time of the whole landing [s]."""
    service: Service

    def detection_s(self, fault_index: int, text: str) -> float | None:
        """Time [s] from fault ``fault_index``'s onset to the first event containing ``text``;
        None if there was none."""
        onset = self.onsets_s.get(fault_index)
        if onset is None:
            return None
        for t, line in self.events:
            if t >= onset and text in line:
                return t - onset
        return None


def run_landing(scenario: Scenario, cfg: ServiceConfig, log_dir: Path,
                faults: list[Fault] | tuple[Fault, ...] = (), seed: int = 0,
                during: Callable[[EmulatorNode, Service], None] | None = None,
                wrap_service: Callable[[Service], None] | None = None) -> LandingRun:
    """Fly ``scenario`` against a service built from ``cfg`` (its MAVLink and CAN endpoints
    are replaced by loopback ones), with ``faults`` in the emulator.

    ``wrap_service(service)`` runs before the service starts (tests wrap its controllers);
    ``during(node, service)`` runs in its own thread while the landing goes on (faults added
    at run time)."""
    port = free_udp_port()
    # As root both loops run SCHED_FIFO, as in ``uavbrake demo``: a loaded machine then
    # distorts the landing far less.
    fifo = DEMO_FIFO_PRIORITY if os.geteuid() == 0 else 0
    cfg = override(cfg, mavlink={"connection": f"udpin:127.0.0.1:{port}", "gcs_connection": ""},
                   can={"interface": "virtual", "channel": f"uavbrake-faults-{port}"},
                   loop={"sched_fifo_priority": fifo})
    links = make_links(cfg)
    bus = open_can_bus("virtual", cfg.can.channel)
    emu_bus = open_can_bus("virtual", cfg.can.channel)
    key = read_signing_key(cfg.mavlink.signing_key_file) if cfg.mavlink.signing_key_file \
        else None
    emu_link = MavlinkLink(f"udpout:127.0.0.1:{port}", emulator_endpoint(key))
    events: list[tuple[float, str]] = []
    service = Service(cfg, links, bus, log_dir,
                      status=lambda line: events.append((time.monotonic(), line)))
    if wrap_service is not None:
        wrap_service(service)
    injector = FaultInjector(faults, seed)
    node = EmulatorNode(scenario, emu_link, emu_bus,
                        EmulatorSettings(rate_hz=cfg.loop.rate_hz, nodes=cfg.can.nodes,
                                         sched_fifo_priority=fifo),
                        seed=seed, faults=injector)
    previous_interval = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # two real-time loops share this interpreter
    t0 = time.monotonic()
    service.start_io()
    service_thread = threading.Thread(target=service.run, name="service", daemon=True)
    service_thread.start()
    helper = None
    try:
        if during is not None:
            helper = threading.Thread(target=during, args=(node, service), daemon=True)
            helper.start()
        # The emulator gets a thread of its own: as root it switches that thread to SCHED_FIFO,
        # which the caller's thread must not keep after the landing.
        results: list[EmulatorResult] = []
        emulator_thread = threading.Thread(target=lambda: results.append(node.run()),
                                           name="emulator", daemon=True)
        emulator_thread.start()
        emulator_thread.join(timeout=scenario.max_time_s * 2 + 30.0)
        if not results:
            raise RuntimeError(f"the emulator did not finish {scenario.name} in time")
        result = results[0]
    finally:
        time.sleep(0.1)
        service.stop()
        service_thread.join(timeout=5.0)
        if helper is not None:
            helper.join(timeout=5.0)
        emu_bus.shutdown()
        emu_link.close()
        bus.shutdown()
        for link in links:
            link.close()
        sys.setswitchinterval(previous_interval)
    return LandingRun(
        emulator=result, counters=service.counters, can_counts=service.validator.counts(),
        mavlink=[dataclasses.replace(link.endpoint.counters) for link in links],
        events=events, onsets_s=dict(injector.onsets_s), log_paths=list(service.log_paths),
        wall_s=time.monotonic() - t0, service=service)

