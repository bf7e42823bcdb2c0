"""Test support: a Service running in a thread on loopback transports."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from service.config import ServiceConfig
from service.daemon.service import Service, make_links
from service.runtime.transports import open_can_bus

REAL_TIME_LOCK_BOUND_S = 0.1
"""Wheel lock allowed in a landing run in real time (the demo, across processes) [s]: a host
stall of the service can cost a short one (docs/reliability.md, "Limits"). That no fault locks
a wheel is asserted in lockstep, where no stall can reach it (tests/reliability/test_faults.py).
"""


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
