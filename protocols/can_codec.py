"""The EMA's CAN frames (``protocols/ema.dbc``): pure encoders, decoders and a receiver validator.

Standard 11-bit ids; the wheel's node id 0..3 is the low bits of the frame id:

=============  ===============  ===  =========================  ==========================
frame          id               DLC  sender -> receiver          rate
=============  ===============  ===  =========================  ==========================
EMA_COMMAND    0x100 + node     4    controller -> EMA           every control loop
EMA_STATUS     0x110 + node     8    EMA -> controller           every control loop
STATUS_WHEEL   0x120 + node     8    EMA -> controller           every control loop
EMA_HEARTBEAT  0x700 + node     4    EMA -> controller           10 Hz
=============  ===============  ===  =========================  ==========================

STATUS_WHEEL is the status of an EMA whose board reads the wheel's speed transducer: it is sent
in place of STATUS and carries the wheel speed instead of the temperature (``EmaStatus.
wheel_speed_radps`` set, ``temperature_degc`` None), so the bus load is that of STATUS.

COMMAND, STATUS and STATUS_WHEEL are safety frames: byte 0 is an AUTOSAR CRC8H2F over the frame
id (2 bytes, little-endian, the "data id") and the rest of the payload, and a 4-bit alive
counter follows it.
The heartbeat is not a safety frame: its content never reaches the controller, its absence is
caught by a timeout. ``docs/protocols.md`` gives the scaling, the bus load and the reasons.

Everything here is a pure function of its arguments; time is passed in, never read.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message

from protocols.errors import ProtocolError

NODE_COUNT = 4
"""Node ids 0..NODE_COUNT-1 address one EMA (one braked wheel) each."""
COMMAND_BASE_ID = 0x100
STATUS_BASE_ID = 0x110
STATUS_WHEEL_BASE_ID = 0x120
HEARTBEAT_BASE_ID = 0x700
COUNTER_MODULO = 16
"""The alive counter is 4 bits and wraps 15 -> 0."""
COMMAND_VALIDITIES_S = (0.0, 0.004, 0.008, 0.016)
"""EMA_COMMAND Validity [s] by its 2-bit code 0..3, counted from the EMA's receipt of the
command. Code 0 (0 s) gives none: the EMA's own command timeout applies, as for a sender that
leaves bits 14-15 zero. The others lie below that 20 ms timeout and far below the ~40 ms a held
command takes to lock a wheel at the friction peak (docs/protocols.md derives them)."""


class FrameKind(enum.Enum):
    """Which of the three EMA frames; the value is the frame id of node 0."""

    COMMAND = COMMAND_BASE_ID
    STATUS = STATUS_BASE_ID
    STATUS_WHEEL = STATUS_WHEEL_BASE_ID
    """STATUS with the wheel speed in place of the temperature."""
    HEARTBEAT = HEARTBEAT_BASE_ID


SAFETY_FRAMES = frozenset({FrameKind.COMMAND, FrameKind.STATUS, FrameKind.STATUS_WHEEL})
"""Frames carrying an alive counter and a CRC."""


class EmaMode(enum.IntEnum):
    """EMA_COMMAND Mode."""

    DISABLED = 0
    """No motor torque."""
    CURRENT = 1
    """Track the current setpoint."""
    RELEASE = 2
    """Drive the pads to full clearance (the EMA's own position loop)."""


class EmaState(enum.IntEnum):
    """EMA_HEARTBEAT State."""

    BOOT = 0
    OPERATIONAL = 1
    SAFE = 2
    """Released because no valid command arrived in time."""
    FAULT = 3


class EmaFault(enum.IntFlag):
    """Fault bits: STATUS carries bits 0-3, the heartbeat's FaultWord all of them."""

    OVERCURRENT = 0x01
    OVERTEMPERATURE = 0x02
    FORCE_SENSOR = 0x04
    POSITION_SENSOR = 0x08
    UNDERVOLTAGE = 0x10
    COMMAND_TIMEOUT = 0x20
    MOTOR_STALL = 0x40
    INTERNAL = 0x80


NO_FAULT = EmaFault(0)


@dataclass(frozen=True, slots=True)
class EmaStatus:
    """One EMA status reading: EMA_STATUS, or EMA_STATUS_WHEEL when ``wheel_speed_radps`` is
    set (resolutions given as STATUS / STATUS_WHEEL)."""

    motor_current_a: float
    """Motor current [A], resolution 0.0125 / 0.025 A, valid -50..50."""
    clamp_force_n: float
    """Clamp force [N], resolution 4 / 8 N, valid -1000..60000 (negative: sensor offset near
    0)."""
    motor_speed_radps: float
    """Motor shaft speed [rad/s], resolution 0.5, valid -1000..1000."""
    temperature_degc: float | None
    """Motor winding temperature [degC], resolution 1, valid -40..200; None in STATUS_WHEEL,
    which does not carry it (overtemperature is still ``faults`` bit 1)."""
    faults: EmaFault = NO_FAULT
    """Bits 0-3 of ``EmaFault``."""
    wheel_speed_radps: float | None = None
    """The wheel's angular speed over the last control period, from its encoder [rad/s],
    resolution 0.25, valid 0..500 (STATUS_WHEEL only; None: an EMA without the input)."""


@dataclass(frozen=True, slots=True)
class EmaCommand:
    """One EMA_COMMAND."""

    current_setpoint_a: float
    """Motor current setpoint [A], resolution 0.002 A, valid -40..40."""
    mode: EmaMode
    validity_s: float = 0.0
    """How long the EMA may apply this command after receiving it [s]: one of
    ``COMMAND_VALIDITIES_S``; 0: not given, the EMA's own command timeout applies."""


@dataclass(frozen=True, slots=True)
class EmaHeartbeat:
    """One EMA_HEARTBEAT."""

    state: EmaState
    faults: EmaFault
    """All of ``EmaFault`` (16 bits on the wire)."""
    sequence: int
    """Wraps 255 -> 0; for humans reading a log, not checked."""


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """A decoded EMA frame."""

    kind: FrameKind
    node: int
    counter: int | None
    """Alive counter 0..15, None for the heartbeat."""
    value: EmaStatus | EmaCommand | EmaHeartbeat


class RejectCause(enum.Enum):
    """Why a received frame was rejected; ``FrameValidator`` counts each."""

    UNKNOWN_ID = "unknown_id"
    """Not an EMA frame id (or an extended id), or a kind this receiver does not take."""
    UNEXPECTED_NODE = "unexpected_node"
    """An EMA frame id of a node this receiver does not expect."""
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    OUT_OF_RANGE = "out_of_range"
    """A decoded value outside the DBC's valid range (or an undefined enum value)."""
    REPEATED_COUNTER = "repeated_counter"
    COUNTER_JUMP = "counter_jump"
    """Alive counter went backwards or skipped more than the tolerated jump."""
    STALE = "stale"
    """Frame older than the receiver's bound (or timestamped in the future)."""


class FrameError(ProtocolError):
    """A frame failed to decode; ``cause`` says why."""

    def __init__(self, cause: RejectCause, message: str) -> None:
        super().__init__(message)
        self.cause = cause


def _load_database() -> Database:
    text = resources.files("protocols").joinpath("ema.dbc").read_text(encoding="utf-8")
    database = cantools.database.load_string(text, database_format="dbc")
    if not isinstance(database, Database):  # load_string also returns diagnostics (CDD) databases
        raise ProtocolError(f"ema.dbc loaded as {type(database).__name__}, not a CAN database")
    return database


DATABASE: Database = _load_database()
"""The parsed ``ema.dbc``; for tools (``python3 -m cantools decode protocols/ema.dbc``)."""

_STATUS_SIGNALS = {
    "motor_current_a": "MotorCurrent",
    "clamp_force_n": "ClampForce",
    "motor_speed_radps": "MotorSpeed",
    "temperature_degc": "Temperature",
}
_STATUS_WHEEL_SIGNALS = {
    "motor_current_a": "MotorCurrent",
    "clamp_force_n": "ClampForce",
    "motor_speed_radps": "MotorSpeed",
    "wheel_speed_radps": "WheelSpeed",
}


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


# AUTOSAR CRC8H2F: polynomial 0x2F, initial value and final XOR 0xFF, not reflected.
# Chosen over SAE J1850 (0x1D) because it keeps Hamming distance 4 at our 80-bit code word
# (16-bit data id + 56-bit payload + CRC) where J1850 has 3; docs/protocols.md, tests check it.
CRC8H2F_POLY = 0x2F
_CRC_TABLE = _crc8_table(CRC8H2F_POLY)


def crc8_h2f(data: bytes | bytearray) -> int:
    """AUTOSAR CRC8H2F of ``data`` (check value of b"123456789" is 0xDF)."""
    crc = 0xFF
    for byte in data:
        crc = _CRC_TABLE[crc ^ byte]
    return crc ^ 0xFF


def frame_crc(arbitration_id: int, payload_after_crc: bytes | bytearray) -> int:
    """The E2E CRC of a safety frame: CRC8H2F over the frame id (data id) and bytes 1..DLC-1.

    Covering the id means a frame that arrives under another id (another node's, or another
    kind's) fails the CRC instead of being taken for that id's data.
    """
    return crc8_h2f(arbitration_id.to_bytes(2, "little") + bytes(payload_after_crc))


def frame_id(kind: FrameKind, node: int) -> int:
    """The 11-bit frame id of ``kind`` for wheel ``node`` (0..3)."""
    if not 0 <= node < NODE_COUNT:
        raise ProtocolError(f"node {node} outside 0..{NODE_COUNT - 1}")
    return kind.value + node


def parse_frame_id(arbitration_id: int) -> tuple[FrameKind, int]:
    """(kind, node) of an EMA frame id; FrameError(UNKNOWN_ID) for any other id."""
    entry = _BY_ID.get(arbitration_id)
    if entry is None:
        raise FrameError(RejectCause.UNKNOWN_ID,
                         f"frame id 0x{arbitration_id:X} is not an EMA frame")
    return entry.kind, entry.node


@dataclass(frozen=True, slots=True)
class _Signal:
    """One DBC signal, as the codec packs it: little-endian (Intel) bits ``start`` to
    ``start + length - 1`` of the payload read as one little-endian integer."""

    name: str
    start: int
    length: int
    signed: bool
    minimum: float
    maximum: float
    raw_low: int
    raw_high: int
    scale: float
    offset: float


def _signals(message: Message) -> tuple[_Signal, ...]:
    out = []
    for signal in message.signals:
        if signal.minimum is None or signal.maximum is None:
            raise ProtocolError(f"ema.dbc: {message.name}.{signal.name} has no valid range")
        if signal.byte_order != "little_endian" or signal.is_float or signal.multiplexer_ids:
            raise ProtocolError(f"ema.dbc: {message.name}.{signal.name} is not a plain "
                                f"little-endian integer signal, which this codec packs")
        half = 1 << (signal.length - 1)
        raw_low, raw_high = (-half, half - 1) if signal.is_signed else (0, 2 * half - 1)
        out.append(_Signal(signal.name, signal.start, signal.length, signal.is_signed,
                           float(signal.minimum), float(signal.maximum), raw_low, raw_high,
                           float(signal.scale), float(signal.offset)))
    return tuple(out)


@dataclass(frozen=True, slots=True)
class _FrameSpec:
    kind: FrameKind
    node: int
    safety: bool
    name: str
    length: int
    """DLC [bytes]."""
    signals: tuple[_Signal, ...]


# Looked up once by frame id, and packed with integer shifts from the DBC's layout: cantools'
# encode and decode cost 10-14 us a frame (its signal properties and checks are generic), and
# the control loop encodes and decodes up to 4 frames per millisecond. Tests check the two
# agree bit for bit.
_BY_ID: dict[int, _FrameSpec] = {}
for _kind in FrameKind:
    for _node in range(NODE_COUNT):
        _msg = DATABASE.get_message_by_frame_id(_kind.value + _node)
        _BY_ID[_kind.value + _node] = _FrameSpec(_kind, _node, _kind in SAFETY_FRAMES,
                                                 _msg.name, _msg.length, _signals(_msg))


def _pack(spec: _FrameSpec, values: Mapping[str, float], check_range: bool) -> bytearray:
    """The payload of ``values`` (physical, by signal name). Refuses NaN/inf, values the wire
    cannot hold, and (if check_range) values outside the DBC. Rounds as cantools does."""
    word = 0
    for signal in spec.signals:
        value = values[signal.name]
        if not math.isfinite(value):
            raise ProtocolError(f"{spec.name}.{signal.name} = {value} is not finite")
        raw = round((value - signal.offset) / signal.scale)
        if not signal.raw_low <= raw <= signal.raw_high:
            raise ProtocolError(f"{spec.name}.{signal.name} = {value} does not fit the frame")
        if check_range and not signal.minimum <= value <= signal.maximum:
            raise ProtocolError(f"{spec.name}.{signal.name} = {value} outside "
                                f"{signal.minimum}..{signal.maximum}")
        word |= (raw & ((1 << signal.length) - 1)) << signal.start
    return bytearray(word.to_bytes(spec.length, "little"))


def _unpack(spec: _FrameSpec, data: bytes) -> dict[str, float]:
    """Physical values by signal name (``raw * scale + offset``, as cantools scales)."""
    word = int.from_bytes(data, "little")
    out = {}
    for signal in spec.signals:
        raw = (word >> signal.start) & ((1 << signal.length) - 1)
        if signal.signed and raw > signal.raw_high:
            raw -= 1 << signal.length
        out[signal.name] = raw * signal.scale + signal.offset
    return out


def _encode_safety(kind: FrameKind, node: int, values: dict[str, float], counter: int,
                   check_range: bool) -> tuple[int, bytes]:
    if not 0 <= counter < COUNTER_MODULO:
        raise ProtocolError(f"alive counter {counter} outside 0..{COUNTER_MODULO - 1}")
    arbitration_id = frame_id(kind, node)
    data = _pack(_BY_ID[arbitration_id], {"Crc": 0, "AliveCounter": counter, **values},
                 check_range)
    data[0] = frame_crc(arbitration_id, data[1:])
    return arbitration_id, bytes(data)


def encode_status(node: int, status: EmaStatus, counter: int, *,
                  check_range: bool = True) -> tuple[int, bytes]:
    """(frame id, 8 bytes) of EMA_STATUS for wheel ``node`` with alive counter ``counter``,
    or of EMA_STATUS_WHEEL when ``status.wheel_speed_radps`` is set (its temperature must then
    be None: the frame has no room for it).

    ProtocolError on NaN/inf or an unrepresentable value; also on a value outside the DBC's
    valid range unless ``check_range`` is False (the emulator injects implausible values so).
    """
    with_wheel = status.wheel_speed_radps is not None
    if with_wheel != (status.temperature_degc is None):
        raise ProtocolError("an EMA status carries either a temperature (EMA_STATUS) or a "
                            "wheel speed (EMA_STATUS_WHEEL), not both or neither")
    signals = _STATUS_WHEEL_SIGNALS if with_wheel else _STATUS_SIGNALS
    values = {signal: getattr(status, field) for field, signal in signals.items()}
    values["Faults"] = int(status.faults)
    kind = FrameKind.STATUS_WHEEL if with_wheel else FrameKind.STATUS
    return _encode_safety(kind, node, values, counter, check_range)


def encode_command(node: int, command: EmaCommand, counter: int, *,
                   check_range: bool = True) -> tuple[int, bytes]:
    """(frame id, 4 bytes) of EMA_COMMAND; errors as ``encode_status``, and ProtocolError on a
    validity that is not one of ``COMMAND_VALIDITIES_S``."""
    values = {"CurrentSetpoint": command.current_setpoint_a, "Mode": int(command.mode),
              "Validity": validity_code(command.validity_s)}
    return _encode_safety(FrameKind.COMMAND, node, values, counter, check_range)


def validity_code(validity_s: float) -> int:
    """The EMA_COMMAND Validity code 0..3 of ``validity_s`` [s]; ProtocolError if the field
    cannot say it (it carries only ``COMMAND_VALIDITIES_S``)."""
    for code, table_s in enumerate(COMMAND_VALIDITIES_S):
        if abs(validity_s - table_s) < 1e-9:  # also refuses NaN
            return code
    raise ProtocolError(f"command validity {validity_s} s is not one of "
                        f"{', '.join(f'{v:g}' for v in COMMAND_VALIDITIES_S)} s")


def encode_heartbeat(node: int, heartbeat: EmaHeartbeat) -> tuple[int, bytes]:
    """(frame id, 4 bytes) of EMA_HEARTBEAT; ProtocolError on a value the frame cannot hold."""
    arbitration_id = frame_id(FrameKind.HEARTBEAT, node)
    values = {"State": int(heartbeat.state), "FaultWord": int(heartbeat.faults),
              "Sequence": heartbeat.sequence}
    return arbitration_id, bytes(_pack(_BY_ID[arbitration_id], values, check_range=True))


def decode_frame(arbitration_id: int, data: bytes | bytearray, *,
                 is_extended_id: bool = False) -> DecodedFrame:
    """Decode one received EMA frame, checking id, DLC, CRC and value ranges (not the counter).

    Raises FrameError (a ProtocolError) with the cause; never anything else, whatever the bytes.
    """
    if is_extended_id:
        raise FrameError(RejectCause.UNKNOWN_ID, "EMA frames use 11-bit ids, got an extended id")
    spec = _BY_ID.get(arbitration_id)
    if spec is None:
        raise FrameError(RejectCause.UNKNOWN_ID,
                         f"frame id 0x{arbitration_id:X} is not an EMA frame")
    kind, node, name = spec.kind, spec.node, spec.name
    if len(data) != spec.length:
        raise FrameError(RejectCause.WRONG_DLC,
                         f"{name} needs DLC {spec.length}, got {len(data)}")
    data = bytes(data)
    if spec.safety and data[0] != frame_crc(arbitration_id, data[1:]):
        raise FrameError(RejectCause.BAD_CRC, f"{name}: CRC mismatch")
    raw = _unpack(spec, data)
    for signal in spec.signals:
        if not signal.minimum <= raw[signal.name] <= signal.maximum:
            raise FrameError(RejectCause.OUT_OF_RANGE,
                             f"{name}.{signal.name} = {raw[signal.name]} outside "
                             f"{signal.minimum}..{signal.maximum}")
    value: EmaStatus | EmaCommand | EmaHeartbeat
    if kind is FrameKind.STATUS:
        value = EmaStatus(**{field: float(raw[signal]) for field, signal in
                             _STATUS_SIGNALS.items()}, faults=EmaFault(int(raw["Faults"])))
    elif kind is FrameKind.STATUS_WHEEL:
        value = EmaStatus(**{field: float(raw[signal]) for field, signal in
                             _STATUS_WHEEL_SIGNALS.items()}, temperature_degc=None,
                          faults=EmaFault(int(raw["Faults"])))
    elif kind is FrameKind.COMMAND:
        value = EmaCommand(current_setpoint_a=float(raw["CurrentSetpoint"]),
                           mode=EmaMode(int(raw["Mode"])),
                           validity_s=COMMAND_VALIDITIES_S[int(raw["Validity"])])
    else:
        value = EmaHeartbeat(state=EmaState(int(raw["State"])),
                             faults=EmaFault(int(raw["FaultWord"])),
                             sequence=int(raw["Sequence"]))
    counter = int(raw["AliveCounter"]) if spec.safety else None
    return DecodedFrame(kind=kind, node=node, counter=counter, value=value)


class FrameValidator:
    """The receiver's gate: only frames that pass every check reach the caller. Pure state machine.

    ``accept`` returns the decoded frame, or None for a rejected one; ``rejected`` counts
    rejections by cause. Counter rules for safety frames, per (kind, node):

    - the first frame after construction is accepted and sets the reference;
    - a delta (mod 16) of 1..``max_counter_jump`` is accepted; delta-1 frames count as lost;
    - delta 0 is REPEATED_COUNTER; any other delta (backwards, or too large) is COUNTER_JUMP,
      and the rejected frame becomes the new reference, so after a genuine discontinuity
      (an EMA reboot) the next frame is accepted and a replayed frame costs at most one good one;
    - frames rejected for any other cause leave the reference untouched.

    Stale: a frame whose age ``now_s - rx_time_s`` exceeds ``max_age_s`` (or is negative) is
    rejected; ``rx_time_s`` and ``now_s`` must come from the same clock.
    """

    def __init__(self, expected_nodes: Iterable[int], kinds: Iterable[FrameKind], *,
                 max_age_s: float, max_counter_jump: int = 3) -> None:
        """``kinds``: the frames this receiver takes (the controller: STATUS and HEARTBEAT;
        an EMA: COMMAND). ``max_age_s`` [s]. ``max_counter_jump``: largest accepted counter step,
        1..15 (3 tolerates two lost frames in a row)."""
        self.expected_nodes = frozenset(expected_nodes)
        self.kinds = frozenset(kinds)
        if not 1 <= max_counter_jump < COUNTER_MODULO:
            raise ProtocolError(f"max_counter_jump {max_counter_jump} outside 1..15")
        if not max_age_s > 0:
            raise ProtocolError(f"max_age_s {max_age_s} must be positive")
        self.max_age_s = max_age_s
        self.max_counter_jump = max_counter_jump
        self.rejected: Counter[RejectCause] = Counter()
        self.accepted = 0
        self.lost_frames = 0
        """Frames missing between accepted ones, from counter steps above 1."""
        self._last_counter: dict[tuple[FrameKind, int], int] = {}
        self._last_accept_s: dict[tuple[FrameKind, int], float] = {}

    def accept(self, arbitration_id: int, data: bytes | bytearray, rx_time_s: float,
               now_s: float, *, is_extended_id: bool = False) -> DecodedFrame | None:
        """The decoded frame if it passes every check, else None (and the cause is counted)."""
        try:
            frame = self._check(arbitration_id, data, rx_time_s, now_s, is_extended_id)
        except FrameError as error:
            self.rejected[error.cause] += 1
            return None
        self.accepted += 1
        self._last_accept_s[(frame.kind, frame.node)] = rx_time_s
        return frame

    def _check(self, arbitration_id: int, data: bytes | bytearray, rx_time_s: float,
               now_s: float, is_extended_id: bool) -> DecodedFrame:
        if not is_extended_id:
            kind, node = parse_frame_id(arbitration_id)
            if kind not in self.kinds:
                raise FrameError(RejectCause.UNKNOWN_ID, f"{kind.name} not taken here")
            if node not in self.expected_nodes:
                raise FrameError(RejectCause.UNEXPECTED_NODE, f"node {node} not expected")
        frame = decode_frame(arbitration_id, data, is_extended_id=is_extended_id)
        age_s = now_s - rx_time_s
        if not 0.0 <= age_s <= self.max_age_s:  # also catches NaN times
            raise FrameError(RejectCause.STALE, f"frame age {age_s} s outside 0..{self.max_age_s}")
        if frame.counter is not None:
            key = (frame.kind, frame.node)
            last = self._last_counter.get(key)
            self._last_counter[key] = frame.counter
            if last is not None:
                delta = (frame.counter - last) % COUNTER_MODULO
                if delta == 0:
                    raise FrameError(RejectCause.REPEATED_COUNTER, f"counter {frame.counter} again")
                if delta > self.max_counter_jump:
                    raise FrameError(RejectCause.COUNTER_JUMP,
                                     f"counter {last} -> {frame.counter}")
                self.lost_frames += delta - 1
        return frame

    def last_accept_s(self, kind: FrameKind, node: int) -> float | None:
        """Receive time [s] of the last accepted ``kind`` frame of ``node``; None if none yet.

        The daemon's timeout: ``now_s - last_accept_s(...)`` against its bound."""
        return self._last_accept_s.get((kind, node))

    def counts(self) -> dict[str, int]:
        """accepted, lost_frames and every reject cause (zeros included), for logs and tests."""
        out = {"accepted": self.accepted, "lost_frames": self.lost_frames}
        out.update({cause.value: self.rejected[cause] for cause in RejectCause})
        return out


def frame_bits_worst_case(dlc: int) -> int:
    """Bits on the wire of a classic CAN data frame with an 11-bit id, worst-case bit stuffing.

    47 fixed bits + 8 per data byte; the 34 + 8*dlc bits from SOF to the end of the CRC are
    stuffed, at worst one stuff bit per 4 after the first: floor((34 + 8*dlc - 1) / 4).
    8 bytes -> 135 bits.
    """
    if not 0 <= dlc <= 8:
        raise ProtocolError(f"classic CAN DLC {dlc} outside 0..8")
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def bus_load(control_rate_hz: float, wheels: int, bitrate_bps: float,
             heartbeat_rate_hz: float = 10.0) -> float:
    """Worst-case bus load fraction: one COMMAND and one STATUS (or STATUS_WHEEL, also 8
    bytes: the wheel speed costs no bus time) per wheel per loop + heartbeats."""
    bits_per_s = wheels * (control_rate_hz * (frame_bits_worst_case(4) + frame_bits_worst_case(8))
                           + heartbeat_rate_hz * frame_bits_worst_case(4))
    return bits_per_s / bitrate_bps


class CanErrorClass(enum.IntFlag):
    """Error classes of a Linux SocketCAN error frame: bits of its CAN id
    (``include/uapi/linux/can/error.h``, ``CAN_ERR_*``)."""

    TX_TIMEOUT = 0x001
    LOST_ARBITRATION = 0x002
    CONTROLLER = 0x004
    """Controller state changed or its buffers overflowed: see ``CanControllerStatus``."""
    PROTOCOL = 0x008
    """Protocol violation (form, stuff, bit errors)."""
    TRANSCEIVER = 0x010
    NO_ACK = 0x020
    """Nobody acknowledged a sent frame: the other nodes are gone (or the bus is cut)."""
    BUS_OFF = 0x040
    BUS_ERROR = 0x080
    RESTARTED = 0x100
    """The controller came back from bus-off."""
    ERROR_COUNTERS = 0x200
    """Bytes 6 and 7 carry the TX and RX error counters (Linux 5.19 and later)."""


class CanControllerStatus(enum.IntFlag):
    """Byte 1 of an error frame with ``CanErrorClass.CONTROLLER`` (``CAN_ERR_CRTL_*``)."""

    RX_OVERFLOW = 0x01
    TX_OVERFLOW = 0x02
    RX_WARNING = 0x04
    TX_WARNING = 0x08
    RX_PASSIVE = 0x10
    TX_PASSIVE = 0x20
    ACTIVE = 0x40
    """Back to error-active."""


@dataclass(frozen=True, slots=True)
class CanBusError:
    """One decoded SocketCAN error frame."""

    classes: CanErrorClass
    controller: CanControllerStatus
    tx_error_count: int | None
    rx_error_count: int | None
    """The controller's error counters, where the frame carries them."""

    @property
    def bus_off(self) -> bool:
        return bool(self.classes & CanErrorClass.BUS_OFF)

    @property
    def restarted(self) -> bool:
        return bool(self.classes & CanErrorClass.RESTARTED)

    def describe(self) -> str:
        """``"BUS_OFF"``, ``"CONTROLLER(TX_PASSIVE)|NO_ACK"``...: for events and logs."""
        names = []
        for flag in CanErrorClass:
            if self.classes & flag and flag is not CanErrorClass.ERROR_COUNTERS:
                name = flag.name or hex(flag.value)
                if flag is CanErrorClass.CONTROLLER and self.controller:
                    name += "(" + "|".join(c.name or "" for c in CanControllerStatus
                                           if self.controller & c) + ")"
                names.append(name)
        unknown = int(self.classes) & ~sum(int(f) for f in CanErrorClass)
        if unknown:
            names.append(f"0x{unknown:x}")
        if self.tx_error_count is not None:
            names.append(f"tec={self.tx_error_count} rec={self.rx_error_count}")
        return "|".join(names) or "no class"


def decode_error_frame(arbitration_id: int, data: bytes | bytearray) -> CanBusError:
    """Decode a SocketCAN error frame (python-can ``Message.is_error_frame``): the error class
    is the id (without ``CAN_ERR_FLAG``), the details are in the 8 data bytes. Never raises:
    bits this version does not know are kept in ``classes``, short data reads as zeros."""
    payload = bytes(data[:8]).ljust(8, b"\0")
    classes = CanErrorClass(arbitration_id & 0x1FFFFFFF)
    counters = bool(classes & CanErrorClass.ERROR_COUNTERS)
    return CanBusError(CanErrorClass(int(classes) & ~int(CanErrorClass.ERROR_COUNTERS)),
                       CanControllerStatus(payload[1] & 0x7F),
                       payload[6] if counters else None, payload[7] if counters else None)


def encode_error_frame(error: CanBusError) -> tuple[int, bytes]:
    """(error class id, 8 data bytes) of ``error``: what the emulator injects as bus trouble."""
    classes = error.classes
    payload = bytearray(8)
    payload[1] = int(error.controller)
    if error.tx_error_count is not None:
        classes |= CanErrorClass.ERROR_COUNTERS
        payload[6], payload[7] = error.tx_error_count, error.rx_error_count or 0
    return int(classes), bytes(payload)


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One CAN frame as seen on the bus, for logs."""

    timestamp_s: float
    """Receive or send time [s] (candump prints it as given; use Unix time for can-utils)."""
    arbitration_id: int
    data: bytes
    is_rx: bool = True
    is_extended_id: bool = False


def write_candump_log(path: str | Path, frames: Iterable[RawFrame], channel: str = "can0") -> int:
    """Write ``frames`` to ``path`` in ``candump -L`` format with python-can; returns the count.

    The file replays with ``canplayer -I FILE`` and reads back with ``can.LogReader``.
    """
    if Path(path).suffix != ".log":
        raise ProtocolError(f"{path}: a candump -L log needs the .log suffix")
    count = 0
    with can.Logger(str(path)) as writer:
        for frame in frames:
            writer.on_message_received(can.Message(
                timestamp=frame.timestamp_s, arbitration_id=frame.arbitration_id,
                data=frame.data, is_extended_id=frame.is_extended_id, is_rx=frame.is_rx,
                channel=channel))
            count += 1
    return count
