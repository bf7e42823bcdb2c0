"""Thin transports: a pymavlink connection carrying bytes, and a python-can bus.

The codecs live in ``protocols/``; this module only moves bytes, so the daemon and the
emulator share one way to open a link and one way to wait on it.
"""

from __future__ import annotations

import contextlib
import select
import threading
import time
from typing import Any

import can
from pymavlink import mavutil

from protocols import can_codec as cc
from protocols.errors import ConfigError, ProtocolError
from protocols.mavlink_codec import MavlinkEndpoint


class MavlinkLink:
    """One MAVLink link: pymavlink's transport (UDP, TCP, serial) with our endpoint's codec.

    ``send`` and ``poll`` may be called from different threads: packing and parsing share the
    endpoint (sequence numbers, signing timestamps), so both hold one short lock. On a UDP
    server (``udpin``) the transport's own reads and writes hold a second one: pymavlink adds
    each new peer to a set in ``recv`` that ``write`` iterates, so a peer that appears while
    another thread sends (a new autopilot or ground-station port) would raise in the sender.
    That socket does not block, so the lock is never held across a wait.
    """

    def __init__(self, connection: str, endpoint: MavlinkEndpoint) -> None:
        try:
            self.conn: Any = mavutil.mavlink_connection(connection, autoreconnect=True)
        except Exception as e:  # pymavlink raises bare OSError/SerialException/ValueError
            raise ConfigError(f"cannot open MAVLink connection {connection!r}: {e}") from None
        self.connection = connection
        self.endpoint = endpoint
        self._lock = threading.Lock()
        self._io_lock: threading.Lock | contextlib.nullcontext[None] = \
            threading.Lock() if getattr(self.conn, "udp_server", False) \
            else contextlib.nullcontext()
        self.bytes_in = 0
        self.bytes_out = 0
        self.send_errors = 0

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def poll(self, timeout_s: float) -> list[Any]:
        """Wait up to ``timeout_s`` for bytes; return the messages they complete."""
        fd = self.fileno()
        if fd is not None:
            try:
                readable, _, _ = select.select([fd], [], [], timeout_s)
            except (OSError, ValueError):  # closed under us (at shutdown): nothing to read
                time.sleep(timeout_s)
                return []
            if not readable:
                return []
        try:
            with self._io_lock:
                data = self.conn.recv(65535)
        except OSError:
            data = b""
        if not data:
            if fd is None:
                time.sleep(timeout_s)
            return []
        self.bytes_in += len(data)
        with self._lock:
            return self.endpoint.feed(bytes(data))

    def send(self, msg: Any) -> bool:
        """Pack and send one message; False (counted) if the transport refused it."""
        with self._lock:
            data = self.endpoint.pack(msg)
        try:
            with self._io_lock:
                self.conn.write(data)
        except OSError:
            self.send_errors += 1
            return False
        self.bytes_out += len(data)
        return True

    def close(self) -> None:
        self.conn.close()


def open_can_bus(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    """A python-can bus, with a readable error when the interface or channel is missing."""
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise ConfigError(f"cannot open CAN bus {interface}:{channel}: {e}") from None


def frame_kind(arbitration_id: int, is_extended_id: bool = False) -> cc.FrameKind | None:
    """The EMA frame kind of an id, None for a foreign id (extended ids never are EMA frames).
    udp_multicast delivers a sender's own frames back to it, so each end skips the kind it
    sends itself before validation."""
    if is_extended_id:
        return None
    try:
        return cc.parse_frame_id(arbitration_id)[0]
    except ProtocolError:
        return None
