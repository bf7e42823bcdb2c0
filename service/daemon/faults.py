"""Fault and mode-change reporting: each fault is raised (an event with STATUSTEXT, counted)
once when it appears and cleared after ``FAULT_HOLD_S`` without it; a link's signing mismatch
(``SigningMismatchReporter``) when every message on it failed signing for
``SIGNING_MISMATCH_S``, cleared by the first correctly signed one; each wheel's mode change is
an event. Time comes in as arguments; what is said goes to a ``Say`` (``Events.say``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from protocols import mavlink_codec as mc
from protocols.generated import uavbrake as dialect
from service.core.brake_modes import MAX_MODE, BrakeMode, BrakeModeKind, ModeGovernor
from service.core.modes import Mode
from service.core.pipeline import WheelOutput
from service.daemon.counters import Counters
from service.daemon.inputs import Inputs
from service.runtime.transports import MavlinkLink

FAULT_HOLD_S = 1.0
"""A fault is reported once when it appears and as cleared after this long without it [s]:
a flapping input cannot flood the log or the ground station (at most one event per second)."""
MAVLINK_REJECTS = "MAVLINK_REJECTS"
"""Name of the fault reported when a link drops frames (bad CRC, garbage, bad signature...);
BRAKE_STATUS has no bit for it, so it is an event and a counter only."""
HELD_BITS = (mc.BrakeFault.CAN_REJECTS, mc.BrakeFault.CAN_BUS_ERROR)
_NAMED_BITS = tuple((int(bit), bit.name) for bit in mc.BrakeFault if bit.name)
"""(bit, name) of every fault bit: iterating the Flag costs about 18 us a loop."""
_HELD = tuple((int(bit), str(bit.name)) for bit in HELD_BITS)
"""Faults seen in counters, not in one loop's inputs: their bit stays up while they are raised."""

SIGNING_MISMATCH_S = 1.0
"""A link has a signing mismatch once every message it delivered failed signing (unsigned, or
a bad signature) for this long, with no correctly signed one in between [s]: long enough that
one stray or forged frame raises nothing, short enough to be named before anyone looks
elsewhere (the autopilot streams at 10 Hz or more)."""
LINK_ROLES = ("autopilot", "gcs")
"""What each of the service's links is, in ``make_links`` order: ``[mavlink] connection``,
then ``gcs_connection``."""

_MISMATCH_BIT = int(mc.BrakeFault.MAVLINK_SIGNING_MISMATCH)

Say = Callable[[int, str, str], None]
"""(MAV_SEVERITY, text, source): an event."""


class CanHealth(Protocol):
    """What the fault report reads of the CAN side (``EmaBus``)."""

    bus_off: bool

    def rejects(self) -> int: ...

    def errors(self) -> int: ...

    def describe_errors(self) -> str: ...


def mavlink_rejects(links: Sequence[MavlinkLink], implausible: int) -> int:
    """Every MAVLink frame dropped so far on ``links`` (bad CRC, garbage bytes, unsigned or
    badly signed, malformed, parser errors), plus the ``implausible`` messages."""
    return implausible + sum(
        c.bad_crc + c.garbage_bytes + c.unsigned_rejected + c.bad_signature + c.malformed
        + c.parser_errors for c in (link.endpoint.counters for link in links))


class FaultReporter:
    """Raises and clears faults by name (``mc.BrakeFault`` names and ``MAVLINK_REJECTS``)."""

    def __init__(self, say: Say, counters: Counters) -> None:
        self.say = say
        self.counters = counters
        self._seen_s: dict[str, float] = {}
        """Raised faults, by name: when each was last present [s]."""
        self._rejects_seen = (0, 0)
        self._can_errors_seen = 0

    def report(self, faults: int, now_s: float, can: CanHealth, mavlink_rejects: int) -> int:
        """Raise each fault of ``faults`` (BRAKE_STATUS bits) when it appears, and clear it
        after ``FAULT_HOLD_S`` without it. CAN and MAVLink rejects (``mavlink_rejects``, so far)
        count as present in a loop in which they grew, CAN bus errors in a loop with a new error
        frame or refused send, or while the bus is off. Returns ``faults`` with the
        ``HELD_BITS`` that are raised."""
        can_rejects = can.rejects()
        for name in self._present(faults, can, can_rejects, mavlink_rejects):
            if name not in self._seen_s:
                onsets = self.counters.fault_onsets
                onsets[name] = onsets.get(name, 0) + 1
                detail = (can.describe_errors() if name == mc.BrakeFault.CAN_BUS_ERROR.name
                          else f"can {can_rejects} mavlink {mavlink_rejects} rejects")
                self.say(dialect.MAV_SEVERITY_WARNING, f"fault {name} ({detail})", "fault")
            self._seen_s[name] = now_s
        for name, seen_s in list(self._seen_s.items()):
            if now_s - seen_s > FAULT_HOLD_S:
                del self._seen_s[name]
                self.say(dialect.MAV_SEVERITY_INFO, f"fault {name} cleared", "fault")
        self._rejects_seen = (can_rejects, mavlink_rejects)
        for held, name in _HELD:
            if name in self._seen_s:
                faults |= held
        return faults

    def _present(self, faults: int, can: CanHealth, can_rejects: int,
                 mavlink_rejects: int) -> list[str]:
        """The names of the faults present in this loop (and the CAN error count, noted for
        the next)."""
        present = [name for bit, name in _NAMED_BITS if faults & bit] if faults else []
        if can_rejects > self._rejects_seen[0]:
            present.append(mc.BrakeFault.CAN_REJECTS.name)
        if mavlink_rejects > self._rejects_seen[1]:
            present.append(MAVLINK_REJECTS)
        can_errors = can.errors()
        if can_errors > self._can_errors_seen or can.bus_off:
            present.append(mc.BrakeFault.CAN_BUS_ERROR.name)
        self._can_errors_seen = can_errors
        return present


class ModeReporter:
    """Says each wheel's mode change (to FAULT as a warning) and counts the loops with one."""

    def __init__(self, n_wheels: int, say: Say, counters: Counters) -> None:
        self.say = say
        self.counters = counters
        self._modes: list[str] = [Mode.STANDBY] * n_wheels
        self._brake_mode = MAX_MODE
        self._limit_said = False
        self._rto = (False, False)
        self._overrun_said = False
        self._position_lost_said = False
        self._refusal_said = False

    def report_brake_mode(self, mode: BrakeMode, governor: ModeGovernor,
                          refused: bool = False) -> None:
        """Says a change of the brake mode in force, once per mode engaged, at WARNING, that
        the anti-skid limits it (``ModeGovernor.limited``: the runway cannot give it), and
        once a refused ``stop-at`` (``refused``: no runway threshold configured)."""
        if refused and not self._refusal_said:
            self.say(dialect.MAV_SEVERITY_WARNING,
                     "stop-at refused: no runway threshold ([modes] threshold_lat_deg, "
                     f"threshold_lon_deg; BRK_THR_LAT, BRK_THR_LON): brake mode stays {mode}",
                     "service")
        self._refusal_said = refused
        if not mode.same_as(self._brake_mode):
            self.say(dialect.MAV_SEVERITY_INFO, f"brake mode {self._brake_mode} -> {mode}",
                     "service")
            self._brake_mode = mode
            self._limit_said = self._overrun_said = False
        rto = (governor.rto_armed, governor.rto_triggered)
        if rto != self._rto:
            if governor.rto_triggered:
                self.say(dialect.MAV_SEVERITY_WARNING, "RTO: reject, maximum braking", "service")
            elif rto[0] != self._rto[0]:
                self.say(dialect.MAV_SEVERITY_INFO, f"RTO {'armed' if rto[0] else 'disarmed'}",
                         "service")
            self._rto = rto
        if mode.kind == BrakeModeKind.STOP_AT:
            self._report_stop_at(mode, governor)
        if governor.limited and not self._limit_said:
            achieved = governor.decel_mps2
            self.say(dialect.MAV_SEVERITY_WARNING,
                     f"brake mode {mode} limited by the anti-skid at {achieved:.1f} m/s^2: "
                     f"the runway gives less than the mode asks", "service")
            self._limit_said = True

    def _report_stop_at(self, mode: BrakeMode, governor: ModeGovernor) -> None:
        """``stop-at``: once per mode, at WARNING, a point the runway cannot stop the aircraft
        at (from the first braking loop: by the plan's friction), and a lost position."""
        overrun = governor.overrun_m > 0.0 and governor.planning_decel_mps2 > 0.0
        if overrun and not self._overrun_said:
            basis = ("the controller's friction estimate" if governor.planned_from_estimate
                     else "the planning friction (BRK_PLAN_FRIC; no estimate yet)")
            self.say(dialect.MAV_SEVERITY_WARNING,
                     f"{mode}: stop {governor.overrun_m:.0f} m beyond it at "
                     f"{governor.planning_decel_mps2:.1f} m/s^2, {basis}: braking at the limit",
                     "service")
            self._overrun_said = True
        if governor.position_lost and not self._position_lost_said:
            self.say(dialect.MAV_SEVERITY_WARNING,
                     f"{mode}: no GNSS position: decel at the last target", "service")
        self._position_lost_said = governor.position_lost

    def report(self, outputs: Sequence[WheelOutput], faults: int) -> None:
        """This loop's ``outputs``; ``faults``: the input fault bits the event names."""
        modes = [o.mode for o in outputs]
        if modes == self._modes:
            return
        self.counters.transitions += 1
        for w, (old, new) in enumerate(zip(self._modes, modes, strict=True)):
            if old != new:
                severity = (dialect.MAV_SEVERITY_WARNING if new == Mode.FAULT
                            else dialect.MAV_SEVERITY_INFO)
                self.say(severity, f"wheel {w}: {old} -> {new} faults 0x{faults:x}", "service")
        self._modes = modes


@dataclass(slots=True)
class _SigningTally:
    """One link's signing counts, taken from its endpoint's counters."""

    signed: int = 0
    """Correctly signed messages."""
    unsigned: int = 0
    bad_signature: int = 0
    stale_timestamp: int = 0
    """Of ``bad_signature``: our key, but an old or replayed timestamp."""

    @classmethod
    def of(cls, c: mc.MavlinkCounters) -> _SigningTally:
        return cls(c.signed_accepted, c.unsigned_rejected, c.bad_signature, c.stale_timestamp)

    def failed(self) -> int:
        return self.unsigned + self.bad_signature

    def minus(self, other: _SigningTally) -> _SigningTally:
        return _SigningTally(self.signed - other.signed, self.unsigned - other.unsigned,
                             self.bad_signature - other.bad_signature,
                             self.stale_timestamp - other.stale_timestamp)


@dataclass(slots=True)
class _LinkSigning:
    """The mismatch state of one signed link."""

    role: str
    """``LINK_ROLES``"""
    link: MavlinkLink
    seen: _SigningTally
    """The counts at the last look (updated in place)."""
    failing_since_s: float | None = None
    """When the first failure after the last correctly signed message was seen [s]."""
    at_first_failure: _SigningTally | None = None
    """The counts just before it."""
    raised_s: float | None = None
    """When the mismatch was raised [s]; None while it is not."""


class SigningMismatchReporter:
    """Names a signing-key mismatch per signed link: ``MAVLINK_SIGNING_MISMATCH``, raised when
    a link has delivered messages for ``SIGNING_MISMATCH_S`` and every one of them failed
    signing (the text counts the unsigned and the badly signed ones apart and says what to
    check), and cleared as soon as a correctly signed message arrives on it. While it holds on
    the autopilot link, ``inputs.arm_refused`` is set: the service does not arm (STANDBY, the
    brakes released). On the gcs link it is reported only: a ground station without the key
    must never keep the aircraft from braking. Each raise counts in
    ``counters.fault_onsets``."""

    NAME = mc.BrakeFault.MAVLINK_SIGNING_MISMATCH.name

    def __init__(self, links: Sequence[MavlinkLink], inputs: Inputs, say: Say,
                 counters: Counters) -> None:
        self.inputs = inputs
        self.say = say
        self.counters = counters
        self._links = [_LinkSigning(role, link, _SigningTally.of(link.endpoint.counters))
                       for role, link in zip(LINK_ROLES, links, strict=False)
                       if link.endpoint.signing_enabled]

    def report(self, now_s: float) -> int:
        """Look at every signed link's counts at ``now_s`` [s] (once a loop: a few integer
        comparisons while nothing fails); returns the ``MAVLINK_SIGNING_MISMATCH`` bit while
        some link's mismatch holds, else 0."""
        holds = refuse = False
        for state in self._links:
            self._update(state, now_s)
            if state.raised_s is not None:
                holds = True
                refuse = refuse or state.role == "autopilot"
        self.inputs.arm_refused = refuse
        return _MISMATCH_BIT if holds else 0

    def _update(self, state: _LinkSigning, now_s: float) -> None:
        c, seen = state.link.endpoint.counters, state.seen
        if c.signed_accepted > seen.signed:  # a correctly signed message, whatever else came
            if state.raised_s is not None and state.at_first_failure is not None:
                self._say_cleared(state, _SigningTally.of(c).minus(state.at_first_failure),
                                  now_s)
            state.failing_since_s = state.at_first_failure = state.raised_s = None
        elif c.unsigned_rejected + c.bad_signature > seen.failed():
            if state.failing_since_s is None:
                state.failing_since_s = now_s
                state.at_first_failure = dataclasses.replace(seen)
            if state.raised_s is None and now_s - state.failing_since_s >= SIGNING_MISMATCH_S:
                assert state.at_first_failure is not None
                state.raised_s = now_s
                onsets = self.counters.fault_onsets
                onsets[self.NAME] = onsets.get(self.NAME, 0) + 1
                self._say_raised(state, _SigningTally.of(c).minus(state.at_first_failure),
                                 now_s - state.failing_since_s)
        else:
            return
        seen.signed, seen.unsigned = c.signed_accepted, c.unsigned_rejected
        seen.bad_signature, seen.stale_timestamp = c.bad_signature, c.stale_timestamp

    def _say_raised(self, state: _LinkSigning, failed: _SigningTally, window_s: float) -> None:
        autopilot = state.role == "autopilot"
        sender = "the autopilot" if autopilot else "the ground station"
        causes = []
        if failed.unsigned:
            causes.append(f"{sender} does not sign")
        if failed.bad_signature > failed.stale_timestamp:
            causes.append(f"{sender} signs with another key")
        if failed.stale_timestamp:
            causes.append(f"{sender} has our key but its timestamps are old (its clock or its "
                          f"stored signing timestamp more than 60 s behind ours, or a replay)")
        stale = (f" ({failed.stale_timestamp} of them with our key but an old timestamp)"
                 if failed.bad_signature else "")
        consequence = ("arming refused, brakes released until a correctly signed message "
                       "arrives" if autopilot else
                       "reported only: braking is unaffected, but this ground station gets no "
                       "parameters and its commands are dropped")
        self.say(dialect.MAV_SEVERITY_ERROR if autopilot else dialect.MAV_SEVERITY_WARNING,
                 f"fault {self.NAME} ({state.role} link {state.link.connection}: every "
                 f"message for {window_s:.1f} s failed signing: {failed.unsigned} unsigned, "
                 f"{failed.bad_signature} bad signature{stale}; {consequence}; "
                 f"{', or '.join(causes)}: give {sender} the key of [mavlink] "
                 f"signing_key_file, docs/service.md#signing)", "fault")

    def _say_cleared(self, state: _LinkSigning, failed: _SigningTally, now_s: float) -> None:
        assert state.raised_s is not None
        self.say(dialect.MAV_SEVERITY_INFO,
                 f"fault {self.NAME} cleared ({state.role} link {state.link.connection}: a "
                 f"correctly signed message arrived {now_s - state.raised_s:.1f} s after the "
                 f"fault was raised; {failed.unsigned} unsigned, {failed.bad_signature} bad "
                 f"signature in all)", "fault")
