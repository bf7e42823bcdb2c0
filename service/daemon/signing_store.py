"""The outgoing MAVLink signing timestamp, kept across restarts (``[mavlink]
signing_timestamp_file``).

A receiver rejects a signed message whose timestamp is not newer than the last one of the same
stream, so a timestamp must never be reused. Starting from the wall clock is not enough on a
companion computer without a real-time clock: it may boot with its clock behind the last run's
timestamps until NTP or GNSS sets it, and every message it signs until then is a replay to the
autopilot.

The file holds the highest timestamp the service may have used. Before it signs anything the
service writes ``start + RESERVE_TICKS`` there; once a second (with the heartbeat, off the
control thread) it writes ``current + RESERVE_TICKS`` again when its timestamp has come within
half of that; at a clean stop it writes the last one it used. The next start signs from
``max(clock, file + 1)``: above everything the last run used, a SIGKILL or a power cut
included.

Not too far ahead either: pymavlink (and so this service) rejects a new incoming stream whose
timestamp is more than 60 s behind our own, and after a restart every stream is new. So the
reserve is short (2 s) and a clean stop gives it back: a crash-restart puts us at most 2 s
ahead of where the last run was, a clean one not at all, and systemd's 20 restarts in 10 s
stay well inside the 60 s.

One gap: an incoming signed message with a newer timestamp moves ours up to it (pymavlink),
and a crash before the next extension then leaves the file behind what was used. The first
messages after the restart may be rejected as replays by that peer until its next message
moves ours up again, which its next message does.
"""

from __future__ import annotations

import threading
from pathlib import Path

from service.runtime.atomic_file import write_atomically

RESERVE_TICKS = 200_000
"""How far ahead of the next timestamp the file runs [10 us ticks]: 2 s. The service signs a
few dozen messages a second (+1 tick each); an autopilot's signed messages move our timestamp
along its clock, 100,000 ticks a second, so the once-a-second extension keeps ahead of that."""

MAX_TIMESTAMP = 2**48 - 1
"""The signature's timestamp field is 48 bits; a larger one would wrap (or, past 2^64, make
pymavlink's packing raise on every signed send)."""


class SigningStoreError(Exception):
    """The timestamp file cannot be read or written, or holds nonsense; the message names it."""


class SigningTimestampStore:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.reserved_ticks = 0
        """The value last written [ticks]: no timestamp above it has been used."""
        self.error: str | None = None
        """The last background write's failure (None after a success), for the control
        thread to report."""
        self._thread: threading.Thread | None = None
        """The last extension's writer."""

    def load(self) -> int | None:
        """The highest timestamp the last run may have used, or None when there is no file
        (a first start)."""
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
        if not 0 <= value <= MAX_TIMESTAMP - RESERVE_TICKS - 1:
            raise SigningStoreError(f"signing timestamp file {self.path}: {value} is outside "
                                    f"0..{MAX_TIMESTAMP - RESERVE_TICKS - 1}")
        return value

    def reserve(self, next_timestamp: int) -> None:
        """Write ``next_timestamp + RESERVE_TICKS``: timestamps up to it may now be used."""
        self._write(next_timestamp + RESERVE_TICKS)

    def close(self, last_timestamp: int) -> None:
        """At a clean stop: wait for an extension still writing, then write the last
        timestamp used, giving the reserve back."""
        if self._thread is not None:
            self._thread.join()
        self._write(last_timestamp)

    def _write(self, value: int) -> None:
        """Atomically (a temporary file, fsync, rename, fsync of the directory): a power cut
        leaves the old value or the new one."""
        if not 0 <= value <= MAX_TIMESTAMP:
            raise SigningStoreError(f"signing timestamp file {self.path}: {value} does not fit "
                                    f"the 48-bit timestamp")
        try:
            write_atomically(self.path, f"{value}\n")
        except OSError as e:
            raise SigningStoreError(f"signing timestamp file {self.path}: cannot write: "
                                    f"{e.strerror}") from None
        self.reserved_ticks = value

    def extend(self, current: int) -> threading.Thread | None:
        """If ``current`` (the next outgoing timestamp) is within half the reserve of the
        file's value, reserve again from it on a new thread and return that thread; None if
        not needed or a write is still running. A failure lands in ``error``."""
        busy = self._thread is not None and self._thread.is_alive()
        if busy or current + RESERVE_TICKS // 2 <= self.reserved_ticks:
            return None

        def write() -> None:
            try:
                self.reserve(current)
                self.error = None
            except SigningStoreError as e:
                self.error = str(e)

        t = threading.Thread(target=write, daemon=True, name="signing-store")
        try:
            t.start()
        except RuntimeError as e:  # no thread to be had: try again at the next heartbeat
            self.error = f"signing timestamp file {self.path}: no thread for the write ({e})"
            return None
        self._thread = t
        return t
