"""The daemon's counters: what ``Service.run`` returns, and the log's final ``counters`` event."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass


@dataclass
class Counters:
    """Counts since the start, each written by one thread: the control loop's, the receive
    threads' (``mavlink_implausible``, ``param_rejects``, the CAN error counts) and the CAN
    sends' (``can_send_errors``, on the control thread)."""

    loops: int = 0
    overruns: int = 0
    """Ticks skipped because a loop started more than one period late."""
    deadline_misses: int = 0
    """Loops whose work ended after the next deadline."""
    max_lateness_us: float = 0.0
    """The latest a loop started after its deadline [us]."""
    mavlink_implausible: int = 0
    """MAVLink messages that parsed but failed the codec's range checks."""
    param_rejects: int = 0
    """PARAM_SETs refused (``ParamTable.refusal``: not finite, out of range, refused by the
    config's checks; or a restart parameter that cannot be stored)."""
    can_error_frames: int = 0
    """SocketCAN error frames received (bus errors, controller state changes, bus-off)."""
    can_send_errors: int = 0
    """Command frames the CAN interface refused (a full TX queue, a bus-off controller)."""
    can_bus_off: int = 0
    """Times the controller reported bus-off."""
    status_timeouts: int | None = None
    """Loops that ran on the timeout, some wheel's EMA status missing (``[loop] step_on =
    "ema_status"``); None when the loop runs on its schedule."""
    transitions: int = 0
    """Loops in which some wheel's mode changed."""
    fault_onsets: dict[str, int] = dataclasses.field(default_factory=dict)
    """Times each fault (a BRAKE_STATUS fault bit, or MAVLINK_REJECTS) was raised."""


def counters_text(c: Counters, can_counts: Mapping[str, int]) -> str:
    """The final ``counters`` event: the counters and the CAN validator's counts by cause."""
    return (f"loops={c.loops} deadline_misses={c.deadline_misses} overruns={c.overruns} "
            f"param_rejects={c.param_rejects} mavlink_implausible={c.mavlink_implausible} "
            f"can_error_frames={c.can_error_frames} can_send_errors={c.can_send_errors} "
            f"can_bus_off={c.can_bus_off} "
            + ("" if c.status_timeouts is None else f"status_timeouts={c.status_timeouts} ")
            + " ".join(f"can_{k}={v}" for k, v in can_counts.items()))
