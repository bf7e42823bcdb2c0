"""MAVLink FTP as data: the payload of FILE_TRANSFER_PROTOCOL (message 110), and the packed
parameter file ``@PARAM/param.pck``. Pure codecs, no I/O.

References (public): "File Transfer Protocol (FTP)", https://mavlink.io/en/services/ftp.html
(the payload header, opcodes, NAK error codes, burst reads), and "Parameters over MAVLink FTP"
in https://mavlink.io/en/services/parameter_ext.html and ArduPilot's
``libraries/GCS_MAVLink/GCS_FTP.cpp`` / ``AP_Filesystem_Param.cpp`` (the param.pck layout).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from protocols.errors import ProtocolError

HEADER = struct.Struct("<HBBBBBBI")
"""seq, session, opcode, size, req_opcode, burst_complete, padding, offset: 12 bytes."""
PAYLOAD_BYTES = 251
"""FILE_TRANSFER_PROTOCOL's payload field [bytes]."""
MAX_DATA_BYTES = PAYLOAD_BYTES - HEADER.size
"""Data bytes after the header: 239."""


class Opcode(IntEnum):
    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    ACK = 128
    NAK = 129


class FtpError(IntEnum):
    """The first data byte of a NAK."""

    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


@dataclass(frozen=True, slots=True)
class FtpPayload:
    seq: int
    session: int
    opcode: int
    req_opcode: int
    burst_complete: bool
    offset: int
    data: bytes
    """``size`` bytes; for a request that names a file, the path (UTF-8, no terminator)."""
    size: int = -1
    """The header's size field: ``len(data)`` unless given (a burst read's request carries its
    burst size there, and no data)."""

    def encode(self) -> bytes:
        """The 251-byte payload field."""
        if len(self.data) > MAX_DATA_BYTES:
            raise ProtocolError(f"FTP data of {len(self.data)} bytes > {MAX_DATA_BYTES}")
        size = len(self.data) if self.size < 0 else self.size
        head = HEADER.pack(self.seq & 0xFFFF, self.session & 0xFF, self.opcode, size,
                           self.req_opcode, int(self.burst_complete), 0, self.offset)
        return (head + self.data).ljust(PAYLOAD_BYTES, b"\0")


def decode(payload: bytes | Sequence[int]) -> FtpPayload:
    """A FILE_TRANSFER_PROTOCOL payload; ProtocolError if shorter than the header or its size
    exceeds the data that follows."""
    raw = bytes(payload)
    if len(raw) < HEADER.size:
        raise ProtocolError(f"FTP payload of {len(raw)} bytes < the {HEADER.size}-byte header")
    seq, session, opcode, size, req_opcode, burst, _pad, offset = HEADER.unpack_from(raw)
    if size > min(MAX_DATA_BYTES, len(raw) - HEADER.size):
        raise ProtocolError(f"FTP size {size} > the {len(raw) - HEADER.size} data bytes")
    return FtpPayload(seq, session, opcode, req_opcode, bool(burst), offset,
                      raw[HEADER.size:HEADER.size + size], size)


def path_of(request: FtpPayload) -> str:
    """The path a request names (NUL-terminated or not)."""
    return request.data.split(b"\0", 1)[0].decode("utf-8", errors="replace")


PARAM_PCK_MAGIC = 0x671B
PARAM_PCK_MAGIC_DEFAULTS = 0x671C
PCK_FLOAT = 4
"""param.pck's type code for a 32-bit float (its own codes: 1 int8, 2 int16, 3 int32, 4 float;
not MAV_PARAM_TYPE)."""
_PCK_HAS_DEFAULT = 1
_NAME_BYTES = 16


def encode_param_pck(entries: Sequence[tuple[str, float, float | None]]) -> bytes:
    """``@PARAM/param.pck``: (name, value, default or None) in name order, every value a
    float. With any default, the file has the defaults magic and each entry with a default
    carries it after the value. Names share their common prefix with the one before (at most
    15 characters), as ArduPilot packs them."""
    with_defaults = any(default is not None for _, _, default in entries)
    out = bytearray(struct.pack("<HHH", PARAM_PCK_MAGIC_DEFAULTS if with_defaults
                                else PARAM_PCK_MAGIC, len(entries), len(entries)))
    last = b""
    for name, value, default in entries:
        raw = name.encode("ascii")
        if not 1 <= len(raw) <= _NAME_BYTES:
            raise ProtocolError(f"parameter name {name!r}: 1..{_NAME_BYTES} characters")
        common = 0
        while common < min(len(raw) - 1, len(last), 15) and raw[common] == last[common]:
            common += 1
        suffix = raw[common:]
        flags = _PCK_HAS_DEFAULT if with_defaults and default is not None else 0
        out += bytes([PCK_FLOAT | flags << 4, (len(suffix) - 1) << 4 | common]) + suffix
        out += struct.pack("<f", value)
        if flags:
            out += struct.pack("<f", default)
        last = raw
    return bytes(out)
