"""``sd_notify`` for a service under systemd (READY, STATUS, WATCHDOG pings)."""

from __future__ import annotations

import contextlib
import os
import socket


class SdNotify:
    """``sd_notify`` over ``$NOTIFY_SOCKET`` (a datagram socket); a no-op without one."""

    def __init__(self, path: str | None = None) -> None:
        self.path = path if path is not None else os.environ.get("NOTIFY_SOCKET", "")
        self._sock: socket.socket | None = None
        if self.path:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            # Never blocks: a reader that does not drain the socket (a test harness; systemd
            # always does) costs a lost notification, not a stalled loop.
            self._sock.setblocking(False)
        usec = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_period_s = int(usec) / 2e6 if usec.isdigit() else 0.0
        """Half of systemd's WatchdogSec, the usual ping period; 0 without a watchdog."""

    def notify(self, text: str) -> None:
        if self._sock is None:
            return
        address = "\0" + self.path[1:] if self.path.startswith("@") else self.path
        with contextlib.suppress(OSError):
            self._sock.sendto(text.encode(), address)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
