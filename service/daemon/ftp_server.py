"""A read-only MAVLink FTP server (https://mavlink.io/en/services/ftp.html) for the files of
``ComponentFiles``, answered on the receive thread of the link that asked.

Supported: OpenFileRO (the ACK carries the file size), ReadFile, BurstReadFile, ListDirectory
of the root, TerminateSession and ResetSessions; anything else gets a NAK UnknownCommand. A
reply echoes the request's session, takes the request's sequence number plus one (each packet
of a burst one more), and is addressed to the sender. A file is read whole when it is opened,
so a session reads one consistent version of it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

from protocols import mavlink_ftp as ftp
from protocols.errors import ProtocolError
from protocols.mavlink_ftp import FtpError, FtpPayload, Opcode

BURST_PACKETS = 16
"""At most this many packets answer one BurstReadFile (about 4 kB): on a serial link the
writes of one burst then fit the port's buffer, so the link's lock, which the control thread
takes for its own sends, is never held for long. The client asks for the rest from the offset
the burst ended at."""
MAX_SESSIONS = 4
"""Open files at once; another OpenFileRO gets NAK NoSessionsAvailable. A client that
vanishes without TerminateSession leaves its session open until a ResetSessions or another
open that reuses its id."""


@dataclass(slots=True)
class _Session:
    data: bytes


class FtpServer:
    """``read(path)``: a file's bytes or None; ``listing()``: (name, size) at the root."""

    def __init__(self, read: Callable[[str], bytes | None],
                 listing: Callable[[], list[tuple[str, int]]]) -> None:
        self.read = read
        self.listing = listing
        self._sessions: dict[int, _Session] = {}
        self._lock = threading.Lock()
        """Each link's receive thread may ask."""

    def handle(self, payload: bytes) -> list[bytes]:
        """The reply payloads to one request's payload (none to a reply, or to a payload
        too short to be one)."""
        with self._lock:
            return self._handle(payload)

    def _handle(self, payload: bytes) -> list[bytes]:
        try:
            req = ftp.decode(payload)
        except ProtocolError:
            return []
        if req.opcode in (Opcode.ACK, Opcode.NAK):
            return []
        if req.opcode == Opcode.OPEN_FILE_RO:
            return [self._open(req)]
        if req.opcode == Opcode.READ_FILE:
            return [self._read(req)]
        if req.opcode == Opcode.BURST_READ_FILE:
            return self._burst(req)
        if req.opcode == Opcode.LIST_DIRECTORY:
            return [self._list(req)]
        if req.opcode == Opcode.TERMINATE_SESSION:
            if self._sessions.pop(req.session, None) is None:
                return [_nak(req, FtpError.INVALID_SESSION)]
            return [_ack(req, b"")]
        if req.opcode == Opcode.RESET_SESSIONS:
            self._sessions.clear()
            return [_ack(req, b"")]
        return [_nak(req, FtpError.UNKNOWN_COMMAND)]

    def _open(self, req: FtpPayload) -> bytes:
        data = self.read(ftp.path_of(req))
        if data is None:
            return _nak(req, FtpError.FILE_NOT_FOUND)
        if req.session not in self._sessions and len(self._sessions) >= MAX_SESSIONS:
            return _nak(req, FtpError.NO_SESSIONS_AVAILABLE)
        self._sessions[req.session] = _Session(data)
        return _ack(req, len(data).to_bytes(4, "little"))

    def _read(self, req: FtpPayload) -> bytes:
        session = self._sessions.get(req.session)
        if session is None:
            return _nak(req, FtpError.INVALID_SESSION)
        if req.offset >= len(session.data):
            return _nak(req, FtpError.EOF, offset=req.offset)
        size = min(req.size or ftp.MAX_DATA_BYTES, ftp.MAX_DATA_BYTES)
        return _ack(req, session.data[req.offset:req.offset + size], offset=req.offset)

    def _burst(self, req: FtpPayload) -> list[bytes]:
        """The file from the request's offset, in chunks of the request's size, at most
        ``BURST_PACKETS`` of them: the last chunk has burst_complete set, and a short last chunk
        is the end of the file; where nothing is left, a NAK EndOfFile ends the burst."""
        session = self._sessions.get(req.session)
        if session is None:
            return [_nak(req, FtpError.INVALID_SESSION)]
        size = min(req.size or ftp.MAX_DATA_BYTES, ftp.MAX_DATA_BYTES)
        data, offset = session.data, req.offset
        out: list[bytes] = []
        ended = False
        while offset < len(data) and len(out) < BURST_PACKETS:
            chunk = data[offset:offset + size]
            ended = len(chunk) < size
            out.append(_ack(req, chunk, offset=offset, seq_step=len(out) + 1, burst=ended))
            offset += len(chunk)
        if not out:
            return [_nak(req, FtpError.EOF, offset=offset, burst=True)]
        if not ended:  # a full last chunk: the burst ends here, the client asks for more
            out[-1] = _ack(req, data[offset - size:offset], offset=offset - size,
                           seq_step=len(out), burst=True)
        return out

    def _list(self, req: FtpPayload) -> bytes:
        if ftp.path_of(req).strip("/") not in ("", "."):
            return _nak(req, FtpError.FILE_NOT_FOUND)
        data = listing_entries(self.listing(), req.offset)
        return _nak(req, FtpError.EOF) if data is None else _ack(req, data, offset=req.offset)


def _ack(req: FtpPayload, data: bytes, offset: int = 0, seq_step: int = 1,
         burst: bool = False) -> bytes:
    return FtpPayload(req.seq + seq_step, req.session, Opcode.ACK, req.opcode, burst, offset,
                      data).encode()


def _nak(req: FtpPayload, error: FtpError, offset: int = 0, seq_step: int = 1,
         burst: bool = False) -> bytes:
    return FtpPayload(req.seq + seq_step, req.session, Opcode.NAK, req.opcode, burst, offset,
                      bytes([error])).encode()


def listing_entries(entries: list[tuple[str, int]], offset: int) -> bytes | None:
    """ListDirectory's data from entry ``offset``: ``F<name>\\t<size>\\0`` per file, as many
    as fit; None when ``offset`` is past the last."""
    if offset >= len(entries):
        return None
    out = b""
    for name, size in entries[offset:]:
        item = f"F{name}\t{size}".encode() + b"\0"
        if len(out) + len(item) > ftp.MAX_DATA_BYTES:
            break
        out += item
    return out

