"""MAVLink TIMESYNC with the autopilot: the autopilot's clock measured against the service's
(``service.core.clock_sync``), so that every timestamped sample has an age since its
measurement (docs/integration.md "Sample ages").

As ArduPilot and PX4 implement it (https://mavlink.io/en/services/timesync.html): a request
carries ``tc1 = 0`` and ``ts1`` the requester's clock [ns]; the answer mirrors ``ts1`` and puts
its own clock in ``tc1``. The service asks at ``[timesync] rate_hz`` once the autopilot is heard,
and answers the autopilot's own requests from its monotonic clock.

The receive thread records answers and answers requests (``heard``); the control thread sends
the requests, runs the filter, publishes the estimate into ``Inputs.clock`` (one immutable
object, replaced whole) and says what happens (``service``), so every event comes from one
thread.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from protocols import mavlink_codec as mc
from protocols.generated import uavbrake as dialect
from service.config import TimeSyncConfig
from service.core.clock_sync import ClockEstimate, ClockSync, SampleResult
from service.daemon.inputs import Inputs, age_in_use
from service.daemon.streams import AUTOPILOT_COMPONENT_ID, Say
from service.daemon.validation import InputAges
from service.runtime.transports import MavlinkLink

PENDING_REQUESTS = 16
"""Requests remembered for their answer [-]: at 5 Hz, 3.2 s (an answer later than
``clock_sync.MAX_RTT_S`` is not used anyway)."""


STARTUP_REQUESTS = 10
"""The first TIMESYNC requests after a start ... [-]"""
STARTUP_PERIOD_S = 0.02
"""... go out this often [s]: ten round trips in 0.2 s for the offset filter to choose from."""

class TimeSyncClient:
    """TIMESYNC on the autopilot link ``link``; the estimate goes to ``inputs.clock``."""

    def __init__(self, cfg: TimeSyncConfig, link: MavlinkLink, inputs: Inputs,
                 say: Say) -> None:
        self.cfg = cfg
        self.link = link
        self.inputs = inputs
        self.say = say
        self.sync = ClockSync()
        self._sent_ns: deque[int] = deque(maxlen=PENDING_REQUESTS)
        """``ts1`` of the recent requests (the control thread appends, the receive thread
        looks up: a deque's append and ``in`` each run under the GIL)."""
        self._answers: deque[tuple[int, int, float]] = deque()
        """(ts1 [ns], tc1 [ns], received [s]) of answers to our requests (receive thread in,
        control thread out)."""
        self.heard_s: float | None = None
        """When the autopilot was first heard [s] (receive thread)."""
        self.requests = 0
        self.answers = 0
        self.answered_requests = 0
        """The autopilot's own requests answered."""
        self._next_request_s = -math.inf
        self._last_answer_s: float | None = None
        self._silence_said = False

    # --- the receive thread --------------------------------------------------------------
    def heard(self, msg: Any, now_s: float) -> None:
        """A message from the autopilot link received at ``now_s`` [s]."""
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            return
        if self.heard_s is None:
            self.heard_s = now_s
        if msg.get_type() != "TIMESYNC":
            return
        parsed = mc.parse_message(msg)  # ProtocolError on a negative stamp
        assert isinstance(parsed, mc.TimeSync)
        if parsed.is_request:
            self.link.send(mc.build_timesync(_ns(now_s), parsed.ts1_ns))
            self.answered_requests += 1
        elif parsed.ts1_ns in self._sent_ns:
            self._answers.append((parsed.ts1_ns, parsed.tc1_ns, now_s))

    # --- the control thread ---------------------------------------------------------------
    def service(self, now_s: float) -> None:
        """Send the request due, take the answers in, publish the estimate, and say a silent
        autopilot and a clock that jumped."""
        cfg = self.cfg
        if cfg.rate_hz <= 0.0 or self.heard_s is None:
            return
        if now_s >= self._next_request_s:
            ts1 = _ns(now_s)
            self._sent_ns.append(ts1)
            self.link.send(mc.build_timesync(0, ts1))
            # A microsecond early counts as due: loop times carry rounding errors. The first
            # ones go out faster: after a start, a standby's takeover above all, the arming
            # floor on the samples' age waits for an offset from a short round trip (at 5 Hz
            # alone a takeover was refused for 0.25 s on ages 8 ms off).
            self.requests += 1
            period_s = STARTUP_PERIOD_S if self.requests < STARTUP_REQUESTS \
                else 1.0 / cfg.rate_hz
            self._next_request_s = now_s + min(period_s, 1.0 / cfg.rate_hz) - 1e-6
        while self._answers:
            ts1, tc1, received_s = self._answers.popleft()
            self._take(ts1 * 1e-9, tc1 * 1e-9, received_s)
        since_s = self._last_answer_s if self._last_answer_s is not None else self.heard_s
        if not self._silence_said and now_s - since_s >= cfg.answer_timeout_s:
            self._silence_said = True
            self.inputs.clock_silent = True
            self.say(dialect.MAV_SEVERITY_WARNING,
                     f"no TIMESYNC answer in {cfg.answer_timeout_s:g} s: sample ages "
                     f"taken as {cfg.unsynced_age_s * 1e3:g} ms ([timesync] unsynced_age_s)",
                     "timesync")

    def _take(self, sent_s: float, remote_s: float, received_s: float) -> None:
        result = self.sync.add(sent_s, remote_s, received_s)
        if result is SampleResult.REJECTED:
            return
        self.answers += 1
        if self._silence_said:
            self._silence_said = False
            self.inputs.clock_silent = False
            self.say(dialect.MAV_SEVERITY_INFO,
                     f"TIMESYNC answered: round trip {(received_s - sent_s) * 1e3:.1f} ms",
                     "timesync")
        self._last_answer_s = received_s
        if result is SampleResult.RESTARTED:
            self.say(dialect.MAV_SEVERITY_WARNING,
                     "autopilot clock jumped (a reboot?): TIMESYNC starts again", "timesync")
        self.inputs.clock = self.sync.estimate

    def sample_ages(self, ages: InputAges) -> tuple[float, float, float]:
        """The ages the loop takes [s] of its last WHEEL_DISTANCE, ground-speed and
        acceleration samples: measured (plus ``stamp_delay_s``) where TIMESYNC placed them,
        ``unsynced_age_s`` where it could not, NaN where none was received."""
        cfg = self.cfg
        return tuple(  # type: ignore[return-value]
            math.nan if math.isinf(received_s) else
            age_in_use(measured_s, cfg.stamp_delay_s, cfg.unsynced_age_s)
            for measured_s, received_s in zip(ages.measured_s, (
                ages.wheel_speed_s, ages.ground_speed_s, ages.accel_s), strict=True))

    def status_fields(self, now_s: float, sample_ages_s: tuple[float, float, float]
                      ) -> tuple[int, int, float]:
        """BRAKE_STATUS's (clock_offset [us], timesync_rtt [us], sample_age_max [s])."""
        finite = [a for a in sample_ages_s if math.isfinite(a)]
        age_max = max(finite) if finite else math.nan
        est = self.inputs.clock
        if est is None:
            return 0, 0, age_max
        return round(est.offset_at(now_s) * 1e6), max(1, round(est.rtt_s * 1e6)), age_max

    def record(self, t_s: float, now_s: float) -> dict[str, Any]:
        """The 1 Hz clock record (``protocols/clock_schema.json``) at ``t_s`` [s since the
        start], local time ``now_s`` [s]."""
        est: ClockEstimate | None = self.sync.estimate
        return {"t_s": t_s, "synced": est is not None,
                "offset_s": est.offset_at(now_s) if est else None,
                "offset_bound_s": est.bound_at(now_s) if est else None,
                "drift_ppm": est.drift * 1e6 if est else None,
                "drift_bound_ppm": est.drift_bound * 1e6 if est else None,
                "rtt_s": est.rtt_s if est else None,
                "samples": est.samples if est else 0, "requests": self.requests,
                "answers": self.answers, "rejected": self.sync.rejected,
                "restarts": self.sync.restarts, "answered_requests": self.answered_requests}

    def summary(self) -> str:
        """For the log's last events."""
        est = self.sync.estimate
        if est is None:
            return f"requests={self.requests} answers=0"
        return (f"requests={self.requests} answers={self.answers} rtt={est.rtt_s * 1e3:.2f}ms "
                f"drift={est.drift * 1e6:.1f}ppm restarts={self.sync.restarts}")


def _ns(t_s: float) -> int:
    """A local time [s] as TIMESYNC's nanoseconds (never 0: that marks a request)."""
    return max(1, round(t_s * 1e9))
