"""The outgoing MAVLink signing timestamp, kept across restarts (``[mavlink]
signing_timestamp_file``).

A receiver rejects a signed message whose timestamp is not newer than the last one of the same
stream, so a timestamp must never be reused. Starting from the wall clock is not enough on a
companion computer without a real-time clock: it may boot with its clock behind the last run's
timestamps until NTP or GNSS sets it, and every message it signs until then is a replay to the
autopilot. So the service reserves timestamps ahead. Before it signs anything it persists
``start + RESERVE_TICKS``; it extends the reservation, off the control thread, whenever its
timestamp comes within half of it. After any stop, a SIGKILL or a power cut included, the next
start takes ``max(clock, reserved + 1)``, above every timestamp the last run used.

One gap: an incoming signed message with a newer timestamp moves ours up to it (pymavlink),
and a jump of more than half the reserve followed by a crash before the next extension leaves
the reservation behind. The peer that sent that timestamp sends newer ones, which move ours
up again, so such a stream recovers with the peer's next message.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

RESERVE_TICKS = 6_000_000
"""How far ahead the reservation runs [10 us ticks]: 60 s. The service signs a few dozen
messages a second (+1 tick each), but an autopilot's signed messages move our timestamp along
its own clock (100,000 ticks a second), so this is about 30 s between extensions at worst."""


class SigningStoreError(Exception):
    """The timestamp file cannot be read or written; the message names it."""


class SigningTimestampStore:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.reserved_ticks = 0
        """The highest timestamp persisted so far [ticks]."""
        self.error: str | None = None
        """The last background write's failure, for the control thread to report."""
        self._writing = False

    def load(self) -> int | None:
        """The persisted reservation, or None when there is no file (a first start)."""
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as e:
            raise SigningStoreError(f"signing timestamp file {self.path}: {e}") from None
        try:
            value = int(text.strip())
        except ValueError:
            raise SigningStoreError(f"signing timestamp file {self.path}: expected one integer "
                                    f"(10 us ticks since 2015-01-01), got {text[:40]!r}") from None
        if value < 0:
            raise SigningStoreError(f"signing timestamp file {self.path}: {value} is negative")
        return value

    def reserve(self, timestamp: int) -> None:
        """Persist ``timestamp + RESERVE_TICKS`` atomically (a temporary file, fsync, rename,
        fsync of the directory): a power cut leaves the old reservation or the new one."""
        value = timestamp + RESERVE_TICKS
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            with tmp.open("w", encoding="ascii") as f:
                f.write(f"{value}\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
            fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as e:
            raise SigningStoreError(f"signing timestamp file {self.path}: cannot write: "
                                    f"{e.strerror}") from None
        self.reserved_ticks = value

    def extend(self, current: int) -> threading.Thread | None:
        """If ``current`` (the next outgoing timestamp) is within half the reserve of the
        reservation, reserve again from it on a new thread and return that thread; None if
        not needed or a write is still running. A failure lands in ``error``."""
        if self._writing or current + RESERVE_TICKS // 2 <= self.reserved_ticks:
            return None
        self._writing = True

        def write() -> None:
            try:
                self.reserve(current)
                self.error = None
            except SigningStoreError as e:
                self.error = str(e)
            finally:
                self._writing = False

        t = threading.Thread(target=write, daemon=True, name="signing-store")
        t.start()
        return t
