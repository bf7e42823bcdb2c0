"""The CAN side alone, on a python-can virtual bus: EMA statuses in, error frames, commands out."""

from __future__ import annotations

import threading
import time

import can
import pytest

from protocols import can_codec as cc
from protocols.errors import ProtocolError
from service.core.controllers.base import WheelCommand
from service.core.modes import Mode
from service.core.pipeline import WheelOutput
from service.daemon.counters import Counters
from service.daemon.ema_bus import RELEASE_REPEATS, EmaBus
from service.daemon.inputs import Inputs

NODES = (2, 3)
STATUS = cc.EmaStatus(5.0, 20_000.0, -3.0, 40.0)


class Clock:
    now_s = 7.0

    def __call__(self) -> float:
        return self.now_s



def _ema_bus(bus: can.BusABC) -> tuple[EmaBus, Inputs, Counters]:
    inputs, counters = Inputs(len(NODES)), Counters()
    validator = cc.FrameValidator(NODES, kinds={cc.FrameKind.STATUS, cc.FrameKind.HEARTBEAT},
                                  max_age_s=0.02)
    return EmaBus(bus, NODES, validator, inputs, counters, Clock()), inputs, counters


def _frame(arb_data: tuple[int, bytes], **kwargs: bool) -> can.Message:
    arb, data = arb_data
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, **kwargs)


def _error_frame(error: cc.CanBusError) -> can.Message:
    arb, data = cc.encode_error_frame(error)
    return can.Message(arbitration_id=arb, data=data, is_error_frame=True, is_extended_id=True)


def test_a_valid_status_reaches_its_wheel_and_a_bad_one_is_counted(buses) -> None:
    ours, theirs = buses
    ema, inputs, _ = _ema_bus(ours)
    theirs.send(_frame(cc.encode_status(3, STATUS, 0)))
    arb, data = cc.encode_status(2, STATUS, 0)
    theirs.send(_frame((arb, bytes([data[0] ^ 0xFF]) + data[1:])))  # bad CRC
    theirs.send(_frame(cc.encode_heartbeat(2, cc.EmaHeartbeat(cc.EmaState(0), cc.EmaFault(0),
                                                              1))))
    theirs.send(_frame(cc.encode_command(2, cc.EmaCommand(1.0, cc.EmaMode.CURRENT), 0)))
    ema.drain()
    assert inputs.ema[0] is None
    assert inputs.ema[1] is not None and inputs.ema[1].value == STATUS
    assert inputs.ema[1].rx_s == 7.0
    assert ema.rejects() == 1 and ema.validator.counts()["bad_crc"] == 1


def test_bus_off_holds_until_a_restart_or_a_good_frame(buses) -> None:
    ours, theirs = buses
    ema, _, counters = _ema_bus(ours)
    bus_off = cc.CanBusError(cc.CanErrorClass.BUS_OFF | cc.CanErrorClass.CONTROLLER,
                             cc.CanControllerStatus.TX_PASSIVE, 255, 0)
    restarted = cc.CanBusError(cc.CanErrorClass.RESTARTED, cc.CanControllerStatus.ACTIVE, 0, 0)
    for error in (bus_off, bus_off):
        ema.take(_error_frame(error))
    assert ema.bus_off and counters.can_bus_off == 1 and counters.can_error_frames == 2
    assert "BUS_OFF" in ema.describe_errors() and "2 error frames" in ema.describe_errors()
    ema.take(_error_frame(restarted))
    assert not ema.bus_off and ema.errors() == 3
    ema.take(_error_frame(bus_off))
    theirs.send(_frame(cc.encode_status(3, STATUS, 0)))
    ema.drain()
    assert not ema.bus_off and counters.can_bus_off == 2


def test_the_receive_thread_ends_on_its_stop_event(buses) -> None:
    ours, theirs = buses
    ema, inputs, _ = _ema_bus(ours)
    stop = threading.Event()
    thread = threading.Thread(target=ema.receive, args=(stop,))
    thread.start()
    theirs.send(_frame(cc.encode_status(3, STATUS, 0)))
    deadline = time.monotonic() + 5.0
    while inputs.ema[1] is None and time.monotonic() < deadline:
        time.sleep(0.01)
    stop.set()
    thread.join(timeout=2.0)
    assert not thread.is_alive() and inputs.ema[1] is not None


def _commands(bus: can.BusABC) -> list[tuple[int, cc.EmaCommand, int | None]]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        frame = cc.decode_frame(msg.arbitration_id, msg.data)
        out.append((frame.node, frame.value, frame.counter))
    return out


def test_braking_wheels_get_their_current_and_every_other_one_release(buses) -> None:
    ours, theirs = buses
    ema, _, _ = _ema_bus(ours)
    ema.send_commands([WheelOutput(Mode.BRAKING, 0.1, WheelCommand(12.5, 0.1)),
                       WheelOutput(Mode.SPIN_UP, 0.0, WheelCommand(-1.0, float("nan")))])
    ema.send_commands([WheelOutput(Mode.LOW_SPEED, 0.0, WheelCommand(3.0, float("nan"))),
                       WheelOutput(Mode.BRAKING, 0.4, WheelCommand(-1.0, float("nan")))])
    assert _commands(theirs) == [
        (2, cc.EmaCommand(12.5, cc.EmaMode.CURRENT), 0),
        (3, cc.EmaCommand(0.0, cc.EmaMode.RELEASE), 0),
        (2, cc.EmaCommand(3.0, cc.EmaMode.CURRENT), 1),
        (3, cc.EmaCommand(0.0, cc.EmaMode.RELEASE), 1)]
    ema.release_all()
    released = _commands(theirs)
    assert len(released) == RELEASE_REPEATS * len(NODES)
    assert {value for _, value, _ in released} == {cc.EmaCommand(0.0, cc.EmaMode.RELEASE)}


def test_every_command_carries_the_configured_validity(buses) -> None:
    ours, theirs = buses
    inputs, counters = Inputs(len(NODES)), Counters()
    validator = cc.FrameValidator(NODES, kinds={cc.FrameKind.STATUS}, max_age_s=0.02)
    ema = EmaBus(ours, NODES, validator, inputs, counters, Clock(), command_validity_s=0.008)
    ema.send_commands([WheelOutput(Mode.BRAKING, 0.1, WheelCommand(12.5, 0.1)),
                       WheelOutput(Mode.SPIN_UP, 0.0, WheelCommand(-1.0, float("nan")))])
    ema.release_all()
    sent = _commands(theirs)
    assert sent[:2] == [(2, cc.EmaCommand(12.5, cc.EmaMode.CURRENT, 0.008), 0),
                        (3, cc.EmaCommand(0.0, cc.EmaMode.RELEASE, 0.008), 0)]
    assert {value.validity_s for _, value, _ in sent} == {0.008}
    with pytest.raises(ProtocolError):
        EmaBus(ours, NODES, validator, inputs, counters, Clock(), command_validity_s=0.005)


def test_a_refused_send_is_counted_not_retried() -> None:
    class RefusingBus(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="refusing")
            self.sends = 0

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            self.sends += 1
            raise can.CanOperationError("TX queue full")

        def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
            return None, False

    bus = RefusingBus()
    try:
        ema, _, counters = _ema_bus(bus)
        ema.release_all()
    finally:
        bus.shutdown()
    assert bus.sends == RELEASE_REPEATS * len(NODES) == counters.can_send_errors
    assert ema.errors() == counters.can_send_errors and "send refused" in ema.describe_errors()


def test_with_kernel_timestamps_a_status_that_waited_in_the_socket_is_as_old_as_it_is(
        tmp_path) -> None:
    """``unix_dgram`` stamps each datagram in the kernel (SO_TIMESTAMPNS): a status read 50 ms
    after it arrived is 50 ms old (more on a slow machine, never less), and past the 20 ms
    bound the validator refuses it as stale; without kernel stamps it looks fresh."""
    channel = str(tmp_path / "can")
    ours = can.Bus(interface="unix_dgram", channel=channel)
    theirs = can.Bus(interface="unix_dgram", channel=channel)
    try:
        for kernel_timestamps in (True, False):
            inputs, counters = Inputs(len(NODES)), Counters()
            validator = cc.FrameValidator(NODES, kinds={cc.FrameKind.STATUS}, max_age_s=0.02)
            ema = EmaBus(ours, NODES, validator, inputs, counters, time.monotonic,
                         kernel_timestamps=kernel_timestamps)
            theirs.send(_frame(cc.encode_status(NODES[0], STATUS, 0)))
            time.sleep(0.05)
            read_s = time.monotonic()
            ema.drain()
            if kernel_timestamps:
                assert inputs.ema[0] is None
                assert validator.counts()["stale"] == 1
            else:
                assert inputs.ema[0] is not None and inputs.ema[0].rx_s >= read_s
        # a fresh one: stamped when it arrived, before it was read
        ema = EmaBus(ours, NODES, cc.FrameValidator(NODES, kinds={cc.FrameKind.STATUS},
                                                    max_age_s=1.0),
                     Inputs(len(NODES)), Counters(), time.monotonic, kernel_timestamps=True)
        theirs.send(_frame(cc.encode_status(NODES[0], STATUS, 1)))
        time.sleep(0.05)
        read_s = time.monotonic()
        ema.drain()
        stamped = ema.inputs.ema[0]
        assert stamped is not None and stamped.rx_s <= read_s - 0.045
    finally:
        ours.shutdown()
        theirs.shutdown()
