"""Asking the autopilot for the streams the service consumes, and watching what it delivers.

When the service first hears the autopilot (a message from component
``AUTOPILOT_COMPONENT_ID`` on the autopilot link), it sends MAV_CMD_SET_MESSAGE_INTERVAL (511)
for each message of ``[sensors]`` with a rate above 0, one request at a time (a COMMAND_ACK
does not say which message it answers), each repeated every ``request_retry_s`` until a
COMMAND_ACK comes. A refusal, and a stream that runs slower than asked once granted, are
said (an event, a STATUSTEXT and a status line: ``Events.say``), once each. So is the arming
floor: while a wheel would brake on a MAVLink wheel speed slower than ``min_wheel_speed_rate_hz``
the service refuses to arm (``validation.InputCheck``), and says why when that starts and ends.

The receive thread only records (``heard``); the control thread decides and sends
(``service``), so every event comes from one thread.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from protocols import mavlink_codec as mc
from protocols.generated import uavbrake as dialect
from service.config import SensorsConfig
from service.daemon.validation import CheckedInputs
from service.runtime.transports import MavlinkLink

AUTOPILOT_COMPONENT_ID = 1
"""MAV_COMP_ID_AUTOPILOT1: the component whose streams are asked for (ArduPilot's and PX4's)."""
RATE_WINDOW_S = 1.0
"""A granted stream's rate is judged over this long [s], starting this long after the grant."""
REFUSAL_HOLD_S = 0.1
"""Arming refused for the wheel speed's rate is said once it has held this long [s], so that
the first messages of a stream (too few to measure its rate) say nothing."""
SLOW_FRACTION = 0.8
"""A granted stream arriving at less than this share of the rate asked is slower than asked
[-]: room for a message lost now and then and for timing jitter."""
MESSAGE_IDS = {"WHEEL_DISTANCE": 9000, "GLOBAL_POSITION_INT": 33, "HIGHRES_IMU": 105,
               "SCALED_IMU": 26, "EXTENDED_SYS_STATE": 245}
"""The messages that can be asked for, by name: their MAVLink ids."""

Say = Callable[[int, str, str], None]
"""(MAV_SEVERITY, text, source): an event."""


@dataclass
class StreamRequest:
    """One message asked for, and what came of it."""

    name: str
    message_id: int
    rate_hz: float
    """Asked for [Hz]."""
    result: mc.CommandResult | int | None = None
    """The COMMAND_ACK's MAV_RESULT; None until one came."""
    sends: int = 0
    """SET_MESSAGE_INTERVAL sent so far (the first and its retries)."""
    last_sent_s: float = -math.inf
    granted_s: float | None = None
    """When the ACCEPTED came [s]."""
    measured_hz: float | None = None
    """The rate it arrived at over the ``RATE_WINDOW_S`` after the grant's [Hz]."""
    arrivals_s: deque[float] = field(default_factory=deque)
    """Receive times [s] (appended by the receive thread)."""


def requested_streams(cfg: SensorsConfig) -> list[StreamRequest]:
    """The streams ``cfg`` asks for: each message with a rate above 0 (WHEEL_DISTANCE only
    when the MAVLink wheel speed is a source)."""
    wanted = [("WHEEL_DISTANCE", cfg.wheel_speed_rate_hz if "mavlink" in
               cfg.wheel_speed_sources else 0.0),
              ("GLOBAL_POSITION_INT", cfg.ground_speed_rate_hz),
              (cfg.accel_message, cfg.accel_rate_hz),
              ("EXTENDED_SYS_STATE", cfg.landed_state_rate_hz)]
    return [StreamRequest(name, MESSAGE_IDS[name], rate) for name, rate in wanted if rate > 0]


class StreamMonitor:
    """The requests of one service and what the autopilot made of them."""

    def __init__(self, cfg: SensorsConfig, link: MavlinkLink, say: Say) -> None:
        self.cfg = cfg
        self.link = link
        self.say = say
        self.streams = requested_streams(cfg)
        self._by_id = {s.message_id: s for s in self.streams}
        self.target: tuple[int, int] | None = None
        """(system, component) of the autopilot, once heard (set by the receive thread)."""
        self._acks: deque[mc.CommandAck] = deque()
        self._pending = 0
        """Index in ``streams`` of the request waiting for its COMMAND_ACK."""
        self._refused_since_s: float | None = None
        """Since when arming is refused for the wheel speed's rate [s]."""
        self._refusal_said = False

    # --- the receive thread --------------------------------------------------------------
    def heard(self, msg: Any, now_s: float) -> None:
        """A message on the autopilot link, received at ``now_s`` [s]."""
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            return
        if self.target is None:
            self.target = (msg.get_srcSystem(), msg.get_srcComponent())
        stream = self._by_id.get(msg.get_msgId())
        if stream is not None:
            stream.arrivals_s.append(now_s)
            while stream.arrivals_s[0] < now_s - 2.0 * RATE_WINDOW_S:
                stream.arrivals_s.popleft()
        if msg.get_type() == "COMMAND_ACK":
            ack = mc.parse_command_ack(msg)
            if ack.command == mc.MAV_CMD_SET_MESSAGE_INTERVAL:
                self._acks.append(ack)

    # --- the control thread ---------------------------------------------------------------
    def service(self, now_s: float, checked: CheckedInputs) -> None:
        """Take the acknowledgements in, send or repeat the pending request, judge the
        granted rates, and say when arming is refused for the wheel speed's rate."""
        self._arming(checked, now_s)
        if self.target is None:
            return
        while self._acks:
            self._answered(self._acks.popleft(), now_s)
        if self._pending < len(self.streams):
            stream = self.streams[self._pending]
            if now_s - stream.last_sent_s >= self.cfg.request_retry_s:
                self.link.send(mc.build_set_message_interval(
                    *self.target, stream.message_id, mc.interval_us(stream.rate_hz),
                    stream.sends))
                stream.sends += 1
                stream.last_sent_s = now_s
        for stream in self.streams:
            if stream.granted_s is not None and stream.measured_hz is None and \
                    now_s - stream.granted_s >= 2.0 * RATE_WINDOW_S:
                self._judge(stream, now_s)

    def _answered(self, ack: mc.CommandAck, now_s: float) -> None:
        if self._pending >= len(self.streams):
            return  # a late duplicate
        stream = self.streams[self._pending]
        if stream.sends == 0:
            return  # an answer to someone else's request
        stream.result = ack.result
        self._pending += 1
        if ack.result == mc.CommandResult.ACCEPTED:
            stream.granted_s = now_s
            return
        result = ack.result.name if isinstance(ack.result, mc.CommandResult) \
            else str(ack.result)
        self.say(dialect.MAV_SEVERITY_WARNING,
                 f"stream {stream.name} refused ({result}): asked {stream.rate_hz:g} Hz of "
                 f"autopilot {self.target}, MAV_CMD_SET_MESSAGE_INTERVAL", "streams")

    def _judge(self, stream: StreamRequest, now_s: float) -> None:
        """The rate over ``RATE_WINDOW_S`` ending now; slower than asked is said."""
        # The receive thread appends to arrivals_s: copied at once (deque.copy runs in C,
        # under the GIL), not iterated while it may grow ("deque mutated during iteration"
        # crashed a vcan landing).
        window = [t for t in stream.arrivals_s.copy() if t >= now_s - RATE_WINDOW_S]
        stream.measured_hz = len(window) / RATE_WINDOW_S
        if stream.measured_hz < SLOW_FRACTION * stream.rate_hz:
            self.say(dialect.MAV_SEVERITY_WARNING,
                     f"stream {stream.name} at {stream.measured_hz:.0f} Hz, asked "
                     f"{stream.rate_hz:g} Hz: the autopilot granted less (its stream-rate "
                     f"limit; docs/integration.md)", "streams")

    def _arming(self, checked: CheckedInputs, now_s: float) -> None:
        floor = self.cfg.min_wheel_speed_rate_hz
        refused = checked.rate_refused or checked.age_refused
        if not refused:
            self._refused_since_s = None
        elif self._refused_since_s is None:
            self._refused_since_s = now_s
        held = self._refused_since_s is not None and \
            now_s - self._refused_since_s >= REFUSAL_HOLD_S
        if held and not self._refusal_said:
            self._refusal_said = True
            if checked.rate_refused:
                self.say(dialect.MAV_SEVERITY_ERROR,
                         f"arming refused: wheel speed {checked.mavlink_wheel_rate_hz:.0f} Hz < "
                         f"{floor:g} Hz floor (MAVLink WHEEL_DISTANCE; [sensors] "
                         f"min_wheel_speed_rate_hz); brakes released, STANDBY", "streams")
            else:
                self.say(dialect.MAV_SEVERITY_ERROR,
                         f"arming refused: wheel speed "
                         f"{checked.mavlink_wheel_arrival_age_s * 1e3:.1f} ms old on arrival > "
                         f"{self.cfg.max_wheel_speed_arrival_age_s * 1e3:g} ms (MAVLink "
                         f"WHEEL_DISTANCE at {checked.mavlink_wheel_rate_hz:.0f} Hz; [sensors] "
                         f"max_wheel_speed_arrival_age_s); brakes released, STANDBY", "streams")
        elif not refused and self._refusal_said:
            self._refusal_said = False
            self.say(dialect.MAV_SEVERITY_INFO,
                     f"arming allowed: wheel speed {checked.mavlink_wheel_rate_hz:.0f} Hz, "
                     f"floor {floor:g} Hz", "streams")

    def summary(self) -> str:
        """Each stream: asked, result, measured (for the log's last events)."""
        parts = []
        for s in self.streams:
            result = "none" if s.result is None else (
                s.result.name if isinstance(s.result, mc.CommandResult) else str(s.result))
            measured = "" if s.measured_hz is None else f" measured={s.measured_hz:.0f}Hz"
            parts.append(f"{s.name} asked={s.rate_hz:g}Hz sends={s.sends} result={result}"
                         f"{measured}")
        return "; ".join(parts) or "none asked"
