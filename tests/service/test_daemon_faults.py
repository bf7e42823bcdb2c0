"""Fault and mode-change reporting alone, on a hand-moved clock: raised once, held, cleared."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

from protocols import mavlink_codec as mc
from protocols.generated import uavbrake as dialect
from service.core.controllers.base import WheelCommand
from service.core.modes import Mode
from service.core.pipeline import WheelOutput
from service.daemon.counters import Counters
from service.daemon.faults import (
    FAULT_HOLD_S,
    MAVLINK_REJECTS,
    SIGNING_MISMATCH_S,
    FaultReporter,
    ModeReporter,
    SigningMismatchReporter,
    mavlink_rejects,
)
from service.daemon.inputs import Inputs

F = mc.BrakeFault
WARNING, INFO = dialect.MAV_SEVERITY_WARNING, dialect.MAV_SEVERITY_INFO
ERROR = dialect.MAV_SEVERITY_ERROR
MISMATCH = F.MAVLINK_SIGNING_MISMATCH


@dataclass
class FakeCan:
    bus_off: bool = False
    reject_count: int = 0
    error_count: int = 0

    def rejects(self) -> int:
        return self.reject_count

    def errors(self) -> int:
        return self.error_count

    def describe_errors(self) -> str:
        return "BUS_OFF"


@dataclass
class Said:
    events: list[tuple[int, str, str]] = field(default_factory=list)

    def __call__(self, severity: int, text: str, source: str) -> None:
        self.events.append((severity, text, source))


def test_a_fault_is_raised_once_and_cleared_after_the_hold() -> None:
    said, counters = Said(), Counters()
    report = FaultReporter(said, counters)
    can = FakeCan()
    t_s = 10.0
    for _ in range(100):  # present for a second, loop after loop
        assert report.report(int(F.EMA_STATUS_STALE), t_s, can, 0) == int(F.EMA_STATUS_STALE)
        t_s += 0.01
    assert said.events == [(WARNING, "fault EMA_STATUS_STALE (can 0 mavlink 0 rejects)",
                            "fault")]
    last_s = t_s - 0.01
    report.report(0, last_s + FAULT_HOLD_S, can, 0)
    assert len(said.events) == 1  # not yet: exactly the hold
    report.report(0, last_s + FAULT_HOLD_S + 0.01, can, 0)
    assert said.events[-1] == (INFO, "fault EMA_STATUS_STALE cleared", "fault")
    assert counters.fault_onsets == {"EMA_STATUS_STALE": 1}


def test_a_flapping_fault_is_one_event_while_it_flaps() -> None:
    said, counters = Said(), Counters()
    report = FaultReporter(said, counters)
    for k in range(200):
        report.report(int(F.IMPLAUSIBLE_INPUT) if k % 2 else 0, 10.0 + 0.01 * k, FakeCan(), 0)
    assert len(said.events) == 1 and counters.fault_onsets == {"IMPLAUSIBLE_INPUT": 1}


def test_rejects_count_in_the_loop_they_grow_and_the_can_bits_are_held() -> None:
    said, counters = Said(), Counters()
    report = FaultReporter(said, counters)
    can = FakeCan(reject_count=3)
    assert report.report(0, 1.0, can, 7) == int(F.CAN_REJECTS)
    assert [text for _, text, _ in said.events] == [
        "fault CAN_REJECTS (can 3 mavlink 7 rejects)",
        f"fault {MAVLINK_REJECTS} (can 3 mavlink 7 rejects)"]
    # No growth since: still held (the bit stays up) until the hold runs out.
    assert report.report(0, 1.5, can, 7) == int(F.CAN_REJECTS)
    assert report.report(0, 2.01, can, 7) == 0
    assert counters.fault_onsets == {"CAN_REJECTS": 1, MAVLINK_REJECTS: 1}


def test_bus_off_holds_the_can_bus_error_until_the_bus_is_on_again() -> None:
    said, counters = Said(), Counters()
    report = FaultReporter(said, counters)
    can = FakeCan(bus_off=True, error_count=1)
    for k in range(300):  # 3 s off the bus: one event, the bit up throughout
        assert report.report(0, 0.01 * k, can, 0) == int(F.CAN_BUS_ERROR)
    assert said.events == [(WARNING, "fault CAN_BUS_ERROR (BUS_OFF)", "fault")]
    can.bus_off = False
    assert report.report(0, 3.0, can, 0) == int(F.CAN_BUS_ERROR)
    assert report.report(0, 4.0, can, 0) == 0
    assert said.events[-1] == (INFO, "fault CAN_BUS_ERROR cleared", "fault")


def test_mavlink_rejects_sum_every_dropped_frame() -> None:
    counters = mc.MavlinkCounters(bad_crc=1, garbage_bytes=20, unsigned_rejected=3,
                                  bad_signature=4, malformed=5, parser_errors=6, accepted=99,
                                  unknown_id=7)
    links = [SimpleNamespace(endpoint=SimpleNamespace(counters=counters))] * 2
    assert mavlink_rejects(links, 2) == 2 + 2 * (1 + 20 + 3 + 4 + 5 + 6)  # type: ignore[arg-type]


def _out(mode: Mode) -> WheelOutput:
    return WheelOutput(mode, 0.1, WheelCommand(0.0, 0.1))


def test_mode_changes_are_said_per_wheel_and_counted_per_loop() -> None:
    said, counters = Said(), Counters()
    modes = ModeReporter(2, said, counters)
    modes.report([_out(Mode.STANDBY)] * 2, 0)
    assert said.events == [] and counters.transitions == 0
    modes.report([_out(Mode.SPIN_UP), _out(Mode.FAULT)], int(F.EMA_STATUS_STALE))
    assert said.events == [(INFO, "wheel 0: STANDBY -> SPIN_UP faults 0x4", "service"),
                           (WARNING, "wheel 1: STANDBY -> FAULT faults 0x4", "service")]
    modes.report([_out(Mode.SPIN_UP), _out(Mode.FAULT)], 0)
    assert counters.transitions == 1 and len(said.events) == 2


def _signed_link(connection: str, signing: bool = True) -> SimpleNamespace:
    return SimpleNamespace(connection=connection, endpoint=SimpleNamespace(
        counters=mc.MavlinkCounters(), signing_enabled=signing))


def _signing_report(*links: SimpleNamespace) -> tuple[SigningMismatchReporter, Said, Counters,
                                                      Inputs]:
    said, counters, inputs = Said(), Counters(), Inputs(2)
    return (SigningMismatchReporter(list(links), inputs, said, counters),  # type: ignore[arg-type]
            said, counters, inputs)


def test_a_signing_mismatch_on_the_autopilot_link_is_raised_after_a_second_and_refuses_arming(
        ) -> None:
    ap = _signed_link("udpin:127.0.0.1:14550")
    c = ap.endpoint.counters
    c.unsigned_rejected, c.bad_signature, c.stale_timestamp = 7, 2, 1  # before: not counted
    report, said, counters, inputs = _signing_report(ap)
    assert report.report(5.0) == 0
    for k in range(1, 101):  # from 5.01 s to 6.00 s nothing but failures: not yet a second
        c.unsigned_rejected += 3
        c.bad_signature += 1
        assert report.report(5.0 + k / 100) == 0 and not inputs.arm_refused
    assert said.events == []
    c.unsigned_rejected += 3
    c.bad_signature += 1
    c.stale_timestamp += 1
    t_s = 6.02
    assert report.report(t_s) == int(MISMATCH) and inputs.arm_refused
    ((severity, text, source),) = said.events
    assert (severity, source) == (ERROR, "fault")
    assert text.startswith("fault MAVLINK_SIGNING_MISMATCH (autopilot link "
                           "udpin:127.0.0.1:14550: every message for 1.0 s failed signing: "
                           "303 unsigned, 101 bad signature (1 of them with our key but an "
                           "old timestamp); arming refused, brakes released")
    assert "does not sign, or the autopilot signs with another key, or the autopilot has our " \
           "key but its timestamps are old" in text
    assert counters.fault_onsets == {"MAVLINK_SIGNING_MISMATCH": 1}
    for k in range(1, 301):  # silence, and more failures: held, said once
        assert report.report(6.02 + k / 100) == int(MISMATCH)
    t_s = 9.02
    c.unsigned_rejected += 5
    assert report.report(t_s + 0.01) == int(MISMATCH) and len(said.events) == 1
    c.signed_accepted += 1  # one correctly signed message clears it at once
    c.unsigned_rejected += 5
    assert report.report(t_s + 0.02) == 0 and not inputs.arm_refused
    assert said.events[-1][0] == INFO
    assert said.events[-1][1].startswith(
        "fault MAVLINK_SIGNING_MISMATCH cleared (autopilot link udpin:127.0.0.1:14550: a "
        "correctly signed message arrived 3.0 s after the fault was raised; 313 unsigned, "
        "101 bad signature in all)")


def test_failures_mixed_with_correctly_signed_messages_or_a_stray_one_raise_nothing() -> None:
    ap = _signed_link("ap")
    report, said, _, inputs = _signing_report(ap)
    c = ap.endpoint.counters
    for k in range(500):  # a forger beside the genuine autopilot: never every message
        c.bad_signature += 1
        c.signed_accepted += int(k % 10 == 0)
        assert report.report(k * 0.01) == 0
    c.signed_accepted += 1
    assert report.report(5.0) == 0
    c.unsigned_rejected += 1  # one stray unsigned frame, then silence, then a good one
    assert report.report(5.5) == 0
    assert report.report(7.0) == 0
    c.signed_accepted += 1
    assert report.report(7.5) == 0
    assert said.events == [] and not inputs.arm_refused


def test_a_signing_mismatch_on_the_gcs_link_is_reported_only() -> None:
    ap, gcs = _signed_link("ap"), _signed_link("udpin:127.0.0.1:14551")
    report, said, _, inputs = _signing_report(ap, gcs)
    for k in range(150):
        ap.endpoint.counters.signed_accepted += 1
        gcs.endpoint.counters.unsigned_rejected += 1
        bits = report.report(k * 0.01)
    assert bits == int(MISMATCH) and not inputs.arm_refused
    ((severity, text, _),) = said.events
    assert severity == WARNING
    assert text.startswith("fault MAVLINK_SIGNING_MISMATCH (gcs link udpin:127.0.0.1:14551: "
                           "every message for 1.0 s failed signing: 101 unsigned, 0 bad")
    assert "reported only: braking is unaffected" in text
    assert "the ground station does not sign: give the ground station the key" in text


def test_links_without_signing_are_not_watched() -> None:
    ap = _signed_link("ap", signing=False)
    report, said, _, _ = _signing_report(ap)
    for k in range(300):
        ap.endpoint.counters.unsigned_rejected += 1  # cannot happen unsigned; ignored anyway
        assert report.report(k * 0.01) == 0
    assert said.events == [] and SIGNING_MISMATCH_S == 1.0
