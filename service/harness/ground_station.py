"""A real ground station against the service: MAVProxy (the ArduPilot ground station) as a
subprocess with its commands on stdin, as a user types them, and `uavbrake service` in its own
process on two loopback UDP ports. For the ground-station test and ``uavbrake bench --only
ground-station``; MAVProxy is a test dependency (requirements.lock), not the service's."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from service.config import load_service_config
from service.core import controllers
from service.daemon.param_table import ParamTable

WAIT_S = 30.0
"""The longest any step may take on a slow, shared machine [s] (each takes well under 1 s on
an idle one; the fetch's figure is in docs/benchmarks.md)."""


def parameter_count() -> int:
    """How many parameters the shipped config's service offers."""
    cfg = load_service_config()
    name = cfg.controller.name
    return len(ParamTable(name, controllers.controller_class(name),
                          controllers.load_gains(name), cfg).ids)


class ServiceProcess:
    """`uavbrake service` on two loopback ports (the autopilot's, the ground station's), with
its log, its stderr (one file per start) and its stored parameters (``params.json``) in
``tmp``."""

    def __init__(self, tmp: Path, autopilot_port: int, gcs_port: int) -> None:
        self.args = [sys.executable, "-m", "service.app.cli", "service",
                     "--set", f"mavlink.connection=udpin:127.0.0.1:{autopilot_port}",
                     "--set", f"mavlink.gcs_connection=udpin:127.0.0.1:{gcs_port}",
                     "--set", f"mavlink.param_file={tmp / 'params.json'}",
                     "--set", f"can.channel=gcs-test-{gcs_port}",
                     "--log-dir", str(tmp / "logs")]
        self.gcs_port = gcs_port
        self.tmp = tmp
        self.starts = 0
        self.stderr_path = tmp / "service-0.log"
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> None:
        self.starts += 1
        self.stderr_path = self.tmp / f"service-{self.starts}.log"
        with self.stderr_path.open("w") as stderr:
            self.proc = subprocess.Popen(self.args, stdout=subprocess.DEVNULL, stderr=stderr,
                                         text=True, start_new_session=True)

    def up_line(self) -> str:
        """The start-up line, once it is written."""
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            for line in self.stderr_path.read_text().splitlines():
                if " Hz up, " in line:
                    return line
            assert self.proc is not None and self.proc.poll() is None, \
                self.stderr_path.read_text()[-2000:]
            time.sleep(0.05)
        raise AssertionError(f"no start-up line: {self.stderr_path.read_text()[-2000:]}")

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(timeout=WAIT_S)


class MavProxy:
    """mavproxy.py as a user runs it; ``expect`` waits for a line printed after the last
    command."""

    def __init__(self, gcs_port: int, state_dir: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "MAVProxy.mavproxy",
             f"--master=udpout:127.0.0.1:{gcs_port}", "--target-system", "1",
             "--target-component", "191", f"--state-basedir={state_dir}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=state_dir, start_new_session=True)
        self.lines: queue.Queue[tuple[float, str]] = queue.Queue()
        """(monotonic time it was read [s], line)."""
        self.seen: list[str] = []
        self.command_time_s = 0.0
        """When the last command was written [s, monotonic]."""
        self.line_time_s = 0.0
        """When the line ``expect`` last matched was read [s, monotonic]."""
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            for line in raw.replace("MAV> ", "\n").splitlines():
                if line.strip():
                    self.lines.put((time.monotonic(), line.rstrip()))

    def command(self, text: str) -> None:
        self.seen.clear()
        assert self.proc.stdin is not None
        self.command_time_s = time.monotonic()
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str) -> re.Match[str]:
        """The first line since the last command that matches ``pattern``."""
        for line in self.seen:
            if (m := re.search(pattern, line)) is not None:
                return m
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            try:
                self.line_time_s, line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if (m := re.search(pattern, line)) is not None:
                return m
        raise AssertionError(f"MAVProxy printed no line matching {pattern!r}; since the last "
                             f"command: {self.seen[-30:]}")

    def shown(self, name: str) -> float:
        """``param show NAME``: the value MAVProxy holds."""
        self.command(f"param show {name}")
        return float(self.expect(rf"^{name}\s+(\S+)$").group(1))

    def fetch(self, count: int) -> float:
        """``param fetch``: the time from the command to ``Received COUNT parameters (ftp)``
        [s]."""
        self.command("param fetch")
        self.expect(rf"Received {count} parameters \(ftp\)")
        return self.line_time_s - self.command_time_s

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=WAIT_S)
