"""``uavbrake service``: the daemon in its own process, as systemd runs it on the aircraft.

It imports only what the aircraft runs (the daemon, its transports, codecs and log), not the
emulator or the analysis: a service that systemd restarts after a crash resumes braking once
its imports are done, and they are most of that time (``docs/reliability.md``)."""

from __future__ import annotations

import logging
from pathlib import Path

from service.config import ServiceConfig
from service.daemon.service import Service, install_signal_handlers, make_links
from service.daemon.standby import take_role
from service.runtime.realtime import realtime_setup
from service.runtime.sdnotify import SdNotify
from service.runtime.transports import open_can_bus

log = logging.getLogger(__name__)


def run_service(cfg: ServiceConfig, log_dir: Path) -> int:
    """The daemon in the foreground, as systemd runs it; its status lines go to ``logging``.
    Returns the exit status."""
    realtime_setup(mlockall=cfg.loop.mlockall, gc_freeze=cfg.loop.gc_freeze)
    notifier = SdNotify()
    # With a primary lock: the standby waits here, imported, until the primary is gone; the
    # lock stays held while ``lock`` lives (to the process's end).
    role, lock = take_role(cfg.loop.primary_lock_file, notifier, log.info)
    links = make_links(cfg)
    bus = open_can_bus(cfg.can.interface, cfg.can.channel)
    service = Service(cfg, links, bus, log_dir, notifier=notifier, kernel_timestamps=True,
                      role=role)
    install_signal_handlers(service)
    service.start_io()
    try:
        counters = service.run()
    finally:
        bus.shutdown()
        for link in links:
            link.close()
    log.info("uavbrake service: %d loops, %d deadline misses, %d overruns; log %s",
             counters.loops, counters.deadline_misses, counters.overruns,
             ", ".join(map(str, service.log_paths)))
    del lock  # held to the end: the standby takes over once this process is gone
    return 0
