"""The warm standby: two ``uavbrake service`` processes, one of which commands the EMAs.

With ``[loop] primary_lock_file`` set, each process takes an exclusive ``flock`` on that file
before it opens its buses. The one that gets it is the primary; the other, fully imported, waits
on the lock as the standby. The kernel releases the lock only when the primary's process is
gone (exit, crash, SIGKILL), so liveness is the kernel's word and never a timeout: a primary
that is alive but stalled keeps the lock, and there is never a second commander (a stalled
primary is the systemd watchdog's business). While it waits the standby pings the watchdog
itself; it opens no MAVLink endpoint and no CAN bus, so it neither holds the primary's UDP
ports nor reads a backlog of stale frames when it takes over (docs/service.md#warm-standby).
"""

from __future__ import annotations

import fcntl
import os
import threading
from collections.abc import Callable
from enum import StrEnum
from pathlib import Path

from protocols.errors import ConfigError
from service.runtime.sdnotify import SdNotify

Say = Callable[[str], None]


class Role(StrEnum):
    """What a service process is, in its start-up line and BRAKE_STATUS ``role``."""

    SOLE = "sole"
    """No ``primary_lock_file``: the only service, as without a standby."""
    PRIMARY = "primary"
    """It took the lock at its start."""
    TOOK_OVER = "took-over"
    """It waited as the standby and took over when the primary's process was gone."""


class PrimaryLock:
    """The exclusive ``flock`` on ``path``, held while this process lives."""

    def __init__(self, path: Path) -> None:
        try:
            self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        except OSError as e:
            raise ConfigError(f"[loop] primary_lock_file {path}: {e.strerror}") from None
        self.path = path

    def try_take(self) -> bool:
        """Take the lock if it is free; False if another process holds it."""
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def wait(self, notifier: SdNotify) -> None:
        """Block until the lock is ours (the primary's process is gone), pinging systemd's
        watchdog meanwhile where there is one: a thread blocks in ``flock``, this one waits
        on it."""
        taken = threading.Event()

        def take() -> None:
            fcntl.flock(self._fd, fcntl.LOCK_EX)
            taken.set()

        threading.Thread(target=take, name="primary-lock", daemon=True).start()
        period_s = notifier.watchdog_period_s
        while not taken.wait(period_s if period_s > 0.0 else None):
            notifier.notify("WATCHDOG=1")


def take_role(lock_file: str, notifier: SdNotify, say: Say) -> tuple[Role, PrimaryLock | None]:
    """This process's role, and the lock it holds (keep it: closing it frees the lock).
    Without ``lock_file``: SOLE. Else PRIMARY if the lock is free, or, after waiting as the
    standby, TOOK_OVER."""
    if not lock_file:
        return Role.SOLE, None
    lock = PrimaryLock(Path(lock_file))
    if lock.try_take():
        return Role.PRIMARY, lock
    say(f"uavbrake standby: waiting for the primary (lock {lock_file} held)")
    notifier.notify("READY=1\nSTATUS=standby: waiting for the primary")
    lock.wait(notifier)
    return Role.TOOK_OVER, lock

