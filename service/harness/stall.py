"""A stalled service in a lockstep landing: the host does not schedule its process for a while
(the in-the-loop harness's ``run_landing(..., wrap_service=stall.install, virtual_time=True)``;
``uavbrake bench --only stall``, the reliability tests)."""

from __future__ import annotations

import re
from collections.abc import Generator
from pathlib import Path

from service.config import ServiceConfig, override
from service.core.controllers import DEFAULT_GAINS_FILE
from service.daemon.counters import Counters
from service.daemon.service import Service
from service.daemon.status_sync import Trigger


class ServiceStall:
    """Freezes a service for ``stall_s`` of virtual time from ``start()``, as a host that does not
    schedule its process would: no loop runs, so no command is sent and no input is read (a
    lockstep run polls the service's I/O only before its loops). ``install`` wraps
    ``service.loop``, whose yielded due times inside the stall move to its end; the first loop
    after it starts late and skips the missed deadlines, as in real time."""

    def __init__(self, stall_s: float) -> None:
        self.stall_s = stall_s
        self.window_s: tuple[float, float] | None = None
        """(start, end) [s, on the service's clock] once started."""

    def start(self, now_s: float) -> None:
        if self.window_s is None:
            self.window_s = (now_s, now_s + self.stall_s)

    def install(self, service: Service) -> None:
        original = service.loop

        def loop(max_loops: int | None = None) -> Generator[float, Trigger | None, Counters]:
            control = original(max_loops)
            try:
                due_s = next(control)
                while True:
                    if self.window_s is not None and self.window_s[0] <= due_s < self.window_s[1]:
                        due_s = self.window_s[1]
                    yield due_s
                    due_s = next(control)
            except StopIteration as done:
                counters: Counters = done.value
                return counters

        service.loop = loop  # type: ignore[method-assign]


def without_reentry(cfg: ServiceConfig, directory: Path) -> ServiceConfig:
    """``cfg`` with the shipped gains but ``reentry_ramp_s = 0``: the loop goes on after a
    stall from the state it held (the gains file is written into ``directory``)."""
    text, n = re.subn(r"^reentry_ramp_s = [^#\n]*", "reentry_ramp_s = 0.0 ",
                      DEFAULT_GAINS_FILE.read_text(), flags=re.M)
    if n == 0:
        raise ValueError(f"{DEFAULT_GAINS_FILE} has no reentry_ramp_s")
    gains = directory / "controllers-without-reentry.toml"
    gains.write_text(text)
    return override(cfg, controller={"gains_file": str(gains)})
