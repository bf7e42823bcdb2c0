"""Test support: a Service running in a thread on loopback transports."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

from service.config import ServiceConfig
from service.daemon.service import Service, make_links
from service.runtime.transports import open_can_bus

REAL_TIME_LOCK_BOUND_S = 0.1
"""Wheel lock allowed in a landing run in real time (the demo, across processes) [s]: a host
stall of the service can cost a short one (docs/reliability.md, "Limits"). That no fault locks
a wheel is asserted in lockstep, where no stall can reach it (tests/reliability/test_faults.py).
"""


RIG_LATE_FRACTION_MAX = 0.05
"""A real-time landing whose emulator made up more than this fraction of its ticks late did
not run the plant in real time, and measures the host, not the product: the emulator is the
test's stand-in for physics, which never stalls. Measured on the 2-vCPU development VM: a quiet
host 0.02-0.8 % (1-36 of about 4900 ticks); a noisy hour, whose bare CPython floor missed
3.2-3.6 % of its deadlines, 2.1-10 %; a host that stalls both cores for 60 ms in every 0.5 s,
3.5-3.7 %, and the stop stays within 2.4 % of lockstep; the CI run that stalled it 8.6-9 %
stopped 12-15 % long. Below 5 % the stop stayed within the tests' 5 % in every run measured."""
LANDING_ATTEMPTS = 3
"""Landings tried before a test gives up on the host (``land_in_real_time``)."""

_Landing = TypeVar("_Landing")


def rig_on_time(late_ticks: int, ticks: int) -> bool:
    """Whether an emulator that made up ``late_ticks`` of ``ticks`` late ran the plant in real
    time (``RIG_LATE_FRACTION_MAX``)."""
    return late_ticks <= RIG_LATE_FRACTION_MAX * ticks


def demo_late_and_ticks(demo: Any) -> tuple[int, int]:
    """The late and total ticks of a ``run_demo`` landing's emulator (``land_in_real_time``)."""
    return demo.emulator.late_ticks, demo.emulator.ticks


def land_in_real_time(land: Callable[[int], _Landing],
                      late_and_ticks: Callable[[_Landing], tuple[int, int]]) -> _Landing:
    """``land(attempt)`` until its emulator has run the plant in real time (``rig_on_time``),
    at most ``LANDING_ATTEMPTS`` times; each landing the host stalled is reported. The landing
    returned is the one the test judges, by the same margins as ever. A host that stalls the
    emulator in every attempt cannot run the test: it is skipped with the counts, and the
    stall behaviour is the lockstep stall tests' (tests/reliability/test_service_stall.py)."""
    seen: list[str] = []
    for attempt in range(1, LANDING_ATTEMPTS + 1):
        result = land(attempt)
        late, ticks = late_and_ticks(result)
        if rig_on_time(late, ticks):
            return result
        seen.append(f"{late} of {ticks}")
        print(f"\nattempt {attempt}: the host stalled the emulator ({late} of its {ticks} ticks "
              f"made up late, more than {RIG_LATE_FRACTION_MAX:.0%}); landing again")
    pytest.skip(f"the host stalled the emulator in every one of {LANDING_ATTEMPTS} landings "
                f"(ticks made up late: {', '.join(seen)}): no real-time landing to judge here")


class FakeLink:
    """A MAVLink link that keeps what is sent on it (``sent``), for the daemon's unit tests."""

    def __init__(self) -> None:
        self.sent: list[Any] = []

    def send(self, msg: Any) -> bool:
        self.sent.append(msg)
        return True


class RunningService:
    """A Service on a python-can virtual bus and UDP loopback, in a thread."""

    def __init__(self, cfg: ServiceConfig, log_dir: Path, **kwargs: Any) -> None:
        self.cfg = cfg
        self.links = make_links(cfg)
        self.bus = open_can_bus(cfg.can.interface, cfg.can.channel)
        self.lines: list[str] = []
        self.service = Service(cfg, self.links, self.bus, log_dir, status=self.lines.append,
                               **kwargs)
        self.thread = threading.Thread(target=self.service.run, daemon=True)

    def start(self) -> RunningService:
        self.service.start_io()
        self.thread.start()
        return self

    def stop(self) -> None:
        self.service.stop()
        # The loop's end closes its log, which waits for the writer process to finish the file
        # (up to LogProcess.close's 10 s): a process still starting up in a slow VM takes long.
        self.thread.join(timeout=20.0)
        assert not self.thread.is_alive(), "the control loop did not stop"
        self.bus.shutdown()
        for link in self.links:
            link.close()
