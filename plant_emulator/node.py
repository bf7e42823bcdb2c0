"""The emulator node: the plant in real time, speaking the aircraft's MAVLink and CAN.

It plays the autopilot on MAVLink (wheel distance, ground speed, IMU acceleration, each at the
rate, latency and jitter of the scenario's ``[sensors]``; landed state, the brake demand) and
the EMAs on CAN (status every loop, with the wheel speed in it when the scenario's
``wheel_speed_source`` is ``can``; heartbeat at 10 Hz; motor-current commands in). As the
autopilot it answers MAV_CMD_SET_MESSAGE_INTERVAL: a stream then runs at the lower of the
scenario's rate and the one asked for (``EmulatorSettings.refuse_streams`` refuses some); and
TIMESYNC, from its own clock (``autopilot_clock_s``: the scenario's offset and drift) across the
scenario's link (``link_latency_s`` and ``link_jitter_s`` each way), the clock every stamp it
sends is on.
Like a real EMA it releases on its own when no valid command has arrived for
``command_timeout_s``, or when the last one is older than the validity it carries (EMA_COMMAND
Validity), whichever comes first.

Timeline: ``pre_roll_s`` in the air (IN_AIR, ground speed sent, plant frozen), touchdown at
plant time 0, brake demand from the scenario's brake onset, stop at v <= 0.5 m/s, then
``post_stop_s`` more before it reports.

Faults (``plant_emulator/faults.py``) enter through ``self.faults`` at six hooks: commands in,
currents to the plant, the sensor frame, each EMA status frame, the bus's error frames and
bus-off, each MAVLink frame's bytes.
"""

from __future__ import annotations

import contextlib
import math
import random
import time
from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from plant_emulator.faults import FaultInjector, unchecked_highres_imu, unchecked_wheel_distance
from plant_emulator.oracle import ideal_stop
from plant_emulator.plant import Plant
from plant_emulator.scenario import Scenario
from plant_emulator.sensors import Sensors
from plant_emulator.surfaces import runway_optimal_slip
from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from protocols.errors import ProtocolError
from service.core.brake_modes import Timeline, mode_at
from service.core.metrics import STOP_SPEED_MPS, lock_slip, stop_and_lock_metrics
from service.runtime.realtime import (
    collection_paused,
    restore_thread_scheduling,
    run_in_real_time,
    set_thread_fifo,
)
from service.runtime.transports import MavlinkLink, frame_kind

MAX_CATCH_UP_TICKS = 50
"""At most this many missed ticks are made up at once; beyond, plant time slips."""


@dataclass(frozen=True, slots=True)
class EmulatorSettings:
    rate_hz: float
    """Emulator tick rate [Hz]: CAN status and wheel distance per tick (the service's rate)."""
    nodes: tuple[int, ...]
    """EMA node id per braked wheel."""
    pre_roll_s: float = 1.0
    """Time in the air before touchdown [s]."""
    post_stop_s: float = 0.5
    """Time after the stop before the result is reported [s]."""
    command_timeout_s: float = 0.02
    """The EMA releases when no valid command arrived for this long [s]: 10 loops at 500 Hz.
    It was 50 ms; a held command locks a wheel at the friction peak after about 40 ms (lockstep:
    a 50 ms hold locked 34 ms, 30 ms did not), so 20 ms is the requirement this project puts
    to the EMA (docs/reliability.md)."""
    cutoff_speed_mps: float = 5.0
    """Wheel lock only counts above this speed [m/s] (the service's cut-off)."""
    sched_fifo_priority: int = 0
    """SCHED_FIFO priority of the emulator's loop thread; 0 leaves it SCHED_OTHER."""
    refuse_streams: tuple[int, ...] = ()
    """MAVLink message ids whose SET_MESSAGE_INTERVAL this autopilot refuses (DENIED), for
    tests; it streams them at the scenario's rate all the same."""
    brake_modes: Timeline | None = None
    """The brake modes its BRAKE_COMMAND asks for after the onset (``parse_timeline``);
    None: the scenario's ``brake_mode``."""


STREAM_OF_MESSAGE = {9000: "wheel_speed", 33: "ground_speed", 105: "accel"}
"""The sensor stream (``Sensors``) each message the emulator can be asked for carries."""
FIXED_RATE_MESSAGES = frozenset({245})
"""Messages streamed at a rate of their own (EXTENDED_SYS_STATE at 10 Hz): a request is
accepted and changes nothing."""


@dataclass
class EmulatorResult:
    stopped: bool
    stopping_distance_m: float
    stopping_time_s: float
    ideal_stopping_distance_m: float
    braking_efficiency: float
    max_slip_after_spin_up: float
    wheel_lock_time_s: float
    commands_accepted: int
    command_rejects: dict[str, int]
    late_ticks: int
    """Ticks made up late (the plant stepped for them, the sensors were sent once)."""
    ticks: int
    timeout_release_ticks: int = 0
    """Wheel-ticks an EMA released by its own command timeout (after its first command)."""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class EmulatorNode:
    def __init__(self, scenario: Scenario, mavlink: MavlinkLink, bus: can.BusABC,
                 settings: EmulatorSettings, seed: int = 0,
                 clock_s: Callable[[], float] = time.monotonic,
                 faults: FaultInjector | None = None) -> None:
        """``faults``: the fault injector (plant_emulator/faults.py); none by default."""
        self.scenario = scenario
        self.mav = mavlink
        self.bus = bus
        self.settings = settings
        self.clock_s = clock_s
        self.plant = Plant(scenario.plant)
        self.sensors = Sensors(scenario.plant.sensors, self.plant, seed,
                               tick_rate_hz=settings.rate_hz, start_s=-settings.pre_roll_s)
        self.granted_hz: dict[int, float | None] = {}
        """Per message id asked for: the rate granted [Hz] (None: every tick)."""
        self.interval_requests = 0
        """SET_MESSAGE_INTERVAL requests received (retries included)."""
        n_sub = scenario.plant.plant_rate_hz / settings.rate_hz
        if abs(n_sub - round(n_sub)) > 1e-9 or n_sub < 1:
            raise ValueError(f"emulator rate {settings.rate_hz} Hz must divide the plant rate")
        self.n_sub = round(n_sub)
        self.validator = cc.FrameValidator(settings.nodes, kinds={cc.FrameKind.COMMAND},
                                           max_age_s=1.0)
        self.commands = [0.0] * self.plant.n_wheels
        self.command_rx_s = [-math.inf] * self.plant.n_wheels
        self.command_validity_s = [0.0] * self.plant.n_wheels
        """The validity [s] each wheel's last command carries; 0: none given."""
        self.counters = [0] * self.plant.n_wheels
        self.heartbeat_seq = 0
        self.faults = faults if faults is not None else FaultInjector()
        self.brake_modes: Timeline = settings.brake_modes or [(0.0, scenario.brake_mode)]
        self.timeout_release_ticks = 0
        """Wheel-ticks in which an EMA drove its own RELEASE: its last command timed out."""
        sp = scenario.plant.sensors
        self._link_rng = random.Random(seed ^ 0x7153)
        """The TIMESYNC legs' jitter: a generator of its own, so the sensors draw what they
        drew before TIMESYNC existed."""
        self._start_s = 0.0
        """``clock_s`` when the landing started [s]: the autopilot clock's zero, less its
        ``autopilot_clock_offset_s``."""
        self._timesync_out: deque[tuple[float, Any]] = deque()
        """(due [s, ``clock_s``], answer) of the TIMESYNC answers on their way back."""
        self.timesync_answers = 0
        self._clock_rate = 1.0 + sp.autopilot_clock_drift_ppm * 1e-6

    # --- bus I/O -------------------------------------------------------------------------
    def _drain_commands(self, now_s: float, earliest_s: float
                        ) -> list[tuple[float, int, float, float]]:
        """Every valid command waiting on the bus, as (receive time on our clock [s], wheel,
        current [A], -1 for RELEASE, its validity [s], 0 if none), oldest first. The receive
        time is the bus's timestamp (python-can stamps every frame with wall-clock time),
        clamped to ``earliest_s``, the first tick being made up: a late tick must apply each
        command when it arrived, not when the tick got round to it. A tick on time
        (``earliest_s == now_s``) receives at ``now_s``, so a run on a virtual clock does not
        depend on wall time."""
        out: list[tuple[float, int, float, float]] = []
        wall_now = time.time()
        bus_off = self.faults.bus_off(self.plant.t_s)
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return sorted(out)
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            if frame_kind(msg.arbitration_id, msg.is_extended_id) in (
                    cc.FrameKind.STATUS, cc.FrameKind.STATUS_WHEEL, cc.FrameKind.HEARTBEAT):
                continue  # our own frames looped back (udp_multicast)
            if bus_off:
                continue  # nothing crosses a bus that is off
            age_s = min(max(wall_now - msg.timestamp, 0.0), now_s - earliest_s) \
                if msg.timestamp else 0.0
            rx_s = now_s - age_s
            frame = self.validator.accept(msg.arbitration_id, msg.data, rx_s, now_s,
                                          is_extended_id=msg.is_extended_id)
            if frame is None or frame.node not in self.settings.nodes:
                continue
            w = self.settings.nodes.index(frame.node)
            if self.faults.command_dropped(w, self.plant.t_s):
                continue
            cmd = frame.value
            assert isinstance(cmd, cc.EmaCommand)
            out.append((rx_s, w, cmd.current_setpoint_a if cmd.mode is cc.EmaMode.CURRENT
                        else -1.0 if cmd.mode is cc.EmaMode.RELEASE else 0.0, cmd.validity_s))

    def _step_ticks(self, pending: list[tuple[float, int, float, float]], due_s: list[float],
                    airborne: bool) -> None:
        """Step the plant one tick for each time in ``due_s`` (the ticks made up late, then
        this one), each with the commands of ``pending`` that had arrived by then and the
        EMA's own timeout: a stalled emulator must not hold a command longer than a real EMA
        would (it used to, for up to MAX_CATCH_UP_TICKS ticks). Every command in ``pending``
        arrived by the last time (receive times are never later than now)."""
        dt_plant = 1.0 / self.scenario.plant.plant_rate_hz
        for t_s in due_s:
            while pending and pending[0][0] <= t_s:
                rx, w, current, validity_s = pending.pop(0)
                self.commands[w], self.command_rx_s[w] = current, rx
                self.command_validity_s[w] = validity_s
            if airborne:
                continue
            currents = self._ema_currents(t_s)
            for _ in range(self.n_sub):
                self.plant.step(currents, dt_plant)

    def _ema_currents(self, t_s: float) -> list[float]:
        """What each EMA drives at time ``t_s``: its last command, or its own RELEASE when
        that command is older than ``command_timeout_s`` or than the validity it carries
        (EmaState.SAFE), or says release."""
        timeout_s = self.settings.command_timeout_s
        currents = []
        for w, (c, rx, validity_s) in enumerate(zip(self.commands, self.command_rx_s,
                                                     self.command_validity_s, strict=True)):
            limit_s = min(timeout_s, validity_s) if validity_s > 0.0 else timeout_s
            timed_out = t_s - rx > limit_s
            if timed_out and rx > -math.inf:
                self.timeout_release_ticks += 1
            currents.append(self.plant.release_current_a(w) if timed_out or c < 0.0 else c)
        return self.faults.currents(self.plant, currents, self.plant.t_s)

    def _send_can(self, arbitration_id: int, data: bytes, *, error_frame: bool = False) -> None:
        # A full TX queue drops a status frame; the service's staleness check sees it.
        with contextlib.suppress(can.CanError):
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                      is_extended_id=error_frame, is_error_frame=error_frame),
                          timeout=0.001)

    # --- the loop ------------------------------------------------------------------------
    def run(self, progress: Callable[[float, float], None] | None = None,
            on_tick: Callable[[], None] | None = None) -> EmulatorResult:
        """Land once in real time on the calling thread (SCHED_FIFO while it runs, if set),
        with no garbage collection in this process meanwhile (``collection_paused``)."""
        priority = self.settings.sched_fifo_priority
        set_thread_fifo(priority)
        try:
            with collection_paused():
                return run_in_real_time(self.steps(progress, on_tick), self.clock_s)
        finally:
            restore_thread_scheduling(priority)

    def steps(self, progress: Callable[[float, float], None] | None = None,
              on_tick: Callable[[], None] | None = None
              ) -> Generator[float, None, EmulatorResult]:
        """The landing as a generator: each resumption runs one tick and yields the time [s, on
        ``clock_s``] the next is due; it returns the result. ``run`` sleeps in between; a
        lockstep run moves a virtual clock (``service.harness.in_process``). ``progress(t_s,
        speed_mps)`` once per plant second; ``on_tick()`` after every tick."""
        s, p = self.settings, self.scenario.plant
        period = 1.0 / s.rate_hz
        start = self._start_s = self.clock_s()
        tick = late = 0
        trace = _Trace()
        onset_index: int | None = None
        stop_t_s: float | None = None
        next_progress = 1.0
        while True:
            now = self.clock_s()
            # Physics does not wait: a late tick is made up by stepping the plant for every
            # period missed (up to MAX_CATCH_UP_TICKS), so plant time stays on wall time.
            steps = min(max(int((now - start) / period) + 1 - tick, 1), MAX_CATCH_UP_TICKS)
            late += steps - 1
            mission_s = now - start - s.pre_roll_s  # < 0: still in the air
            airborne = mission_s < 0.0
            due_s = [start + (tick + k) * period for k in range(steps - 1)] + [now]
            self._step_ticks(self._drain_commands(now, due_s[0]), due_s, airborne)
            tick += steps - 1
            self._answer_requests(now)
            self._publish(tick, airborne)
            pl = self.plant
            trace.append(pl)
            if onset_index is None and pl.t_s >= p.initial.brake_onset_s and not airborne:
                onset_index = len(trace.t_s) - 1
            if onset_index is not None and stop_t_s is None and pl.speed_mps <= STOP_SPEED_MPS:
                stop_t_s = pl.t_s
            if stop_t_s is not None and pl.t_s - stop_t_s >= s.post_stop_s:
                break
            if pl.t_s >= self.scenario.max_time_s:
                break
            if progress is not None and pl.t_s >= next_progress:
                progress(pl.t_s, pl.speed_mps)
                next_progress += 1.0
            if on_tick is not None:
                on_tick()
            tick += 1
            yield start + tick * period
        return self._result(trace, onset_index, late, tick)

    def autopilot_clock_s(self, t_s: float) -> float:
        """The autopilot's clock [s] at ``t_s`` on ``clock_s``: ``autopilot_clock_offset_s``
        at the start, running ``1 + autopilot_clock_drift_ppm`` times as fast."""
        sp = self.scenario.plant.sensors
        return sp.autopilot_clock_offset_s + self._clock_rate * (t_s - self._start_s)

    def _answer_requests(self, now_s: float) -> None:
        """Every request waiting on the link, answered as an autopilot would.

        MAV_CMD_SET_MESSAGE_INTERVAL: the stream at the lower of the scenario's rate and the
        one asked for (the autopilot's default for interval 0), ACCEPTED; DENIED for a stream
        it refuses or asked to stop (-1), UNSUPPORTED for a message it does not send.

        TIMESYNC (``tc1`` 0): stamped with the autopilot's clock once it has crossed the link
        (``link_latency_s`` plus 0..``link_jitter_s``), and the answer sent when it has crossed
        back; answers due go out first."""
        sp = self.scenario.plant.sensors
        while self._timesync_out and self._timesync_out[0][0] <= now_s:
            self._send_mav(self._timesync_out.popleft()[1])
        with contextlib.suppress(OSError):
            for msg in self.mav.poll(0.0):
                try:
                    parsed = mc.parse_message(msg)
                except ProtocolError:
                    continue
                if isinstance(parsed, mc.TimeSync):
                    if parsed.is_request:
                        there_s = now_s + sp.link_latency_s + sp.link_jitter_s * \
                            self._link_rng.random()
                        back_s = there_s + sp.link_latency_s + sp.link_jitter_s * \
                            self._link_rng.random()
                        tc1 = max(1, round(self.autopilot_clock_s(there_s) * 1e9))
                        self._timesync_out.append((back_s, mc.build_timesync(tc1,
                                                                             parsed.ts1_ns)))
                        self.timesync_answers += 1
                    continue
                if not isinstance(parsed, mc.MessageIntervalRequest) or not (
                        parsed.target_system in (0, self.mav.endpoint.source_system)
                        and parsed.target_component in (0, self.mav.endpoint.source_component)):
                    continue
                self.interval_requests += 1
                self._send_mav(mc.build_command_ack(
                    mc.MAV_CMD_SET_MESSAGE_INTERVAL, self._grant(parsed),
                    msg.get_srcSystem(), msg.get_srcComponent()))

    def _grant(self, request: mc.MessageIntervalRequest) -> mc.CommandResult:
        message_id = request.message_id
        if message_id in self.settings.refuse_streams or request.interval_us < 0:
            return mc.CommandResult.DENIED
        if message_id in FIXED_RATE_MESSAGES:
            return mc.CommandResult.ACCEPTED
        stream = STREAM_OF_MESSAGE.get(message_id)
        if stream is None or (stream == "wheel_speed" and self.sensors.can_wheel_speed):
            return mc.CommandResult.UNSUPPORTED  # an aircraft with its wheel speed on CAN
        self.granted_hz[message_id] = self.sensors.set_requested_rate(stream, request.rate_hz)
        return mc.CommandResult.ACCEPTED

    def _publish(self, tick: int, airborne: bool) -> None:
        pl, s = self.plant, self.settings
        faults = self.faults
        # The sampling clock: the plant's on the ground; in the air, where the plant stands
        # still at time 0, one that runs on to it.
        now_s = tick / s.rate_hz - s.pre_roll_s if airborne else pl.t_s
        frame = faults.sensor_frame(self.sensors.sample(pl, now_s), pl.t_s)
        # The sender clock counts ticks, in the air and on the ground alike, so every timestamp
        # (wheel distance, IMU, ground-speed measurement time) is on one clock: the autopilot's
        # (``autopilot_clock_s``, on the tick's schedule).
        tick_us = round(tick * 1e6 / s.rate_hz)
        offset_us = self.scenario.plant.sensors.autopilot_clock_offset_s * 1e6
        rate = self._clock_rate

        def sender_us(measured_s: float) -> int:
            """The sender clock [us] of a measurement taken at ``measured_s`` [s]."""
            return round(offset_us + rate * (tick_us + (measured_s - now_s) * 1e6))

        t_us = sender_us(now_s)

        for arb, data in faults.error_frames(pl.t_s):
            self._send_can(arb, data, error_frame=True)
        bus_off = faults.bus_off(pl.t_s)
        board_speed = frame.ema_wheel_speed_radps
        for w, node in enumerate(s.nodes if frame.ema_new else ()):
            status = cc.EmaStatus(
                motor_current_a=frame.motor_current_a[w], clamp_force_n=frame.clamp_force_n[w],
                motor_speed_radps=frame.motor_speed_radps[w],
                temperature_degc=40.0 if board_speed is None else None,
                wheel_speed_radps=None if board_speed is None else board_speed[w])
            try:
                frames = faults.status_frames(node, w, status, self.counters[w], pl.t_s)
            except ProtocolError:
                frames = []  # an unrepresentable reading is not sent: the service times out
            for arb, data in frames if not bus_off else ():
                self._send_can(arb, data)
            self.counters[w] = (self.counters[w] + 1) % cc.COUNTER_MODULO
        if tick % max(1, round(self.settings.rate_hz / 10)) == 0:
            for node in s.nodes if not bus_off else ():
                self._send_can(*cc.encode_heartbeat(node, cc.EmaHeartbeat(
                    cc.EmaState.OPERATIONAL, cc.EmaFault(0), self.heartbeat_seq)))
            self.heartbeat_seq = (self.heartbeat_seq + 1) % 256
            landed = mc.LandedState.IN_AIR if airborne else mc.LandedState.ON_GROUND
            self._send_mav(mc.build_extended_sys_state(landed))
            onset_s = self.scenario.plant.initial.brake_onset_s
            mode_id, demand, target = mode_at(self.brake_modes,
                                              pl.t_s - onset_s).command_fields()
            if airborne or pl.t_s < onset_s:
                demand = 0.0
            self._send_mav(mc.build_brake_command(mc.BrakeCommand(
                target_system=0, target_component=0, time_boot_ms=t_us // 1000,
                demand=demand, armed=True, brake_mode=mode_id, target=target)))
        # WHEEL_DISTANCE: each sample that has arrived, stamped with its measurement time.
        radius_m = self.scenario.plant.wheel.radius_m
        counts_per_rad = self.scenario.plant.sensors.encoder_counts_per_rev / (2.0 * math.pi)
        for sample in frame.wheel_samples:
            distances = faults.wheel_distances(
                [c / counts_per_rad * radius_m for c in sample.counts], pl.t_s)
            if distances is not None:
                sent_us = sender_us(sample.measured_at_s)
                self._send_mav(mc.build_wheel_distance(sent_us, distances)
                               if all(map(math.isfinite, distances))
                               else unchecked_wheel_distance(sent_us, distances))
        if frame.accel_measured_at_s is not None:
            accel = faults.accel_mps2(frame.accel_mps2, pl.t_s)
            accel_us = sender_us(frame.accel_measured_at_s)
            self._send_mav(mc.build_highres_imu(accel_us, accel) if math.isfinite(accel)
                           else unchecked_highres_imu(accel_us, accel))
        # Ground speed: measured on the plant's schedule, sent when its latency has passed.
        gs = frame.ground_speed
        if airborne and tick % max(1, round(self.settings.rate_hz / 10)) == 0:
            self._send_mav(mc.build_global_position_int(t_us // 1000, pl.speed_mps, 0.0))
        elif gs is not None and not airborne:
            lat_e7, lon_e7 = self._lat_lon_e7(gs.position_m)
            self._send_mav(mc.build_global_position_int(sender_us(gs.measured_at_s) // 1000,
                                                        gs.speed_mps, 0.0, lat_e7=lat_e7,
                                                        lon_e7=lon_e7))
        junk, flood = faults.mavlink_extra(pl.t_s)
        if junk:
            self._write_mav(junk)
        def release() -> Any:
            return mc.build_brake_command(mc.BrakeCommand(
                target_system=0, target_component=0, time_boot_ms=t_us // 1000, demand=0.0,
                armed=True))

        for data in faults.forged_commands(release, self.mav.endpoint.source_system,
                                           self.mav.endpoint.source_component, pl.t_s):
            self._write_mav(data)
        for _ in range(flood):
            self._send_mav(mc.build_heartbeat())

    def _lat_lon_e7(self, position_m: float) -> tuple[int, int]:
        """A GNSS fix ``position_m`` past the threshold on the scenario's runway, in degE7; (0,
        0), position unknown, without a runway."""
        axis = self.scenario.runway_axis
        if not axis.runway or not math.isfinite(position_m):
            return 0, 0
        lat, lon = axis.runway_position(position_m)
        return round(lat * 1e7), round(lon * 1e7)

    def _send_mav(self, msg: Any) -> None:
        """Pack and send one message through the fault injector's byte hook."""
        self._write_mav(self.faults.mavlink_bytes(self.mav.endpoint.pack(msg), self.plant.t_s))

    def _write_mav(self, data: bytes) -> None:
        # The emulator's link is written by this thread only, so the endpoint needs no lock.
        with contextlib.suppress(OSError):
            self.mav.conn.write(data)

    def _result(self, trace: _Trace, onset_index: int | None, late: int, ticks: int
                ) -> EmulatorResult:
        """The landing's metrics from the plant's truth (``service.core.metrics``, the
        simulator's definitions), from ``onset_index`` (the last sample if braking never
        started)."""
        t_s, speed_mps, position_m = (np.asarray(x) for x in (trace.t_s, trace.speed_mps,
                                                              trace.position_m))
        onset = len(t_s) - 1 if onset_index is None else onset_index
        ideal = ideal_stop(self.scenario.plant, float(t_s[onset]), float(position_m[onset]),
                           float(speed_mps[onset]))
        m = stop_and_lock_metrics(t_s, speed_mps, position_m, np.asarray(trace.slip), onset,
                                  self.settings.cutoff_speed_mps, ideal.distance_m,
                                  lock_slip(runway_optimal_slip(self.scenario.plant)))
        counts = self.validator.counts()
        return EmulatorResult(
            stopped=bool(m["stopped"]), stopping_distance_m=float(m["stopping_distance_m"]),
            stopping_time_s=float(m["stopping_time_s"]),
            ideal_stopping_distance_m=ideal.distance_m,
            braking_efficiency=float(m["braking_efficiency"]),
            max_slip_after_spin_up=float(m["max_slip"]),
            wheel_lock_time_s=float(m["wheel_lock_time_s"]),
            commands_accepted=counts.pop("accepted"), command_rejects=counts,
            late_ticks=late, ticks=ticks, timeout_release_ticks=self.timeout_release_ticks)


@dataclass
class _Trace:
    """The plant's truth after every tick (in the air too), for the landing's metrics."""

    t_s: list[float] = field(default_factory=list)
    speed_mps: list[float] = field(default_factory=list)
    position_m: list[float] = field(default_factory=list)
    slip: list[tuple[float, ...]] = field(default_factory=list)

    def append(self, plant: Plant) -> None:
        self.t_s.append(plant.t_s)
        self.speed_mps.append(plant.speed_mps)
        self.position_m.append(plant.position_m)
        self.slip.append(tuple(plant.slip))
