"""The emulator and the service as two ``uavbrake`` processes on real buses: the harness of the
cross-process tests (tests/service/landing_processes.py, tests/reliability/
kill_restart_processes.py) and of ``uavbrake bench --only service`` and ``--only soak``. The
same landing in one process is ``service.harness.in_process``.

``Buses`` says where the two meet (MAVLink on a UDP loopback port, a CAN interface and
channel). ``ServiceProcess`` starts ``uavbrake service`` with ``NOTIFY_SOCKET`` on a
``NotifySocket``, waits for its READY=1 (``wait_ready``: an error with its exit status and
stderr if it exits first or never says it) and stops it (``stop``: SIGTERM, reaped with its
resource usage). ``emulator_argv`` is the matching ``uavbrake emulator`` command (with the
service's signing key file, ``service_signing_key_file``, when it signs) and ``run_emulator``
runs it to its end. For udp_multicast, run all of it inside a private network
namespace (``service.harness.namespaces``); for socketcan, on vcan.
"""

from __future__ import annotations

import math
import os
import resource
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from service.config import DEFAULT_CONFIG, load_service_config
from service.harness.in_process import free_udp_port

UAVBRAKE = (sys.executable, "-m", "service.app.cli")
"""The ``uavbrake`` command line of this interpreter."""
READY_TIMEOUT_S = 120.0
"""Longest wait for a service's READY=1 [s] (a loaded CI machine takes seconds to import)."""
STOP_TIMEOUT_S = 20.0
"""Longest wait for a service to exit after SIGTERM before it is killed [s]."""
STDERR_TAIL_CHARS = 2000
"""How much of a process's stderr an error quotes [characters]."""


@dataclass(frozen=True, slots=True)
class Buses:
    """Where the emulator and the service meet."""

    mavlink_port: int
    """UDP port on 127.0.0.1: the service listens (``udpin``), the emulator sends (``udpout``)."""
    can_interface: str
    """python-can interface: ``udp_multicast`` (in a private network namespace), ``socketcan``."""
    can_channel: str
    """A udp_multicast group, or a SocketCAN interface such as ``vcan0``."""

    @classmethod
    def on_loopback(cls, can_interface: str, can_channel: str) -> Buses:
        """MAVLink on a free loopback port, CAN on ``can_interface`` ``can_channel``."""
        return cls(free_udp_port(), can_interface, can_channel)

    def service_settings(self) -> list[str]:
        """The service's ``--set`` items for these buses."""
        return [f"mavlink.connection=udpin:127.0.0.1:{self.mavlink_port}",
                f"can.interface={self.can_interface}", f"can.channel={self.can_channel}"]


def service_signing_key_file(settings: Sequence[str], config: Path = DEFAULT_CONFIG) -> str:
    """The ``[mavlink] signing_key_file`` of a ``ServiceProcess`` started with ``settings``
    over ``config`` (empty: it does not sign), for the emulator that plays its autopilot."""
    return load_service_config(config, list(settings)).mavlink.signing_key_file


def emulator_argv(buses: Buses, scenario: str, rate_hz: float, *, sched_fifo_priority: int = 0,
                  result: Path | None = None, command_timeout_s: float | None = None,
                  signing_key_file: str = "") -> list[str]:
    """``uavbrake emulator`` landing ``scenario`` once on ``buses`` at ``rate_hz``; it prints
    its result as JSON (and writes it to ``result``, if given). ``signing_key_file``: the
    service's (``service_signing_key_file``), so that the emulator signs as the autopilot
    does; empty: unsigned."""
    return [*UAVBRAKE, "emulator", "--scenario", scenario,
            "--mavlink", f"udpout:127.0.0.1:{buses.mavlink_port}",
            "--can-interface", buses.can_interface, "--can-channel", buses.can_channel,
            "--rate-hz", f"{rate_hz:g}", "--sched-fifo-priority", str(sched_fifo_priority),
            *(["--result", str(result)] if result is not None else []),
            *(["--command-timeout-s", f"{command_timeout_s:g}"]
              if command_timeout_s is not None else []),
            *(["--signing-key-file", signing_key_file] if signing_key_file else [])]


def run_emulator(argv: Sequence[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    """Run the emulator ``argv`` to its end; one that runs past ``timeout_s`` is killed and
    reported with exit status -9 and ``TIMEOUT`` before its stderr."""
    try:
        return subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout_s,
                              check=False)
    except subprocess.TimeoutExpired as e:
        stderr = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
        return subprocess.CompletedProcess(list(argv), -9, "", f"TIMEOUT\n{stderr}")


class NotifySocket:
    """The systemd notification socket the services say READY=1 on (``$NOTIFY_SOCKET``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(1.0)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> NotifySocket:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ServiceProcess:
    """One ``uavbrake service`` process on ``buses``, logging to ``log_dir``, its stderr in
    ``stderr_path``. ``settings`` (``SECTION.KEY=VALUE``) come after the buses', so they win."""

    def __init__(self, buses: Buses, settings: Sequence[str], log_dir: Path,
                 notify: NotifySocket, stderr_path: Path, config: Path = DEFAULT_CONFIG) -> None:
        self.notify = notify
        self.stderr_path = stderr_path
        self.rusage: resource.struct_rusage | None = None
        """The reaped process's resource usage (``stop``), None before or if unknown."""
        items = [*buses.service_settings(), *settings]
        self.started_s = time.monotonic()
        with stderr_path.open("w") as err:
            self.popen = subprocess.Popen(
                [*UAVBRAKE, "service", "--config", str(config),
                 *(a for item in items for a in ("--set", item)), "--log-dir", str(log_dir)],
                env={**os.environ, "NOTIFY_SOCKET": str(notify.path)}, stderr=err)

    def stderr(self) -> str:
        """The end of what the service wrote to stderr."""
        return self.stderr_path.read_text()[-STDERR_TAIL_CHARS:]

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> float:
        """Until the service says READY=1; returns the time from its start [s]. A service
        that exits first, or never says it, raises RuntimeError with its stderr."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.popen.poll() is not None:
                raise RuntimeError(f"the service exited ({self.popen.returncode}) before "
                                   f"READY=1: {self.stderr()}")
            try:
                if b"READY=1" in self.notify.sock.recv(256):
                    return time.monotonic() - self.started_s
            except TimeoutError:
                continue
        raise RuntimeError(f"the service did not say READY=1 in {timeout_s:g} s: "
                           f"{self.stderr()}")

    def stop(self, sig: signal.Signals = signal.SIGTERM, timeout_s: float = STOP_TIMEOUT_S
             ) -> int:
        """Send ``sig`` (if it still runs) and reap it, killing it after ``timeout_s``;
        returns its exit status (-N: killed by signal N) and keeps its ``rusage``."""
        if self.popen.returncode is not None:
            return self.popen.returncode
        # os.kill, not Popen.send_signal: that one reaps a service that has already exited,
        # and its rusage with it (a signal to a zombie is harmless).
        os.kill(self.popen.pid, sig)
        deadline = time.monotonic() + timeout_s
        while True:
            pid, status, usage = os.wait4(self.popen.pid, os.WNOHANG)
            if pid:
                self.popen.returncode = os.waitstatus_to_exitcode(status)
                self.rusage = usage
                return self.popen.returncode
            if time.monotonic() >= deadline:
                self.popen.kill()
                deadline = math.inf
            time.sleep(0.01)
