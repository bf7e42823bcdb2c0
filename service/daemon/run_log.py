"""The daemon's MCAP log: one file per run, a new one each ``max_file_bytes`` (each opening with
the run record), each written by a process of its own (``service.runtime.log_process``), so
that writing never shares the control loop's interpreter."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from protocols.mcap_log import LogWriterConfig
from service.config import LogConfig
from service.runtime.log_process import LogProcess


class RunLog:
    """The log files of one run in ``directory``. ``run_info()``: the run record, asked anew
    for each file (the gains in force then). ``fifo_priority``: the writer processes'
    SCHED_FIFO priority (0: SCHED_OTHER)."""

    def __init__(self, directory: Path, cfg: LogConfig,
                 run_info: Callable[[], dict[str, Any]], fifo_priority: int = 0) -> None:
        self.directory = directory
        self.cfg = cfg
        self.run_info = run_info
        self.fifo_priority = fifo_priority
        self.writer: LogProcess | None = None
        """The file being written; None before ``open``."""
        self.paths: list[Path] = []
        """Every file of the run, oldest first."""

    def open(self) -> LogProcess:
        """Start a new file (its run record first) and write to it from now on."""
        self.directory.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        path = self.directory / f"uavbrake-{stamp}-{os.getpid()}.mcap"
        self.writer = LogProcess(path, LogWriterConfig(chunk_age_s=self.cfg.chunk_age_s,
                                                       fsync_period_s=self.cfg.fsync_period_s),
                                 self.fifo_priority)
        self.paths.append(path)
        self.writer.write_run(self.run_info())
        return self.writer

    def rotate_if_full(self) -> None:
        """A new file once this one has ``max_file_bytes``; the old one is closed off the
        calling thread (closing waits for its writer)."""
        if self.writer is None or self.writer.health().bytes_written < self.cfg.max_file_bytes:
            return
        old = self.writer
        self.open()
        threading.Thread(target=old.close, daemon=True, name="mcap-close").start()

    def degraded(self) -> bool:
        """Whether the file being written has lost records (LOG_DEGRADED)."""
        return self.writer is not None and self.writer.health().degraded

    def write_loop(self, record: dict[str, Any]) -> None:
        """Enqueue a loop record (``service.core.loop_record``); not to be mutated after."""
        if self.writer is not None:
            self.writer.write_loop(record)

    def write_clock(self, record: dict[str, Any]) -> None:
        """Enqueue a clock record (``TimeSyncClient.record``); none before ``open``."""
        if self.writer is not None:
            self.writer.write_clock(record)

    def write_event(self, t_s: float, severity: int, source: str, text: str) -> None:
        """Enqueue an event at ``t_s`` [s] (MAV_SEVERITY ``severity``); none before ``open``."""
        if self.writer is not None:
            self.writer.write_event(t_s, severity, source, text)

    def close(self) -> None:
        """Drain and finish the file being written (blocks: at shutdown only)."""
        if self.writer is not None:
            self.writer.close()
