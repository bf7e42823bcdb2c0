"""A real ground station against `uavbrake service`: MAVProxy (the ArduPilot ground station,
pinned in requirements.lock) as a subprocess with its commands on stdin, as a user types them,
against the service in its own process on loopback UDP. It fetches the parameters (by MAVLink
FTP), shows them, sets one and reads it back, sees a refusal explained, finds the values again
after a restart and after a SIGKILL, and saves and loads a `.parm` file, one with the names
before the parameter table too."""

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

import pytest

from service.config import load_service_config
from service.core import controllers
from service.daemon.param_table import ParamTable
from service.harness.in_process import free_udp_port

pytest.importorskip("MAVProxy.mavproxy", reason="MAVProxy is not installed: it is pinned in "
                    "requirements.lock, which ./run installs")
pytestmark = pytest.mark.slow

WAIT_S = 30.0
"""The longest any step may take on a slow, shared machine [s] (each takes well under 1 s on
an idle one; the fetch's figure is in docs/benchmarks.md)."""


def _parameter_count() -> int:
    cfg = load_service_config()
    name = cfg.controller.name
    return len(ParamTable(name, controllers.controller_class(name),
                          controllers.load_gains(name), cfg).ids)


class ServiceProcess:
    """`uavbrake service` on two loopback ports, storing parameters in ``param_file``."""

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
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> None:
        self.starts += 1
        self.stderr_path = self.tmp / f"service-{self.starts}.log"
        self.proc = subprocess.Popen(self.args, stdout=subprocess.DEVNULL,
                                     stderr=self.stderr_path.open("w"), text=True,
                                     start_new_session=True)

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
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            for line in raw.replace("MAV> ", "\n").splitlines():
                if line.strip():
                    self.lines.put(line.rstrip())

    def command(self, text: str) -> None:
        self.seen.clear()
        assert self.proc.stdin is not None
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
                line = self.lines.get(timeout=0.1)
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

    def fetch(self, count: int) -> None:
        self.command("param fetch")
        self.expect(rf"Received {count} parameters \(ftp\)")

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=WAIT_S)


def test_mavproxy_fetches_sets_and_keeps_parameters_across_restarts(tmp_path: Path) -> None:
    count = _parameter_count()
    service = ServiceProcess(tmp_path, free_udp_port(), free_udp_port())
    service.start()
    assert "0 stored param values applied" in service.up_line()
    gcs = MavProxy(service.gcs_port, tmp_path)
    try:
        # 1. The parameters, by MAVLink FTP (MAVProxy fetches at connection and on command).
        gcs.expect(rf"Received {count} parameters \(ftp\)")
        gcs.fetch(count)
        gcs.command("param show BRK_*")
        names = set()
        while len(names) < count:
            names.add(gcs.expect(r"^(BRK_\w+)\s+-?[0-9.e+-]+$").group(1))
            gcs.seen.clear()
        # 2. A set, read back.
        gcs.command("param set BRK_K1 45")
        gcs.expect(r"AP: param BRK_K1 = 45$")
        assert gcs.shown("BRK_K1") == 45.0
        # 3. A refusal, explained.
        gcs.command("param set BRK_SLIP_MAX 7")
        gcs.expect(r"AP: BRK_SLIP_MAX = 7 refused: max 0\.6$")
        assert gcs.shown("BRK_SLIP_MAX") == 0.5
        gcs.command("param set BRK_LOOP_HZ 1000")
        gcs.expect(r"AP: param BRK_LOOP_HZ = 1000 at next start$")
        # 5a. A .parm file saved.
        saved = tmp_path / "day.parm"
        gcs.command(f"param save {saved}")
        gcs.expect(r"Saved \d+ parameters to")
        assert re.search(r"^BRK_K1\s+45", saved.read_text(), re.M)
        # 4. A restart, then a SIGKILL and a restart: the values are there, and the restart
        # parameter is in force.
        service.stop()
        service.start()
        up = service.up_line()
        assert "1000 Hz up" in up and "2 stored param values applied" in up
        gcs.fetch(count)
        assert gcs.shown("BRK_K1") == 45.0 and gcs.shown("BRK_LOOP_HZ") == 1000.0
        gcs.command("param set BRK_K2 120")
        gcs.expect(r"AP: param BRK_K2 = 120$")
        service.stop(signal.SIGKILL)
        service.start()
        assert "3 stored param values applied" in service.up_line()
        gcs.fetch(count)
        assert gcs.shown("BRK_K2") == 120.0 and gcs.shown("BRK_K1") == 45.0
        # 5b. The saved file loads: BRK_K1 and BRK_K2 go back to its values.
        gcs.command("param set BRK_K1 50")
        gcs.expect(r"AP: param BRK_K1 = 50$")
        gcs.command(f"param load {saved}")
        gcs.expect(r"AP: param BRK_K1 = 45$")
        gcs.expect(rf"Loaded {count} parameters from")
        assert gcs.shown("BRK_K1") == 45.0
        # A .parm file with the names before the table loads too (forceload: MAVProxy's load
        # skips names it did not fetch).
        legacy = tmp_path / "legacy.parm"
        legacy.write_text("K1_PER_S 41\n")
        gcs.command(f"param forceload {legacy}")
        gcs.expect(r"AP: param K1_PER_S is now BRK_K1$")
        gcs.expect(r"AP: param BRK_K1 = 41$")
        gcs.fetch(count)
        assert gcs.shown("BRK_K1") == 41.0
    finally:
        gcs.close()
        service.stop(signal.SIGKILL)
