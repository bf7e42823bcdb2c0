"""The brake controller daemon: the pieces of ``service/daemon/`` wired to links, a bus, threads
and one fixed-rate control loop.

Two parts, along the line a separate real-time process would follow:

- the hard real-time part (``BrakeControl``): owns the CAN socket (``EmaBus``; its receive
  thread ``can-rx`` validates EMA frames into ``Inputs``, or, with ``[loop] step_on =
  "ema_status"``, the control thread reads them itself: ``StatusSync``), checks the inputs
  (``InputCheck``), runs ``BrakePipeline.step`` and sends the commands;
- the I/O around it: ``mavlink-rx`` (one thread per link) parses MAVLink into ``Inputs``
  (``MavlinkInputs``) and answers the parameter protocol, MAVLink FTP and the component
  metadata request (``ParamServer``); on the control
  thread, after the commands are out, the fault and mode reports (``FaultReporter``,
  ``ModeReporter``; events, STATUSTEXT and ``logging`` through ``Events``), BRAKE_STATUS,
  HEARTBEAT, the signing reservation and the log (``RunLog``).

The receive threads hand data over by replacing immutable samples (atomic under the GIL); the
control thread never waits for them. Fail-safes: ``service/daemon/validation.py`` and
docs/service.md.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import math
import signal
import threading
import time
from collections.abc import Callable, Generator
from pathlib import Path
from typing import Any

import can

from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from protocols.errors import ProtocolError
from protocols.generated import uavbrake as dialect
from service.config import ServiceConfig
from service.core import controllers
from service.core.loop_record import loop_record
from service.core.modes import Mode, aircraft_mode
from service.core.pipeline import BrakePipeline
from service.daemon.control import BrakeControl, ControlStep
from service.daemon.counters import Counters, counters_text
from service.daemon.ema_bus import EmaBus
from service.daemon.events import Events, StatusListener
from service.daemon.faults import (
    FaultReporter,
    ModeReporter,
    SigningMismatchReporter,
    mavlink_rejects,
)
from service.daemon.inputs import Inputs, MavlinkInputs
from service.daemon.param_store import ParamStore
from service.daemon.param_table import ParamTable
from service.daemon.params import ParamServer
from service.daemon.run_log import RunLog
from service.daemon.signing import SigningTimestamps, signing_config
from service.daemon.standby import Role
from service.daemon.status_sync import StatusSync, Trigger
from service.daemon.streams import StreamMonitor
from service.daemon.telemetry import brake_status
from service.daemon.timesync import TimeSyncClient
from service.daemon.timing import Deadlines, Every, LoopHealth, Watchdog
from service.daemon.validation import InputCheck
from service.runtime.log_process import LogProcess
from service.runtime.realtime import (
    restore_thread_scheduling,
    run_in_real_time,
    set_thread_fifo,
    thread_cpu_s,
)
from service.runtime.sdnotify import SdNotify
from service.runtime.transports import MavlinkLink

MAVLINK_POLL_S = 0.05
"""How long a MAVLink receive thread waits for bytes before it looks at its stop event [s]."""
IDLE_GC_PERIOD_S = 5.0
"""With ``gc_freeze``, a collection this often while every wheel is in STANDBY [s]."""


class Service:
    """Everything but process set-up: built by ``run_service`` (or a test) with injected links
    and bus. ``status``: also receives every status line (they are logged regardless).
    ``kernel_timestamps``: EMA statuses are timed by the kernel's receive stamp (``EmaBus``);
    for a real clock and a bus that stamps (every one ``run_service`` opens)."""

    def __init__(self, cfg: ServiceConfig, links: list[MavlinkLink], bus: can.BusABC,
                 log_dir: Path, clock_s: Callable[[], float] = time.monotonic,
                 notifier: SdNotify | None = None,
                 status: StatusListener | None = None, kernel_timestamps: bool = False,
                 role: Role = Role.SOLE) -> None:
        self.links = links
        self.role = role
        """Sole, primary, or the standby that took over (``service/daemon/standby.py``)."""
        self.bus = bus
        self.clock_s = clock_s
        self.notifier = notifier or SdNotify("")
        cls = controllers.controller_class(cfg.controller.name)
        self.params = ParamTable(cfg.controller.name, cls,
                                 controllers.load_gains(cfg.controller.name, None,
                                                        cfg.gains_path()), cfg)
        """The parameters; with ``[mavlink] param_file``, the stored values are in force."""
        store = ParamStore(Path(cfg.mavlink.param_file)) if cfg.mavlink.param_file else None
        self._stored_line = ""
        """For the start-up line: how many stored values were applied, and from where."""
        stored_notes = self._apply_stored_params(store)
        cfg = self.params.config
        self.cfg = cfg
        """The config in force: the file's, with the stored parameters applied."""
        n = cfg.model.braked_wheels
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.counters = Counters()
        self.inputs = Inputs(n)
        ref = cfg.slip_reference()
        self.pipeline = BrakePipeline(cfg.model, cfg.pipeline,
                                      lambda: cls(cfg.model, ref, self.params.gains), n,
                                      modes=cfg.modes)
        self.validator = cc.FrameValidator(
            cfg.can.nodes, kinds={cc.FrameKind.STATUS, cc.FrameKind.STATUS_WHEEL,
                                  cc.FrameKind.HEARTBEAT},
            max_age_s=cfg.can.max_status_age_loops * self.period_s)
        self.ema = EmaBus(bus, cfg.can.nodes, self.validator, self.inputs, self.counters,
                          clock_s, cfg.can.command_validity_s, kernel_timestamps)
        self.control = BrakeControl(self.pipeline, InputCheck(cfg, self.period_s), self.ema,
                                    self.inputs, self.period_s)
        self.mavlink_inputs = MavlinkInputs(self.inputs, n, cfg.model.wheel_radius_m,
                                            cfg.mavlink.system_id, cfg.mavlink.component_id)
        self.param_server = ParamServer(self.params, cfg.mavlink.system_id,
                                        cfg.mavlink.component_id, links, self.counters, store,
                                        lambda: round(self.run_time_s() * 1e3))
        # The log's writer process runs SCHED_FIFO 1 beside a real-time loop: above any
        # normal-priority load, below every real-time thread (it shares no interpreter lock).
        self.run_log = RunLog(log_dir, cfg.log, self._run_info, self.run_time_s,
                              1 if cfg.loop.sched_fifo_priority else 0)
        self.log_paths = self.run_log.paths
        self.events = Events(links, self.run_log, self.run_time_s, status)
        self.streams = StreamMonitor(cfg.sensors, links[0], self.events.say)
        """The streams asked of the autopilot (SET_MESSAGE_INTERVAL) and the arming floor."""
        self.timesync = TimeSyncClient(cfg.timesync, links[0], self.inputs, self.events.say)
        """TIMESYNC with the autopilot: its clock on ours, so each sample has an age."""
        self.fault_report = FaultReporter(self.events.say, self.counters)
        self.mode_report = ModeReporter(n, self.events.say, self.counters)
        self.signing_report = SigningMismatchReporter(links, self.inputs, self.events.say,
                                                      self.counters)
        self.status_sync = None if cfg.loop.step_on == "schedule" else StatusSync.for_bus(
            self.ema, self.period_s, clock_s)
        """Set when the loop steps on the EMA statuses (``run`` then waits on the bus)."""
        if self.status_sync is not None:
            self.counters.status_timeouts = 0
        self.signing = SigningTimestamps.start(cfg.mavlink.signing_timestamp_file, links,
                                               self.events)
        for severity, text in stored_notes:
            self.events.defer(severity, text, "param")
        self._stop = threading.Event()
        """Set by ``stop()``: the control loop ends (and releases the brakes)."""
        self._io_stop = threading.Event()
        """Set by the control loop on its way out, after it read their CPU time: the receive
        threads end. (They ended on ``_stop`` before, so the CPU time of a thread that had
        already seen it went missing from the log: in 2 of 3 SIGTERM stops under traffic.)"""
        self._threads: list[threading.Thread] = []
        self.started_s = clock_s()

    def _apply_stored_params(self, store: ParamStore | None) -> list[tuple[int, str]]:
        """Put the stored parameter values in force (``ParamTable.apply_stored``); returns
        what to say once the log is open: each value skipped, and how many were applied."""
        if store is None:
            return []
        values, warnings = store.load(self.params.controller)
        applied, skipped = self.params.apply_stored(values)
        self._stored_line = f"; {applied} stored param value{'s' * (applied != 1)} applied " \
                            f"from {store.path}"
        notes = [(dialect.MAV_SEVERITY_WARNING, w) for w in warnings + skipped]
        notes.append((dialect.MAV_SEVERITY_INFO,
                      f"{applied} stored param value{'s' * (applied != 1)} applied"))
        return notes

    @property
    def log(self) -> LogProcess | None:
        """The log file being written (None before the loop opened one)."""
        return self.run_log.writer

    def run_time_s(self) -> float:
        """Time since the start [s], on ``clock_s``."""
        return self.clock_s() - self.started_s

    def _run_info(self) -> dict[str, Any]:
        """The ``/uavbrake/run`` record of each log file."""
        cfg = self.cfg
        return {
            "source": "service", "scenario": None, "controller": cfg.controller.name,
            "slip_reference": cfg.controller.slip_reference,
            "gains": dataclasses.asdict(self.params.gains), "rate_hz": cfg.loop.rate_hz,
            "seed": None, "cutoff_speed_mps": cfg.pipeline.cutoff_speed_mps, "plant": None}

    # --- I/O threads ---------------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def start_io(self) -> None:
        for i, link in enumerate(self.links):  # 0: the autopilot, 1: the ground station
            self._threads.append(threading.Thread(
                target=self._mavlink_rx, args=(link,), daemon=True,
                name=f"mavlink-rx-{i} {link.connection}"))
        if self.status_sync is None:  # else the control thread reads the bus
            self._threads.append(threading.Thread(target=self.ema.receive,
                                                  args=(self._io_stop,), daemon=True,
                                                  name="can-rx"))
        for t in self._threads:
            t.start()

    def poll_io(self) -> None:
        """What the I/O threads do, once and without waiting, on the calling thread: every
        MAVLink byte and CAN frame waiting now. For a lockstep run, which starts no I/O
        threads (``service.harness.in_process``)."""
        for link in self.links:
            while True:
                before = link.bytes_in
                for msg in link.poll(0.0):
                    self._take_mavlink(link, msg)
                if link.bytes_in == before:
                    break
        self.ema.drain()

    def _mavlink_rx(self, link: MavlinkLink) -> None:
        while not self._io_stop.is_set():
            for msg in link.poll(MAVLINK_POLL_S):
                self._take_mavlink(link, msg)

    def _take_mavlink(self, link: MavlinkLink, msg: Any) -> None:
        try:
            self._on_mavlink(link, msg, self.clock_s())
        except ProtocolError:
            self.counters.mavlink_implausible += 1

    def _on_mavlink(self, link: MavlinkLink, msg: Any, now_s: float) -> None:
        """One message received on ``link`` at ``now_s`` [s]: the parameter protocol's, or an
        input. Raises ProtocolError (only) for an implausible one."""
        if link is self.links[0]:
            self.streams.heard(msg, now_s)
            self.timesync.heard(msg, now_s)
        if not self.param_server.handle(link, msg):
            self.mavlink_inputs.take(msg, now_s)

    # --- the control loop ------------------------------------------------------------------
    def run(self, max_loops: int | None = None) -> Counters:
        """The control loop in real time on the calling thread, until ``stop()`` (or
        ``max_loops``). Releases the brakes on exit. With ``status_sync``, each loop after the
        first runs when the EMA statuses are in (``StatusSync.drive``)."""
        if self.status_sync is not None:
            return self.status_sync.drive(self.loop(max_loops))
        return run_in_real_time(self.loop(max_loops), self.clock_s)

    def loop(self, max_loops: int | None = None
             ) -> Generator[float, Trigger | None, Counters]:
        """The control loop as a generator: each resumption runs one loop and yields the time
        [s, on ``clock_s``] the next one is due; it returns the counters. ``run`` sleeps in
        between; a lockstep run moves a virtual clock and calls ``poll_io`` instead.

        A resumption sent a ``Trigger`` (``StatusSync.drive``) runs a loop on it: the
        lateness is the trigger-to-start delay, the deadline one period after the trigger,
        and no tick is skipped."""
        self._begin()
        clock, c = self.clock_s, self.counters
        deadlines = Deadlines(self.period_s, clock())
        status = Every(1.0 / self.cfg.mavlink.brake_status_rate_hz, deadlines.due_s)
        second = Every(1.0, deadlines.due_s)
        watchdog = Watchdog(self.notifier, deadlines.due_s)
        health = LoopHealth(self.period_s)
        injected = InjectedStall(self.cfg.loop.inject_stall_s, self.cfg.loop.inject_stall_after_s,
                                 self.events)
        index = 0
        trigger: Trigger | None = None
        try:
            while not self._stop.is_set() and (max_loops is None or index < max_loops):
                start_s = clock()
                work_start_s = time.perf_counter()  # compute time is real even on a virtual clock
                if trigger is None:
                    lateness_s, skipped = deadlines.start(start_s)
                else:
                    lateness_s, skipped = start_s - trigger.time_s, 0
                    if trigger.timed_out:
                        c.status_timeouts = (c.status_timeouts or 0) + 1
                c.overruns += skipped
                self._apply_gain_updates()
                step = self.control.step(start_s)  # the EMAs have their commands
                command_us = (time.perf_counter() - work_start_s) * 1e6
                faults = self._report(step, start_s)
                self.streams.service(start_s, step.inputs)
                self.timesync.service(start_s)
                sample_ages_s = self.timesync.sample_ages(step.inputs.ages)
                if status.due(start_s):
                    self._send_brake_status(step, faults, start_s, sample_ages_s)
                if second.due(start_s):
                    self._once_a_second(health, start_s)
                end_s = clock()
                compute_us = (time.perf_counter() - work_start_s) * 1e6
                self._log_loop(step, index, start_s, compute_us, command_us, lateness_s,
                               faults, sample_ages_s)
                due_s = deadlines.advance() if trigger is None \
                    else trigger.time_s + self.period_s
                missed = end_s > due_s
                c.loops += 1
                c.max_lateness_us = max(c.max_lateness_us, lateness_s * 1e6)
                c.deadline_misses += int(missed)
                health.add(compute_us * 1e-6, missed, skipped)
                watchdog.loop_done(end_s, missed)
                index += 1
                self._collect_garbage_if_idle(index, step)
                injected.after_loop(step, end_s)
                trigger = yield due_s
        finally:
            self._end()
        return c

    def _begin(self) -> None:
        """Real-time scheduling for the loop's threads, the log, READY."""
        prio = self.cfg.loop.sched_fifo_priority
        set_thread_fifo(prio, self.events.warning)
        try:
            self.run_log.open()
        except BaseException:
            self._io_stop.set()  # the loop's clean-up never runs: end the receive threads here
            raise
        # Every thread that can hold the GIL runs SCHED_FIFO just below the control thread:
        # a SCHED_OTHER thread holding the GIL while the machine is busy would stall the loop
        # (priority inversion through the GIL).
        for t in self._threads:
            if t.native_id is not None:
                set_thread_fifo(max(prio - 1, 1) if prio else 0, self.events.warning,
                                t.native_id)
        cfg = self.cfg
        self.events.say(dialect.MAV_SEVERITY_INFO,
                        f"uavbrake {cfg.controller.name} {cfg.loop.rate_hz:g} Hz up, "
                        f"{'on the schedule' if self.status_sync is None else 'on EMA status'}"
                        f"{'' if self.role == Role.SOLE else f', {self.role}'}"
                        f"{self._stored_line}")
        self.events.say_deferred()
        self.notifier.notify("READY=1\nSTATUS=control loop running")

    def _apply_gain_updates(self) -> None:
        for update in self.param_server.updates():
            if update.gains is not None:
                self.control.set_gains(update.gains)
            self.events.say(update.severity, update.text, "param")

    def _report(self, step: ControlStep, now_s: float) -> int:
        """Mode changes and faults said; returns the fault bits to report (the inputs', the
        log's, the held CAN ones and a link's signing mismatch)."""
        faults = step.inputs.faults
        self.mode_report.report(step.outputs, faults)
        self.mode_report.report_brake_mode(step.inputs.brake_mode, self.pipeline.governor,
                                           step.inputs.mode_refused)
        if self.run_log.degraded():
            faults |= int(mc.BrakeFault.LOG_DEGRADED)
        return self.fault_report.report(faults, now_s, self.ema,
                                  mavlink_rejects(self.links, self.counters.mavlink_implausible)
                                  ) | self.signing_report.report(now_s)

    def _controller_states(self) -> list[dict[str, float]]:
        return [c.state() for c in self.pipeline.controllers]

    def _send_brake_status(self, step: ControlStep, faults: int, now_s: float,
                           sample_ages_s: tuple[float, float, float]) -> None:
        msg = brake_status(step, self._controller_states(), faults, now_s - self.started_s,
                           self.timesync.status_fields(now_s, sample_ages_s),
                           self.pipeline.governor, self.role)
        for link in self.links:
            link.send(msg)

    def _once_a_second(self, health: LoopHealth, now_s: float) -> None:
        """HEARTBEAT, log rotation, the signing reservation, the loop's health, and the clock
        record."""
        heartbeat = mc.build_heartbeat()
        for link in self.links:
            link.send(heartbeat)
        self.run_log.rotate_if_full()
        if self.signing is not None:
            self.signing.extend()
        self.run_log.write_clock(self.timesync.record(now_s - self.started_s, now_s))
        change = health.second()
        if change is not None:
            self.events.say(dialect.MAV_SEVERITY_WARNING if health.overrunning
                            else dialect.MAV_SEVERITY_INFO, change, "loop")

    def _log_loop(self, step: ControlStep, index: int, start_s: float, compute_us: float,
                  command_us: float, lateness_s: float, faults: int,
                  sample_ages_s: tuple[float, float, float]) -> None:
        checked, ages = step.inputs, step.inputs.ages
        self.run_log.write_loop(loop_record(
            t_s=start_s - self.started_s, index=index, start_ns=time.monotonic_ns(),
            compute_us=compute_us, command_us=command_us, lateness_us=lateness_s * 1e6,
            overruns=self.counters.overruns, reference_speed_mps=step.reference_speed_mps,
            speed_age_s=ages.ground_speed_s, accel_mps2=checked.accel_mps2,
            accel_age_s=ages.accel_s, mode=aircraft_mode(Mode(o.mode) for o in step.outputs),
            sensors=checked.sensors, wheel_speed_age_s=ages.wheel_speed_by_wheel_s,
            ema_age_s=ages.ema_s, outputs=step.outputs,
            controller_states=self._controller_states(), faults=faults,
            wheel_speed_sources=checked.wheel_speed_sources, sample_ages_s=sample_ages_s,
            clock_synced=self.inputs.clock is not None,
            brake=self.pipeline.governor.record(step.inputs.brake_mode)))

    def _collect_garbage_if_idle(self, index: int, step: ControlStep) -> None:
        """With ``gc_freeze``: a collection every ``IDLE_GC_PERIOD_S``, only while nothing is
        braking (a collection takes ms)."""
        if self.cfg.loop.gc_freeze and index % round(IDLE_GC_PERIOD_S / self.period_s) == 0 \
                and all(o.mode == Mode.STANDBY for o in step.outputs):
            gc.collect()

    def _end(self) -> None:
        """Release, say so, stop the receive threads, and close the log with the counters."""
        self.control.release_all()
        self.notifier.notify("STOPPING=1")
        self.events.say(dialect.MAV_SEVERITY_NOTICE, "uavbrake stopping: brakes released")
        writer = self.run_log.writer
        assert writer is not None
        # Per-thread CPU, read while the threads still run, and the log writer process's: the
        # logging overhead (uavbrake bench service).
        cpu = thread_cpu_s({"control": threading.current_thread(),
                            **{t.name.split(" ")[0]: t for t in self._threads}})
        writer_cpu_s = writer.cpu_s()
        if writer_cpu_s is not None:
            cpu["log_writer"] = writer_cpu_s
        self._io_stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        if self.signing is not None:
            self.signing.close()
        # Final counters and per-thread CPU go to the log only (not STATUSTEXT), for
        # `uavbrake analyze` and `uavbrake bench service`.
        record = functools.partial(self.run_log.write_event, self.run_time_s(),
                                   dialect.MAV_SEVERITY_INFO)
        record("counters", counters_text(self.counters, self.validator.counts()))
        record("streams", self.streams.summary())
        record("timesync", self.timesync.summary())
        for link in self.links:
            record(f"mavlink {link.connection}", " ".join(
                f"{k}={v}" for k, v in dataclasses.asdict(link.endpoint.counters).items()))
        if cpu:
            record("cpu", "cpu_s " + " ".join(f"{name}={seconds:.3f}"
                                              for name, seconds in sorted(cpu.items())))
        self.run_log.close()
        restore_thread_scheduling(self.cfg.loop.sched_fifo_priority)


# --- process set-up -------------------------------------------------------------------------
def make_links(cfg: ServiceConfig) -> list[MavlinkLink]:
    """The autopilot's link and, with ``gcs_connection``, the ground station's; both signed
    with the key of ``signing_key_file`` if there is one."""
    signing = signing_config(cfg.mavlink)
    connections = [cfg.mavlink.connection]
    if cfg.mavlink.gcs_connection:
        connections.append(cfg.mavlink.gcs_connection)
    return [MavlinkLink(connection, mc.MavlinkEndpoint(
        cfg.mavlink.system_id, cfg.mavlink.component_id, signing)) for connection in connections]


def install_signal_handlers(service: Service) -> None:
    def handler(signum: int, _frame: Any) -> None:
        service.stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


class InjectedStall:
    """``[loop] inject_stall_s``: once, ``after_s`` after the first loop with a wheel in
    BRAKING, the control thread sleeps for ``stall_s``, after the loop's commands went out (the
    EMAs hold them for their timeout, then release), and says so first."""

    def __init__(self, stall_s: float, after_s: float, events: Events) -> None:
        self.stall_s = stall_s
        self.after_s = after_s
        self.events = events
        self._braking_since_s = math.nan
        self._done = stall_s <= 0.0

    def after_loop(self, step: ControlStep, now_s: float) -> None:
        if self._done:
            return
        if math.isnan(self._braking_since_s):
            if any(o.mode == Mode.BRAKING for o in step.outputs):
                self._braking_since_s = now_s
            return
        if now_s - self._braking_since_s >= self.after_s:
            self._done = True
            self.events.say(dialect.MAV_SEVERITY_WARNING,
                            f"injected stall: the control thread pauses {self.stall_s * 1e3:.0f}"
                            f" ms, {now_s - self._braking_since_s:.3f} s after braking began")
            time.sleep(self.stall_s)
