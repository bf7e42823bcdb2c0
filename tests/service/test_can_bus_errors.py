"""CAN bus trouble reaching the service's CAN thread: error frames are decoded and counted,
bus-off holds until the controller restarts, and the fault is raised as CAN_BUS_ERROR (event,
STATUSTEXT, counter, BRAKE_STATUS bit). On a python-can virtual bus here, and on SocketCAN
(vcan0, where the kernel delivers error frames as Linux's drivers do) in the vcan VM."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from protocols import can_codec as cc
from service.config import ServiceConfig, override
from tests.service.support import RunningService

BUS_OFF = cc.CanBusError(cc.CanErrorClass.BUS_OFF | cc.CanErrorClass.CONTROLLER,
                         cc.CanControllerStatus.TX_PASSIVE, 255, 0)
RESTARTED = cc.CanBusError(cc.CanErrorClass.RESTARTED, cc.CanControllerStatus.ACTIVE, 0, 0)


def _wait_for(condition: Callable[[], bool], timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return False


def _error_frame(error: cc.CanBusError) -> can.Message:
    arb, data = cc.encode_error_frame(error)
    return can.Message(arbitration_id=arb, data=data, is_error_frame=True, is_extended_id=True)


def _bus_off_and_restart(cfg: ServiceConfig, tmp_path: Path, interface: str, channel: str
                         ) -> None:
    cfg = override(cfg, can={"interface": interface, "channel": channel})
    rs = RunningService(cfg, tmp_path).start()
    sender = can.Bus(interface=interface, channel=channel)
    try:
        service = rs.service
        sender.send(_error_frame(BUS_OFF))
        assert _wait_for(lambda: service.counters.can_bus_off == 1), service.counters
        assert _wait_for(lambda: any("fault CAN_BUS_ERROR (CONTROLLER(TX_PASSIVE)|BUS_OFF"
                                     in line for line in rs.lines)), rs.lines
        assert service.counters.fault_onsets["CAN_BUS_ERROR"] == 1
        sender.send(_error_frame(RESTARTED))
        assert _wait_for(lambda: service.counters.can_error_frames == 2)
        assert _wait_for(lambda: any("fault CAN_BUS_ERROR cleared" in line
                                     for line in rs.lines), 30.0), rs.lines
        # Error frames never reach the frame validator (they are not EMA frames).
        assert sum(service.validator.counts().values()) == 0
    finally:
        sender.shutdown()
        rs.stop()


def test_bus_off_is_raised_and_clears_after_restart(service_config: ServiceConfig,
                                                    tmp_path: Path) -> None:
    _bus_off_and_restart(service_config, tmp_path, "virtual", service_config.can.channel)


@pytest.mark.vcan
@pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(),
                    reason="no vcan0 (no SocketCAN in this kernel)")
def test_bus_off_on_socketcan_vcan0(service_config: ServiceConfig, tmp_path: Path) -> None:
    _bus_off_and_restart(service_config, tmp_path, "socketcan", "vcan0")
