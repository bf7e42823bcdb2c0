"""The daemon's MCAP log written in a process of its own, so that no part of the writing (JSON
framing, chunking, compression, file I/O, fsync) shares the control loop's interpreter lock.

The service process (``LogProcess``) encodes each record to JSON (orjson, a few microseconds)
and writes it, framed, to a pipe it never waits on: when the pipe is full the record is dropped
and counted, as ``LogWriter``'s full queue drops it. The child (``python -m
service.runtime.log_process PATH CONFIG``) runs a ``protocols.mcap_log.LogWriter``: every
``WRITER_PERIOD_S`` it reads what the pipe holds and hands the records over, then writes its
health, one JSON line, to a second pipe that ``health()`` reads.

The child ends when the pipe closes: on ``close()``, and also when the service process dies
(even by SIGKILL), so a crashed service's last file still gets its summary and footer. A child
that dies first is seen at the next write (EPIPE) or ``health()``: the log is degraded, and the
service keeps braking.

Frame: ``FRAME`` (payload length [bytes], topic index into ``TOPICS``, MCAP log time [ns]),
then the JSON payload.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import signal
import struct
import sys
import time
from pathlib import Path
from typing import Any

from protocols.mcap_log import (
    TOPIC_CLOCK,
    TOPIC_EVENT,
    TOPIC_LOOP,
    TOPIC_RUN,
    WRITER_PERIOD_S,
    LogHealth,
    LogWriter,
    LogWriterConfig,
    encode_record,
)

FRAME = struct.Struct("<IBq")
TOPICS = (TOPIC_RUN, TOPIC_LOOP, TOPIC_EVENT, TOPIC_CLOCK)
"""The topics the daemon writes, by frame index."""
PIPE_BYTES = 1 << 20
"""The pipe's capacity asked for [bytes] (Linux's default ``pipe-max-size``): about 0.8 s of
1 kHz loop records, against the child's ``WRITER_PERIOD_S`` reads."""
F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)
READ_BYTES = 1 << 20
CLOSE_TIMEOUT_S = 10.0


class LogProcess:
    """The producer side, with ``LogWriter``'s interface as the daemon uses it. Never blocks
    and never raises in ``write_*``. ``fifo_priority``: the child's SCHED_FIFO priority (0:
    SCHED_OTHER), so a CPU hog at normal priority cannot starve the log."""

    def __init__(self, path: Path, config: LogWriterConfig, fifo_priority: int = 0) -> None:
        self.path = path
        data_r, data_w = os.pipe()
        health_r, health_w = os.pipe()
        with contextlib.suppress(OSError):  # the default 64 KiB still works, with less slack
            fcntl.fcntl(data_w, F_SETPIPE_SZ, PIPE_BYTES)
        settings = json.dumps({**dataclasses.asdict(config), "fifo_priority": fifo_priority})
        try:
            # posix_spawn, not fork: the caller may be the SCHED_FIFO control thread, and a
            # child that inherited that would start up (imports) above the loop it serves.
            self.pid = os.posix_spawn(
                sys.executable,
                [sys.executable, "-m", "service.runtime.log_process", str(path), settings],
                os.environ, file_actions=[(os.POSIX_SPAWN_DUP2, data_r, 0),
                                          (os.POSIX_SPAWN_DUP2, health_w, 1)],
                scheduler=(os.SCHED_OTHER, os.sched_param(0)))
        finally:
            os.close(data_r)
            os.close(health_w)
        self.returncode: int | None = None
        """The child's exit status once it has ended (negative: killed by that signal)."""
        os.set_blocking(data_w, False)
        os.set_blocking(health_r, False)
        self._fd = data_w
        self._health_fd = health_r
        self._pending = b""
        """The rest of a frame the pipe took only part of: it goes first."""
        self._health_buf = b""
        self._last: dict[str, Any] = {}
        """The child's last health line."""
        self._dropped = 0
        self._unencodable = 0
        self._error: str | None = None
        self._closed = False
        self._health: LogHealth | None = None
        """The last ``health()``, read at ``_health_read_s`` [s, monotonic]."""
        self._health_read_s = 0.0

    # --- producer side ------------------------------------------------------------------------
    def write_loop(self, record: dict[str, Any]) -> bool:
        """One loop record (log_schema.json); False if dropped."""
        return self._send(1, time.time_ns(), record)

    def write_run(self, info: dict[str, Any]) -> bool:
        """The run description (run_schema.json), first."""
        return self._send(0, time.time_ns(), info)

    def write_event(self, t_s: float, severity: int, source: str, text: str) -> bool:
        """An event (event_schema.json); severity is MAV_SEVERITY 0..7."""
        return self._send(2, time.time_ns(),
                          {"t_s": t_s, "severity": severity, "source": source, "text": text})

    def write_clock(self, record: dict[str, Any]) -> bool:
        """The 1 Hz clock record (clock_schema.json)."""
        return self._send(3, time.time_ns(), record)

    def _send(self, topic: int, log_time_ns: int, record: Any) -> bool:
        if self._closed or self._error is not None:
            return False
        try:
            payload = encode_record(record)
        except (TypeError, ValueError, RecursionError):
            self._unencodable += 1
            return False
        try:
            if self._pending:
                self._pending = self._pending[os.write(self._fd, self._pending):]
                if self._pending:
                    self._dropped += 1
                    return False
            frame = FRAME.pack(len(payload), topic, log_time_ns) + payload
            # A frame up to PIPE_BUF (4 KiB: every loop record) goes in whole or not at all;
            # a longer one may go in part, and its rest is kept for the next write.
            self._pending = frame[os.write(self._fd, frame):]
        except BlockingIOError:
            self._dropped += 1
            return False
        except OSError as error:  # EPIPE: the child is gone
            self._error = f"log writer process: {error} (exit {self.poll()})"
            return False
        return True

    # --- health ---------------------------------------------------------------------------------
    def health(self) -> LogHealth:
        """The child's last report with this side's drops; cheap: the pipe and the child's
        state are read at most every ``WRITER_PERIOD_S`` (the child reports no faster), and
        the daemon asks each loop."""
        now_s = time.monotonic()
        if self._health is not None and now_s - self._health_read_s < WRITER_PERIOD_S:
            return self._health
        self._health_read_s = now_s
        with contextlib.suppress(BlockingIOError, OSError):
            while chunk := os.read(self._health_fd, 65536):
                self._health_buf += chunk
        *lines, self._health_buf = self._health_buf.split(b"\n")
        for line in reversed(lines):
            with contextlib.suppress(ValueError):
                self._last = json.loads(line)
                break
        last = self._last
        if self._error is None and self.poll() not in (None, 0):
            self._error = f"log writer process exited with {self.returncode}"
        error = self._error or last.get("error")
        self._health = LogHealth(
            degraded=error is not None, error=error,
            records_written=int(last.get("records_written", 0)),
            records_dropped=self._dropped + int(last.get("records_dropped", 0)),
            records_lost=int(last.get("records_lost", 0)),
            records_unencodable=self._unencodable + int(last.get("records_unencodable", 0)),
            bytes_written=int(last.get("bytes_written", 0)), flushes=int(last.get("flushes", 0)),
            fsyncs=int(last.get("fsyncs", 0)), queue_depth=len(self._pending))
        return self._health

    def poll(self) -> int | None:
        """The child's exit status, None while it runs."""
        if self.returncode is None:
            with contextlib.suppress(ChildProcessError):
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                if pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def cpu_s(self) -> float | None:
        """The child's CPU time so far [s] (user and system), None once it is gone."""
        try:
            fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> LogHealth:
        """Close the pipe and wait up to ``timeout_s`` [s] for the child to finish the file
        (summary, footer); a child that takes longer (a hung disk) is left to finish alone,
        and ``read_log`` recovers its complete chunks meanwhile."""
        if not self._closed:
            self._closed = True
            if self._pending:
                os.set_blocking(self._fd, True)
                with contextlib.suppress(OSError):
                    os.write(self._fd, self._pending)
                self._pending = b""
            os.close(self._fd)
            deadline_s = time.monotonic() + timeout_s
            while self.poll() is None and time.monotonic() < deadline_s:
                self.health()  # keeps its pipe from filling while the child finishes
                time.sleep(WRITER_PERIOD_S / 4)
        self._health = None  # the final report, read now
        return self.health()


# --- the child ---------------------------------------------------------------------------------
def _health_line(writer: LogWriter) -> bytes:
    return json.dumps(dataclasses.asdict(writer.health())).encode() + b"\n"


def child_main(path: str, settings_json: str) -> int:
    """Write the records arriving on stdin to ``path`` until stdin closes; health lines to
    stdout."""
    # systemd's stop and a terminal's Ctrl-C signal the whole group: this process ends when
    # the service closes the pipe, after the service has written its last records.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    settings = json.loads(settings_json)
    fifo = int(settings.pop("fifo_priority"))
    if fifo:
        with contextlib.suppress(OSError):  # not permitted: SCHED_OTHER, still written
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
    # This side may wait for its writer thread: the pipe is the buffer, and the service's side
    # is the one that drops (and counts) when it is full.
    writer = LogWriter(path, LogWriterConfig(**{**settings, "drop_when_full": False}))
    os.set_blocking(0, False)
    os.set_blocking(1, False)
    buf = bytearray()
    ended = False
    while not ended:
        time.sleep(WRITER_PERIOD_S)
        while True:
            try:
                chunk = os.read(0, READ_BYTES)
            except BlockingIOError:
                break
            if not chunk:
                ended = True
                break
            buf += chunk
        used = 0
        while len(buf) - used >= FRAME.size:
            length, topic, log_time_ns = FRAME.unpack_from(buf, used)
            end = used + FRAME.size + length
            if end > len(buf):
                break
            writer.write_encoded(TOPICS[topic], log_time_ns, bytes(buf[used + FRAME.size:end]))
            used = end
        del buf[:used]
        with contextlib.suppress(BlockingIOError, BrokenPipeError):
            os.write(1, _health_line(writer))
    writer.close()
    with contextlib.suppress(OSError):
        os.write(1, _health_line(writer))
    return 0


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1], sys.argv[2]))
