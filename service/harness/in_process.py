"""One emulator-in-the-loop landing in this process (``run_landing``): the harness of
``uavbrake demo --nodes threads`` (``runner.run_demo``) and of the reliability tests
(tests/reliability/).

The emulator and the service, CAN on a python-can ``virtual`` bus, MAVLink over UDP loopback
(and a ground-station port if asked for), faults injected in the emulator if given. The
service's events are kept with their time on the run's clock, so that detection times can be
measured against the injector's onsets. The loops run either in real time (threads) or in
lockstep on a virtual clock (``run_landing(virtual_time=True)``). The same landing across
processes is ``service.harness.processes``.
"""

from __future__ import annotations

import dataclasses
import enum
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path

from plant_emulator.faults import Fault, FaultInjector
from plant_emulator.node import EmulatorNode, EmulatorResult, EmulatorSettings
from plant_emulator.scenario import Scenario
from protocols import mavlink_codec as mc
from service.config import ServiceConfig, override
from service.core.brake_modes import Timeline
from service.daemon.counters import Counters
from service.daemon.service import Service, make_links
from service.daemon.signing import read_signing_key
from service.daemon.status_sync import Trigger
from service.runtime.realtime import SWITCH_INTERVAL_S
from service.runtime.transports import MavlinkLink, open_can_bus

EMULATOR_SYSTEM_ID = 1
EMULATOR_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: the emulator plays the autopilot
LOOP_FIFO_PRIORITY = 40
"""SCHED_FIFO priority of both loop threads of a landing in real time when run as root."""
SETTLE_S = 0.2
"""After the emulator's result the service runs on this long [s], so its log holds the stop."""


class SameKey(enum.Enum):
    """``run_landing``'s default emulator key: the service's own."""

    SERVICE = "service"


def emulator_signing_key(cfg: ServiceConfig) -> bytes | None:
    """The key the emulator signs with for a service built from ``cfg``: the service's own
    (``[mavlink] signing_key_file``), None when the service does not sign. The emulator plays
    the autopilot, which shares the service's key; every harness that starts an emulator in
    this process takes it from here (``service.harness.processes.emulator_argv`` hands the
    file to ``uavbrake emulator``)."""
    path = cfg.mavlink.signing_key_file
    return read_signing_key(path) if path else None


def emulator_endpoint(signing_key: bytes | None) -> mc.MavlinkEndpoint:
    """The emulator's MAVLink codec (it plays the autopilot): signed with ``signing_key``, the
    service's key, when the service requires signing."""
    signing = None if signing_key is None else mc.SigningConfig(
        secret_key=signing_key, initial_timestamp=mc.signing_timestamp(time.time()))
    return mc.MavlinkEndpoint(EMULATOR_SYSTEM_ID, EMULATOR_COMPONENT_ID, signing)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


TIE_S = 1e-6
"""Due times closer than this are the same instant [s]: the service accumulates its deadlines
(``due += period``), the emulator multiplies (``start + tick * period``), and rounding must not
decide which runs first, nor put a service loop a rounding error before the emulator tick it
shares an instant with (detection times compare the two)."""


class VirtualClock:
    """The clock of a lockstep run [s]: it stands still until the driver moves it."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s


def with_runway(cfg: ServiceConfig, scenario: Scenario) -> ServiceConfig:
    """``cfg`` with the scenario's runway threshold and heading, where the scenario places
    its runway on the globe: the service of a landing is configured for the runway the
    emulator lands on (``stop-at``); ``cfg`` itself otherwise."""
    axis = scenario.runway_axis
    if not axis.runway:
        return cfg
    return override(cfg, modes={"threshold_lat_deg": axis.threshold_lat_deg,
                                "threshold_lon_deg": axis.threshold_lon_deg,
                                "runway_heading_deg": axis.runway_heading_deg})


def run_landing(scenario: Scenario, cfg: ServiceConfig, log_dir: Path,
                faults: list[Fault] | tuple[Fault, ...] = (), seed: int = 0,
                on_tick: Callable[[EmulatorNode, Service], None] | None = None,
                wrap_service: Callable[[Service], None] | None = None,
                virtual_time: bool = False, gcs_connection: str = "",
                status: Callable[[str], None] | None = None,
                progress: Callable[[float, float], None] | None = None,
                emulator_key: bytes | SameKey | None = SameKey.SERVICE,
                refuse_streams: tuple[int, ...] = (),
                brake_modes: Timeline | None = None) -> LandingRun:
    """Fly ``scenario`` against a service built from ``cfg`` (its MAVLink and CAN endpoints
    are replaced by loopback ones; ``gcs_connection`` is its ground-station endpoint, empty:
    none), with ``faults`` in the emulator. The service logs to ``log_dir``.

    Real time (the default): the service's I/O and control threads and the emulator's loop
    run as on the aircraft (as root, both SCHED_FIFO), so scheduling is part of what is
    measured (``uavbrake demo --nodes threads``).
    ``virtual_time``: both loops run in lockstep on this thread on a virtual clock, the
    service reading its links with ``poll_io`` before each loop; the same code, the same
    bytes on the same virtual bus and UDP sockets, but a slow or busy machine changes nothing
    (the fault tests: detection bounds and wheel lock, not scheduling). Deadline misses are
    then zero by construction; the logged compute times are real.

    ``wrap_service(service)`` runs before the service starts (tests wrap its controllers);
    ``on_tick(node, service)`` after every emulator tick (faults added at run time);
    ``status(line)`` with each service event as it happens; ``progress(t_s, speed_mps)`` once
    per plant second. ``emulator_key``: the emulator's MAVLink key, by default the
    service's (``emulator_signing_key``); None for an unsigned emulator, or another key (the
    signing-mismatch tests). ``refuse_streams``: MAVLink message ids whose
    SET_MESSAGE_INTERVAL the emulator refuses (``EmulatorSettings.refuse_streams``);
    ``brake_modes``: what its BRAKE_COMMAND asks for (``EmulatorSettings.brake_modes``)."""
    port = free_udp_port()
    # In real time as root both loops run SCHED_FIFO, as they would on the aircraft: a loaded
    # machine then distorts the landing far less.
    fifo = LOOP_FIFO_PRIORITY if os.geteuid() == 0 and not virtual_time else 0
    cfg = with_runway(cfg, scenario)
    cfg = override(cfg, mavlink={"connection": f"udpin:127.0.0.1:{port}",
                                 "gcs_connection": gcs_connection},
                   can={"interface": "virtual", "channel": f"uavbrake-landing-{port}"},
                   # python-can's virtual bus has no file descriptor to wait on, and a
                   # virtual clock no frame arrival: the loop runs on its schedule (the
                   # emulator's tick comes first on a tie, so each loop reads that tick's
                   # statuses at once, as stepping on them would).
                   loop={"sched_fifo_priority": fifo, "step_on": "schedule"})
    clock_s: Callable[[], float] = VirtualClock(1000.0) if virtual_time else time.monotonic
    links = make_links(cfg)
    bus = open_can_bus("virtual", cfg.can.channel)
    emu_bus = open_can_bus("virtual", cfg.can.channel)
    key = emulator_signing_key(cfg) if emulator_key is SameKey.SERVICE \
        else emulator_key
    emu_link = MavlinkLink(f"udpout:127.0.0.1:{port}", emulator_endpoint(key))
    events: list[tuple[float, str]] = []

    def on_event(line: str) -> None:
        events.append((clock_s(), line))
        if status is not None:
            status(line)

    service = Service(cfg, links, bus, log_dir, clock_s=clock_s, status=on_event)
    if wrap_service is not None:
        wrap_service(service)
    injector = FaultInjector(faults, seed, clock_s=clock_s)
    node = EmulatorNode(scenario, emu_link, emu_bus,
                        EmulatorSettings(rate_hz=cfg.loop.rate_hz, nodes=cfg.can.nodes,
                                         cutoff_speed_mps=cfg.pipeline.cutoff_speed_mps,
                                         sched_fifo_priority=fifo,
                                         refuse_streams=refuse_streams,
                                         brake_modes=brake_modes),
                        seed=seed, clock_s=clock_s, faults=injector)
    hook = None if on_tick is None else (lambda: on_tick(node, service))
    t0 = time.monotonic()
    try:
        if isinstance(clock_s, VirtualClock):
            result = _run_lockstep(service, node.steps(progress, hook), clock_s)
        else:
            result = _run_real_time(service, node, progress, hook,
                                    scenario.max_time_s * 2 + 30.0)
    finally:
        emu_bus.shutdown()
        emu_link.close()
        bus.shutdown()
        for link in links:
            link.close()
    return LandingRun(
        emulator=result, counters=service.counters, can_counts=service.validator.counts(),
        mavlink=[dataclasses.replace(link.endpoint.counters) for link in links],
        events=events, onsets_s=dict(injector.onsets_s), log_paths=list(service.log_paths),
        wall_s=time.monotonic() - t0, service=service)


def _run_real_time(service: Service, node: EmulatorNode,
                   progress: Callable[[float, float], None] | None,
                   on_tick: Callable[[], None] | None, timeout_s: float) -> EmulatorResult:
    previous_interval = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # two real-time loops share this interpreter
    service.start_io()
    service_thread = threading.Thread(target=service.run, name="service", daemon=True)
    service_thread.start()
    try:
        # The emulator gets a thread of its own: as root it switches that thread to SCHED_FIFO,
        # which the caller's thread must not keep after the landing.
        results: list[EmulatorResult] = []
        failures: list[BaseException] = []

        def land() -> None:
            try:
                results.append(node.run(progress, on_tick))
            except BaseException as e:  # re-raised on the caller's thread
                failures.append(e)

        emulator_thread = threading.Thread(target=land, name="emulator", daemon=True)
        emulator_thread.start()
        emulator_thread.join(timeout=timeout_s)
        if failures:
            raise failures[0]
        if not results:
            raise RuntimeError(f"the emulator did not finish {node.scenario.name} in time")
        return results[0]
    finally:
        time.sleep(SETTLE_S)
        service.stop()
        service_thread.join(timeout=5.0)
        sys.setswitchinterval(previous_interval)


def _run_lockstep(service: Service, emulator: Generator[float, None, EmulatorResult],
                  clock: VirtualClock) -> EmulatorResult:
    """Both loops on this thread (``land_in_lockstep``), the service's loop started after the
    emulator's first tick."""
    control = service.loop()
    try:
        emulator_due_s = next(emulator)
        service.poll_io()
        control_due_s = next(control)
        return land_in_lockstep(service, control, control_due_s, emulator, emulator_due_s,
                                clock)[0]
    finally:
        service.stop()
        for _ in control:  # the loop sees stop(): it releases the brakes and closes its log
            pass


def land_in_lockstep(service: Service, control: Generator[float, Trigger | None, Counters],
                     control_due_s: float, emulator: Generator[float, None, EmulatorResult],
                     emulator_due_s: float, clock: VirtualClock
                     ) -> tuple[EmulatorResult, float]:
    """One landing on ``clock``, both loops started (next due at ``control_due_s`` and
    ``emulator_due_s`` [s]): whichever is due next runs, the emulator first on a tie (a tick's
    sensor frames reach the service loop of the same instant; its commands reach the
    emulator's next tick, one period later, as on the aircraft). The emulator's result and the
    service loop's next due time (a daemon's loop runs on after a landing)."""
    while True:
        if emulator_due_s <= control_due_s + TIE_S:
            clock.now_s = max(clock.now_s, emulator_due_s)
            try:
                emulator_due_s = next(emulator)
            except StopIteration as done:
                result: EmulatorResult = done.value
                return result, control_due_s
        else:
            if control_due_s > clock.now_s + TIE_S:  # else: the emulator's instant
                clock.now_s = control_due_s
            service.poll_io()
            control_due_s = next(control)
