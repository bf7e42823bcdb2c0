"""MAVLink: the uavbrake dialect, the standard messages consumed, and a signing-aware endpoint.

Consumed (parsed into frozen dataclasses with units; ``docs/protocols.md`` says why each):

- ``WHEEL_DISTANCE`` (9000): cumulative distance per wheel; ``wheel_speeds_mps`` differentiates.
- ``GLOBAL_POSITION_INT`` (33): ground speed from the EKF's vx, vy; ``VFR_HUD`` (74) as fallback.
- ``SCALED_IMU`` (26) or ``HIGHRES_IMU`` (105): body-x acceleration, for the reference speed
  between ground-speed updates.
- ``EXTENDED_SYS_STATE`` (245): landed state (weight on wheels, as the autopilot sees it).
- ``BRAKE_COMMAND`` (42651, this dialect): the brake demand and arm switch.

Produced: ``BRAKE_STATUS`` (42650, this dialect), ``HEARTBEAT``, ``STATUSTEXT``.

Builders and parsers are pure. ``MavlinkEndpoint`` wraps one pymavlink ``MAVLink`` object:
bytes in, accepted messages out, with rejects counted; it raises nothing.
"""

from __future__ import annotations

import enum
import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from protocols.errors import ProtocolError
from protocols.generated import uavbrake as dialect

MAVLinkMessage = dialect.MAVLink_message
MAX_WHEELS = 4
"""BRAKE_STATUS carries up to 4 wheels."""
STANDARD_GRAVITY_MPS2 = 9.80665
SIGNING_EPOCH_UNIX_S = 1420070400
"""2015-01-01T00:00:00Z, the MAVLink 2 signing epoch."""
SIGNING_TICKS_PER_S = 100_000
"""Signing timestamps count 10 us."""
MAX_ACCEL_MPS2 = 160.0
"""Plausible accelerometer range, 16 g; beyond it a reading is rejected."""
MAX_GROUND_SPEED_MPS = 150.0
"""Plausible ground speed on a runway; beyond it a reading is rejected."""


class BrakeMode(enum.IntEnum):
    """UAVBRAKE_MODE of the dialect."""

    STANDBY = dialect.UAVBRAKE_MODE_STANDBY
    ARMED = dialect.UAVBRAKE_MODE_ARMED
    BRAKING = dialect.UAVBRAKE_MODE_BRAKING
    LOW_SPEED = dialect.UAVBRAKE_MODE_LOW_SPEED
    FAULT = dialect.UAVBRAKE_MODE_FAULT


class BrakeFault(enum.IntFlag):
    """UAVBRAKE_FAULT of the dialect (BRAKE_STATUS.faults)."""

    GROUND_SPEED_STALE = dialect.UAVBRAKE_FAULT_GROUND_SPEED_STALE
    WHEEL_SPEED_STALE = dialect.UAVBRAKE_FAULT_WHEEL_SPEED_STALE
    EMA_STATUS_STALE = dialect.UAVBRAKE_FAULT_EMA_STATUS_STALE
    EMA_FAULT = dialect.UAVBRAKE_FAULT_EMA_FAULT
    CAN_REJECTS = dialect.UAVBRAKE_FAULT_CAN_REJECTS
    BRAKE_COMMAND_STALE = dialect.UAVBRAKE_FAULT_BRAKE_COMMAND_STALE
    IMPLAUSIBLE_INPUT = dialect.UAVBRAKE_FAULT_IMPLAUSIBLE_INPUT
    LOG_DEGRADED = dialect.UAVBRAKE_FAULT_LOG_DEGRADED
    DEADLINE_MISS = dialect.UAVBRAKE_FAULT_DEADLINE_MISS
    CAN_BUS_ERROR = dialect.UAVBRAKE_FAULT_CAN_BUS_ERROR
    MAVLINK_SIGNING_MISMATCH = dialect.UAVBRAKE_FAULT_MAVLINK_SIGNING_MISMATCH


class BrakeModeId(enum.IntEnum):
    """UAVBRAKE_BRAKE_MODE of the dialect (BRAKE_COMMAND and BRAKE_STATUS ``brake_mode``)."""

    MAX = dialect.UAVBRAKE_BRAKE_MODE_MAX
    MANUAL = dialect.UAVBRAKE_BRAKE_MODE_MANUAL
    DECEL = dialect.UAVBRAKE_BRAKE_MODE_DECEL
    DECEL_LOW = dialect.UAVBRAKE_BRAKE_MODE_DECEL_LOW
    DECEL_MEDIUM = dialect.UAVBRAKE_BRAKE_MODE_DECEL_MEDIUM
    DECEL_HIGH = dialect.UAVBRAKE_BRAKE_MODE_DECEL_HIGH
    RTO = dialect.UAVBRAKE_BRAKE_MODE_RTO
    STOP_AT = dialect.UAVBRAKE_BRAKE_MODE_STOP_AT


class BrakeFlags(enum.IntFlag):
    """UAVBRAKE_BRAKE_FLAGS of the dialect (BRAKE_STATUS ``brake_flags``)."""

    NONE = 0
    LIMITED = dialect.UAVBRAKE_BRAKE_FLAGS_LIMITED
    RTO_ARMED = dialect.UAVBRAKE_BRAKE_FLAGS_RTO_ARMED
    RTO_TRIGGERED = dialect.UAVBRAKE_BRAKE_FLAGS_RTO_TRIGGERED
    STOP_OVERRUN = dialect.UAVBRAKE_BRAKE_FLAGS_STOP_OVERRUN
    POSITION_LOST = dialect.UAVBRAKE_BRAKE_FLAGS_POSITION_LOST


MAX_TARGET_DECEL_MPS2 = 20.0
"""Largest DECEL target a BRAKE_COMMAND may carry [m/s^2] (2 g)."""
MAX_STOP_POSITION_M = 10_000.0
"""Farthest STOP_AT target a BRAKE_COMMAND may carry [m past the threshold]."""


class ServiceRole(enum.IntEnum):
    """UAVBRAKE_ROLE of the dialect (BRAKE_STATUS ``role``)."""

    SOLE = dialect.UAVBRAKE_ROLE_SOLE
    PRIMARY = dialect.UAVBRAKE_ROLE_PRIMARY
    TOOK_OVER = dialect.UAVBRAKE_ROLE_TOOK_OVER


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = dialect.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = dialect.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = dialect.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = dialect.MAV_LANDED_STATE_TAKEOFF
    LANDING = dialect.MAV_LANDED_STATE_LANDING


@dataclass(frozen=True, slots=True)
class WheelDistance:
    """WHEEL_DISTANCE: cumulative distance per wheel."""

    time_usec: int
    """Sender's timestamp [us]."""
    distances_m: tuple[float, ...]
    """Cumulative distance [m] per wheel, one entry per wheel the sender reports."""


@dataclass(frozen=True, slots=True)
class GroundSpeed:
    """Horizontal ground speed from GLOBAL_POSITION_INT or VFR_HUD."""

    time_boot_ms: int | None
    """Sender's time since boot [ms]; VFR_HUD carries none."""
    speed_mps: float
    """Horizontal speed over ground [m/s], >= 0."""
    source: str
    """Message name it came from."""
    lat_deg: float | None = None
    """GLOBAL_POSITION_INT's latitude [deg]; None from VFR_HUD, or at exactly (0, 0), which
    autopilots send without a position."""
    lon_deg: float | None = None
    """Its longitude [deg]."""


@dataclass(frozen=True, slots=True)
class BodyAccel:
    """Body-x (forward) specific force from SCALED_IMU or HIGHRES_IMU."""

    time_usec: int
    """Sender's timestamp [us] (SCALED_IMU's ms, times 1000)."""
    accel_x_mps2: float
    """Forward specific force [m/s^2]; on level ground, the longitudinal acceleration."""
    source: str


@dataclass(frozen=True, slots=True)
class LandedStateReport:
    """EXTENDED_SYS_STATE.landed_state."""

    landed_state: LandedState

    @property
    def on_ground(self) -> bool:
        """True when the autopilot says ON_GROUND (it can lag touchdown; see docs)."""
        return self.landed_state is LandedState.ON_GROUND


@dataclass(frozen=True, slots=True)
class BrakeCommand:
    """BRAKE_COMMAND: the brake demand."""

    target_system: int
    target_component: int
    time_boot_ms: int
    """Sender's time since boot [ms]."""
    demand: float
    """0 none .. 1 maximum braking."""
    armed: bool
    brake_mode: BrakeModeId = BrakeModeId.MAX
    """The brake mode (extension field: MAX from a sender without it)."""
    target: float = 0.0
    """DECEL: the target deceleration [m/s^2]; 0 otherwise."""
    throttle_idle: bool = False
    """The UAVBRAKE_COMMAND_FLAGS THROTTLE_IDLE bit: in RTO, a reject."""

    def is_for(self, system: int, component: int) -> bool:
        """True if addressed to (system, component) or broadcast (0) on either."""
        return (self.target_system in (0, system)
                and self.target_component in (0, component))


class CommandResult(enum.IntEnum):
    """MAV_RESULT of a COMMAND_ACK."""

    ACCEPTED = dialect.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = dialect.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = dialect.MAV_RESULT_DENIED
    UNSUPPORTED = dialect.MAV_RESULT_UNSUPPORTED
    FAILED = dialect.MAV_RESULT_FAILED
    IN_PROGRESS = dialect.MAV_RESULT_IN_PROGRESS
    COMMAND_LONG_ONLY = dialect.MAV_RESULT_COMMAND_LONG_ONLY
    COMMAND_INT_ONLY = dialect.MAV_RESULT_COMMAND_INT_ONLY


MAV_CMD_SET_MESSAGE_INTERVAL = dialect.MAV_CMD_SET_MESSAGE_INTERVAL
"""511: stream a message at an interval (param1 message id, param2 interval [us]; 0 the
default rate, -1 off)."""


@dataclass(frozen=True, slots=True)
class MessageIntervalRequest:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL: what a component asks an autopilot for."""

    target_system: int
    target_component: int
    message_id: int
    interval_us: int
    """> 0: that interval [us]; 0: the autopilot's default rate; -1: stop the stream."""
    confirmation: int
    """0 for the first send, +1 for each retry of the same request."""

    @property
    def rate_hz(self) -> float | None:
        """The rate asked for [Hz]; None for the default (0) or off (-1)."""
        return 1e6 / self.interval_us if self.interval_us > 0 else None


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: an autopilot's answer to a command."""

    command: int
    """MAV_CMD answered."""
    result: CommandResult | int
    """MAV_RESULT (an int for a value this dialect does not know)."""
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class WheelTelemetry:
    """One wheel's entry of BRAKE_STATUS."""

    slip: float
    slip_reference: float
    current_a: float
    clamp_force_n: float
    peak_friction: float
    optimal_slip: float
    mode: BrakeMode
    ema_faults: int
    """EMA fault bits, low byte of the heartbeat's FaultWord."""


@dataclass(frozen=True, slots=True)
class BrakeStatus:
    """BRAKE_STATUS: the controller's telemetry."""

    time_usec: int
    """Time since the service started [us]."""
    reference_speed_mps: float
    mode: BrakeMode
    faults: BrakeFault
    wheels: tuple[WheelTelemetry, ...]
    """Up to 4."""
    clock_offset_us: int = 0
    """The autopilot's clock minus the sender's monotonic clock [us] (TIMESYNC; extension
    field: 0 from a sender without it)."""
    timesync_rtt_us: int = 0
    """The round trip the offset comes from [us]; 0: not synchronised."""
    sample_age_max_s: float = math.nan
    """Largest measured age of the timestamped samples the loop read [s]; NaN: none (a
    sender without the extension fields sends 0)."""
    brake_mode: BrakeModeId = BrakeModeId.MAX
    """The brake mode in force (extension field)."""
    brake_target: float = math.nan
    """Its target: m/s^2 for DECEL and its presets, the demand for MANUAL; NaN for MAX."""
    deceleration_mps2: float = math.nan
    """The achieved deceleration, from the reference speed [m/s^2]; NaN before braking."""
    brake_flags: BrakeFlags = BrakeFlags.NONE
    stop_position_m: float = math.nan
    """Where the aircraft stops at the deceleration achieved [m past the threshold]."""
    role: ServiceRole = ServiceRole.SOLE
    """The sending process's role (warm standby)."""


@dataclass(frozen=True, slots=True)
class TimeSync:
    """TIMESYNC: a request (``tc1`` 0) or an answer (``tc1`` the answerer's clock)."""

    tc1_ns: int
    """The answerer's timestamp [ns]; 0 in a request."""
    ts1_ns: int
    """The requester's timestamp [ns], mirrored unchanged in the answer."""

    @property
    def is_request(self) -> bool:
        return self.tc1_ns == 0


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ProtocolError(f"{name} = {value} is not finite")
    return float(value)


def _pad(values: Sequence[float], fill: float = 0.0) -> list[float]:
    return list(values) + [fill] * (MAX_WHEELS - len(values))


def _encoder() -> dialect.MAVLink:
    # Builders only call *_encode, which never touches the object's state.
    return dialect.MAVLink(None)


_BUILD = _encoder()


def build_wheel_distance(time_usec: int, distances_m: Sequence[float]) -> MAVLinkMessage:
    """WHEEL_DISTANCE with 1..16 cumulative distances [m]."""
    if not 1 <= len(distances_m) <= 16:
        raise ProtocolError(f"WHEEL_DISTANCE holds 1..16 wheels, got {len(distances_m)}")
    values = [_finite("distance", d) for d in distances_m]
    return _BUILD.wheel_distance_encode(time_usec, len(values), values + [0.0] * (16 - len(values)))


def build_global_position_int(time_boot_ms: int, vx_mps: float, vy_mps: float, *,
                              vz_mps: float = 0.0, lat_e7: int = 0, lon_e7: int = 0,
                              alt_mm: int = 0, relative_alt_mm: int = 0,
                              heading_cdeg: int = 65535) -> MAVLinkMessage:
    """GLOBAL_POSITION_INT; velocities [m/s] go on the wire in cm/s (int16, +-327 m/s)."""
    vel_cmps = [round(_finite(n, v) * 100.0) for n, v in
                (("vx", vx_mps), ("vy", vy_mps), ("vz", vz_mps))]
    if any(abs(v) > 32767 for v in vel_cmps):
        raise ProtocolError(f"velocity {vel_cmps} cm/s does not fit int16")
    vx_cmps, vy_cmps, vz_cmps = vel_cmps
    return _BUILD.global_position_int_encode(time_boot_ms, lat_e7, lon_e7, alt_mm, relative_alt_mm,
                                             vx_cmps, vy_cmps, vz_cmps, heading_cdeg)


def build_vfr_hud(groundspeed_mps: float, *, airspeed_mps: float = 0.0, heading_deg: int = 0,
                  throttle_pct: int = 0, alt_m: float = 0.0, climb_mps: float = 0.0
                  ) -> MAVLinkMessage:
    """VFR_HUD; only ``groundspeed`` is consumed."""
    return _BUILD.vfr_hud_encode(airspeed_mps, _finite("groundspeed", groundspeed_mps),
                                 heading_deg, throttle_pct, alt_m, climb_mps)


def build_scaled_imu(time_boot_ms: int, xacc_mps2: float, *, yacc_mps2: float = 0.0,
                     zacc_mps2: float = -STANDARD_GRAVITY_MPS2) -> MAVLinkMessage:
    """SCALED_IMU; accelerations [m/s^2] go on the wire in mG (int16)."""
    acc_mg = [round(_finite(n, a) / STANDARD_GRAVITY_MPS2 * 1000.0) for n, a in
              (("xacc", xacc_mps2), ("yacc", yacc_mps2), ("zacc", zacc_mps2))]
    if any(abs(a) > 32767 for a in acc_mg):
        raise ProtocolError(f"acceleration {acc_mg} mG does not fit int16")
    xacc_mg, yacc_mg, zacc_mg = acc_mg
    return _BUILD.scaled_imu_encode(time_boot_ms, xacc_mg, yacc_mg, zacc_mg, 0, 0, 0, 0, 0, 0)


def build_highres_imu(time_usec: int, xacc_mps2: float, *, yacc_mps2: float = 0.0,
                      zacc_mps2: float = -STANDARD_GRAVITY_MPS2) -> MAVLinkMessage:
    """HIGHRES_IMU with the accelerations [m/s^2] marked updated (fields_updated bits 0-2)."""
    return _BUILD.highres_imu_encode(time_usec, _finite("xacc", xacc_mps2), yacc_mps2, zacc_mps2,
                                     0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0b111)


def build_extended_sys_state(landed_state: LandedState) -> MAVLinkMessage:
    """EXTENDED_SYS_STATE (vtol_state undefined)."""
    return _BUILD.extended_sys_state_encode(dialect.MAV_VTOL_STATE_UNDEFINED, int(landed_state))


def build_brake_command(command: BrakeCommand) -> MAVLinkMessage:
    """BRAKE_COMMAND; ProtocolError unless 0 <= demand <= 1 and a DECEL target lies in
    (0, ``MAX_TARGET_DECEL_MPS2``]."""
    if not 0.0 <= command.demand <= 1.0:
        raise ProtocolError(f"brake demand {command.demand} outside 0..1")
    _check_target(command.brake_mode, command.target)
    return _BUILD.brake_command_encode(command.target_system, command.target_component,
                                       command.time_boot_ms, command.demand,
                                       dialect.UAVBRAKE_ARM_ARM if command.armed
                                       else dialect.UAVBRAKE_ARM_DISARM,
                                       int(command.brake_mode), command.target,
                                       dialect.UAVBRAKE_COMMAND_FLAGS_THROTTLE_IDLE
                                       if command.throttle_idle else 0)


def _check_target(mode: BrakeModeId, target: float) -> None:
    if mode == BrakeModeId.DECEL and not 0.0 < target <= MAX_TARGET_DECEL_MPS2:
        raise ProtocolError(f"BRAKE_COMMAND DECEL target {target} m/s^2 outside "
                            f"(0, {MAX_TARGET_DECEL_MPS2:g}]")
    if mode == BrakeModeId.STOP_AT and not 0.0 <= target <= MAX_STOP_POSITION_M:
        raise ProtocolError(f"BRAKE_COMMAND STOP_AT target {target} m outside "
                            f"0..{MAX_STOP_POSITION_M:g}")


def build_brake_status(status: BrakeStatus) -> MAVLinkMessage:
    """BRAKE_STATUS; NaN estimates are sent as NaN (a ground station shows them as unknown)."""
    wheels = status.wheels
    if len(wheels) > MAX_WHEELS:
        raise ProtocolError(f"BRAKE_STATUS holds up to {MAX_WHEELS} wheels, got {len(wheels)}")
    return _BUILD.brake_status_encode(
        status.time_usec, status.reference_speed_mps,
        _pad([w.slip for w in wheels]), _pad([w.slip_reference for w in wheels]),
        _pad([w.current_a for w in wheels]), _pad([w.clamp_force_n for w in wheels]),
        _pad([w.peak_friction for w in wheels]), _pad([w.optimal_slip for w in wheels]),
        int(status.faults), int(status.mode), [int(m) for m in _pad([w.mode for w in wheels])],
        [int(f) for f in _pad([w.ema_faults for w in wheels])], len(wheels),
        status.clock_offset_us, status.timesync_rtt_us, status.sample_age_max_s,
        int(status.brake_mode), status.brake_target, status.deceleration_mps2,
        int(status.brake_flags), int(status.role), status.stop_position_m)


def build_timesync(tc1_ns: int, ts1_ns: int) -> MAVLinkMessage:
    """TIMESYNC: a request (``tc1_ns`` 0, ``ts1_ns`` the requester's clock) or the answer to
    one (``tc1_ns`` the answerer's clock, ``ts1_ns`` the request's); ProtocolError outside
    int64."""
    for name, value in (("tc1", tc1_ns), ("ts1", ts1_ns)):
        if not -2 ** 63 <= value < 2 ** 63:
            raise ProtocolError(f"TIMESYNC {name} {value} ns outside int64")
    return _BUILD.timesync_encode(tc1_ns, ts1_ns)


def build_set_message_interval(target_system: int, target_component: int, message_id: int,
                               interval_us: int, confirmation: int = 0) -> MAVLinkMessage:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL asking for ``message_id`` every
    ``interval_us`` [us] (0: default rate, -1: off); ProtocolError on an interval below -1."""
    if interval_us < -1:
        raise ProtocolError(f"message interval {interval_us} us below -1")
    return _BUILD.command_long_encode(target_system, target_component,
                                      MAV_CMD_SET_MESSAGE_INTERVAL, confirmation % 256,
                                      float(message_id), float(interval_us), 0.0, 0.0, 0.0,
                                      0.0, 0.0)


def interval_us(rate_hz: float) -> int:
    """The SET_MESSAGE_INTERVAL interval [us] of ``rate_hz`` [Hz] (> 0)."""
    if not rate_hz > 0.0 or not math.isfinite(rate_hz):
        raise ProtocolError(f"message rate {rate_hz} Hz must be finite and > 0")
    return max(1, round(1e6 / rate_hz))


def build_command_ack(command: int, result: int, target_system: int = 0,
                      target_component: int = 0) -> MAVLinkMessage:
    """COMMAND_ACK of ``command`` with MAV_RESULT ``result``."""
    return _BUILD.command_ack_encode(command, int(result), 0, 0, target_system,
                                     target_component)


def build_heartbeat(system_status: int = dialect.MAV_STATE_ACTIVE) -> MAVLinkMessage:
    """HEARTBEAT of a companion component: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID."""
    return _BUILD.heartbeat_encode(dialect.MAV_TYPE_ONBOARD_CONTROLLER,
                                   dialect.MAV_AUTOPILOT_INVALID, 0, 0, system_status)


STATUSTEXT_MAX_CHARS = 50


def build_statustext(severity: int, text: str) -> MAVLinkMessage:
    """STATUSTEXT; ``severity`` is MAV_SEVERITY (0 emergency .. 7 debug).

    The field is ASCII: other characters (and control characters) become "?", and the text is
    cut to 50 characters."""
    if not 0 <= severity <= dialect.MAV_SEVERITY_DEBUG:
        raise ProtocolError(f"MAV_SEVERITY {severity} outside 0..7")
    ascii_text = "".join(c if " " <= c <= "~" else "?" for c in text[:STATUSTEXT_MAX_CHARS])
    return _BUILD.statustext_encode(severity, ascii_text.encode("ascii"))


def parse_wheel_distance(msg: dialect.MAVLink_wheel_distance_message) -> WheelDistance:
    """WHEEL_DISTANCE -> WheelDistance; ProtocolError on a bad count or non-finite distance."""
    if not 1 <= msg.count <= 16:
        raise ProtocolError(f"WHEEL_DISTANCE count {msg.count} outside 1..16")
    return WheelDistance(time_usec=msg.time_usec, distances_m=tuple(
        _finite("WHEEL_DISTANCE.distance", d) for d in msg.distance[:msg.count]))


def wheel_speeds_mps(previous: WheelDistance, current: WheelDistance) -> tuple[float, ...]:
    """Mean speed [m/s] of each wheel between two WHEEL_DISTANCE samples (divide by R for rad/s).

    ProtocolError if the time does not advance or the wheel count changes."""
    dt_s = (current.time_usec - previous.time_usec) * 1e-6
    if dt_s <= 0.0:
        raise ProtocolError(f"WHEEL_DISTANCE time went from {previous.time_usec} to "
                            f"{current.time_usec} us")
    if len(current.distances_m) != len(previous.distances_m):
        raise ProtocolError("WHEEL_DISTANCE wheel count changed")
    return tuple((d1 - d0) / dt_s for d0, d1 in zip(previous.distances_m, current.distances_m,
                                                     strict=True))


def _plausible_speed(source: str, speed_mps: float) -> float:
    if not 0.0 <= speed_mps <= MAX_GROUND_SPEED_MPS:  # also rejects NaN
        raise ProtocolError(f"{source} ground speed {speed_mps} m/s implausible")
    return speed_mps


def parse_ground_speed(msg: dialect.MAVLink_global_position_int_message
                       | dialect.MAVLink_vfr_hud_message) -> GroundSpeed:
    """GLOBAL_POSITION_INT (hypot(vx, vy)) or VFR_HUD (groundspeed) -> GroundSpeed [m/s]."""
    name = msg.get_type()
    if isinstance(msg, dialect.MAVLink_global_position_int_message):
        speed = math.hypot(msg.vx, msg.vy) / 100.0
        if msg.lat == 0 and msg.lon == 0:
            return GroundSpeed(msg.time_boot_ms, _plausible_speed(name, speed), name)
        if not (-900_000_000 <= msg.lat <= 900_000_000
                and -1_800_000_000 <= msg.lon <= 1_800_000_000):
            raise ProtocolError(f"{name} lat {msg.lat} lon {msg.lon} (degE7) outside the globe")
        return GroundSpeed(msg.time_boot_ms, _plausible_speed(name, speed), name,
                           msg.lat * 1e-7, msg.lon * 1e-7)
    if isinstance(msg, dialect.MAVLink_vfr_hud_message):
        return GroundSpeed(None, _plausible_speed(name, float(msg.groundspeed)), name)
    raise ProtocolError(f"{name} carries no ground speed")


def _plausible_accel(source: str, accel_mps2: float) -> float:
    if not -MAX_ACCEL_MPS2 <= accel_mps2 <= MAX_ACCEL_MPS2:
        raise ProtocolError(f"{source} xacc {accel_mps2} m/s^2 implausible")
    return accel_mps2


def parse_body_accel(msg: dialect.MAVLink_scaled_imu_message
                     | dialect.MAVLink_highres_imu_message) -> BodyAccel:
    """SCALED_IMU (mG) or HIGHRES_IMU (m/s^2, xacc must be marked updated) -> BodyAccel."""
    name = msg.get_type()
    if isinstance(msg, dialect.MAVLink_scaled_imu_message):
        accel = msg.xacc * 1e-3 * STANDARD_GRAVITY_MPS2
        return BodyAccel(msg.time_boot_ms * 1000, _plausible_accel(name, accel), name)
    if isinstance(msg, dialect.MAVLink_highres_imu_message):
        if not msg.fields_updated & 1:
            raise ProtocolError("HIGHRES_IMU xacc not updated in this message")
        return BodyAccel(msg.time_usec, _plausible_accel(name, float(msg.xacc)), name)
    raise ProtocolError(f"{name} carries no acceleration")


def parse_landed_state(msg: dialect.MAVLink_extended_sys_state_message) -> LandedStateReport:
    """EXTENDED_SYS_STATE -> LandedStateReport; ProtocolError on an undefined value."""
    try:
        return LandedStateReport(LandedState(msg.landed_state))
    except ValueError as error:
        raise ProtocolError(f"landed_state {msg.landed_state} undefined") from error


def parse_brake_command(msg: dialect.MAVLink_brake_command_message) -> BrakeCommand:
    """BRAKE_COMMAND -> BrakeCommand; ProtocolError on NaN, demand outside 0..1, bad arm, an
    undefined brake mode, a DECEL target outside (0, ``MAX_TARGET_DECEL_MPS2``]."""
    if not 0.0 <= msg.demand <= 1.0:
        raise ProtocolError(f"brake demand {msg.demand} outside 0..1")
    if msg.arm not in (dialect.UAVBRAKE_ARM_DISARM, dialect.UAVBRAKE_ARM_ARM):
        raise ProtocolError(f"BRAKE_COMMAND arm {msg.arm} undefined")
    try:
        mode = BrakeModeId(msg.brake_mode)
    except ValueError:
        raise ProtocolError(f"BRAKE_COMMAND brake_mode {msg.brake_mode} undefined") from None
    target = float(msg.target)
    _check_target(mode, target)
    return BrakeCommand(msg.target_system, msg.target_component, msg.time_boot_ms,
                        float(msg.demand), msg.arm == dialect.UAVBRAKE_ARM_ARM, mode,
                        target if mode in (BrakeModeId.DECEL, BrakeModeId.STOP_AT) else 0.0,
                        bool(msg.flags & dialect.UAVBRAKE_COMMAND_FLAGS_THROTTLE_IDLE))


def parse_brake_status(msg: dialect.MAVLink_brake_status_message) -> BrakeStatus:
    """BRAKE_STATUS -> BrakeStatus (for ground tools and tests); ProtocolError on bad enums."""
    if not 0 <= msg.wheel_count <= MAX_WHEELS:
        raise ProtocolError(f"wheel_count {msg.wheel_count} outside 0..{MAX_WHEELS}")
    try:
        wheels = tuple(WheelTelemetry(
            slip=msg.slip[i], slip_reference=msg.slip_reference[i], current_a=msg.current[i],
            clamp_force_n=msg.clamp_force[i], peak_friction=msg.peak_friction[i],
            optimal_slip=msg.optimal_slip[i], mode=BrakeMode(msg.wheel_mode[i]),
            ema_faults=msg.wheel_faults[i]) for i in range(msg.wheel_count))
        return BrakeStatus(time_usec=msg.time_usec, reference_speed_mps=msg.reference_speed,
                           mode=BrakeMode(msg.mode), faults=BrakeFault(msg.faults),
                           wheels=wheels, clock_offset_us=msg.clock_offset,
                           timesync_rtt_us=msg.timesync_rtt,
                           sample_age_max_s=msg.sample_age_max,
                           brake_mode=BrakeModeId(msg.brake_mode),
                           brake_target=msg.brake_target, deceleration_mps2=msg.deceleration,
                           brake_flags=BrakeFlags(msg.brake_flags),
                           stop_position_m=msg.stop_position, role=ServiceRole(msg.role))
    except ValueError as error:
        raise ProtocolError(f"BRAKE_STATUS: {error}") from error


def parse_command_long(msg: dialect.MAVLink_command_long_message
                       ) -> MessageIntervalRequest | None:
    """COMMAND_LONG -> MessageIntervalRequest for MAV_CMD_SET_MESSAGE_INTERVAL (None for any
    other command); ProtocolError on a message id or interval that is not a whole number in
    range."""
    if msg.command != MAV_CMD_SET_MESSAGE_INTERVAL:
        return None
    message_id, interval = msg.param1, msg.param2
    if not (math.isfinite(message_id) and message_id.is_integer()
            and 0 <= message_id <= 0xFFFFFF):
        raise ProtocolError(f"SET_MESSAGE_INTERVAL message id {message_id} invalid")
    if not (math.isfinite(interval) and interval.is_integer() and interval >= -1):
        raise ProtocolError(f"SET_MESSAGE_INTERVAL interval {interval} us invalid")
    return MessageIntervalRequest(msg.target_system, msg.target_component, int(message_id),
                                  int(interval), msg.confirmation)


def parse_timesync(msg: dialect.MAVLink_timesync_message) -> TimeSync:
    """TIMESYNC -> TimeSync; ProtocolError on a negative timestamp (both clocks count up from
    an epoch or a boot)."""
    if msg.tc1 < 0 or msg.ts1 < 0:
        raise ProtocolError(f"TIMESYNC tc1 {msg.tc1} / ts1 {msg.ts1} ns negative")
    return TimeSync(msg.tc1, msg.ts1)


def parse_command_ack(msg: dialect.MAVLink_command_ack_message) -> CommandAck:
    """COMMAND_ACK -> CommandAck (the result as CommandResult when the dialect knows it)."""
    try:
        result: CommandResult | int = CommandResult(msg.result)
    except ValueError:
        result = int(msg.result)
    return CommandAck(msg.command, result, getattr(msg, "target_system", 0),
                      getattr(msg, "target_component", 0))


ParsedMessage = (WheelDistance | GroundSpeed | BodyAccel | LandedStateReport | BrakeCommand
                 | BrakeStatus | MessageIntervalRequest | CommandAck | TimeSync)

# Keyed by get_type(), the name the dialect gives each message class, so every parser gets the
# class it is annotated for: the one relation a dict's value type cannot state, hence Any.
_PARSERS: dict[str, Callable[[Any], ParsedMessage | None]] = {
    "WHEEL_DISTANCE": parse_wheel_distance,
    "GLOBAL_POSITION_INT": parse_ground_speed,
    "VFR_HUD": parse_ground_speed,
    "SCALED_IMU": parse_body_accel,
    "HIGHRES_IMU": parse_body_accel,
    "EXTENDED_SYS_STATE": parse_landed_state,
    "BRAKE_COMMAND": parse_brake_command,
    "BRAKE_STATUS": parse_brake_status,
    "COMMAND_LONG": parse_command_long,
    "COMMAND_ACK": parse_command_ack,
    "TIMESYNC": parse_timesync,
}
CONSUMED_MESSAGES = frozenset(_PARSERS)


def parse_message(msg: MAVLinkMessage) -> ParsedMessage | None:
    """The dataclass of a consumed message, None for any other; ProtocolError if implausible."""
    parser = _PARSERS.get(msg.get_type())
    return None if parser is None else parser(msg)


def signing_timestamp(unix_time_s: float) -> int:
    """MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time [s]."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S))


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's ``signing setup PASSPHRASE`` uses: sha256(passphrase)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing of one link. ``repr`` never shows the key."""

    secret_key: bytes = field(repr=False)
    """32 bytes."""
    initial_timestamp: int
    """First outgoing timestamp, 10 us since 2015-01-01: use
    ``max(signing_timestamp(time.time()), last persisted + 1)`` so a timestamp is never reused."""
    link_id: int = 0
    sign_outgoing: bool = True
    allow_unsigned_msgids: frozenset[int] = frozenset()
    """Message ids accepted unsigned (say, RADIO_STATUS from a radio); empty by default, and
    BRAKE_COMMAND should never be in it."""

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ProtocolError(f"signing key must be 32 bytes, got {len(self.secret_key)}")
        if not 0 <= self.link_id <= 255:
            raise ProtocolError(f"link_id {self.link_id} outside 0..255")


class _MAVLink(dialect.MAVLink):
    """pymavlink's parser with the signature checked before the timestamp is recorded.

    pymavlink 2.4.50 stores a message's timestamp for its (link, system, component) stream
    before comparing the signature, so one forged message with a far-future timestamp would make
    every genuine message of that stream 'old' and rejected. Checking the hash first keeps
    forgeries from touching the replay state. ``stale_timestamp`` tells the two failures apart:
    True after a correctly keyed message whose timestamp was refused.
    """

    stale_timestamp = False

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        assert self.signing.secret_key is not None
        digest = hashlib.sha256(self.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        self.stale_timestamp = False
        if digest != bytes(msgbuf[-6:]):
            return False
        ok = bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        self.stale_timestamp = not ok
        return ok


@dataclass(slots=True)
class MavlinkCounters:
    """What a MavlinkEndpoint accepted and rejected, by cause."""

    accepted: int = 0
    signed_accepted: int = 0
    """Of ``accepted``: messages with a valid signature (with signing configured)."""
    bad_crc: int = 0
    garbage_bytes: int = 0
    """Bytes skipped while looking for a frame start."""
    unsigned_rejected: int = 0
    """Unsigned messages dropped because signing is configured."""
    bad_signature: int = 0
    """Signed messages with a wrong signature, or a replayed/old timestamp."""
    stale_timestamp: int = 0
    """Of ``bad_signature``: signed with our key, but the timestamp was not newer than the last
    one of its (link, system, component) stream (a replay), or a new stream's was more than
    60 s behind ours (a sender whose clock or persisted timestamp is behind)."""
    malformed: int = 0
    """Frames with a bad length, bad flags or a payload that does not unpack."""
    unknown_id: int = 0
    """Well-formed frames of a message id not in the dialect."""
    parser_errors: int = 0
    """Exceptions out of pymavlink itself; the parser is reset after each (should stay 0)."""


class MavlinkEndpoint:
    """One MAVLink link's codec: ``feed(bytes) -> [messages]`` and ``pack(message) -> bytes``.

    Wraps one pymavlink ``MAVLink`` object in robust-parsing mode. With a SigningConfig,
    outgoing messages are signed, and incoming unsigned or wrongly signed ones are dropped and
    counted. Not thread-safe: where one thread reads a link and another writes it, give each its
    own endpoint (same ids and key); the receiving one only checks, the sending one only signs.
    """

    def __init__(self, source_system: int, source_component: int,
                 signing: SigningConfig | None = None) -> None:
        """``source_system``/``source_component``: our ids on outgoing messages (pymavlink
        defaults to 0/0, so they are required)."""
        self._mav = _MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._mav.robust_parsing = True
        self.counters = MavlinkCounters()
        self.signing_enabled = signing is not None
        if signing is not None:
            allowed = signing.allow_unsigned_msgids
            self._mav.signing.secret_key = bytes(signing.secret_key)
            self._mav.signing.timestamp = signing.initial_timestamp
            self._mav.signing.link_id = signing.link_id
            self._mav.signing.sign_outgoing = signing.sign_outgoing
            self._mav.signing.allow_unsigned_callback = (
                lambda _mav, msg_id: msg_id in allowed)

    @property
    def source_system(self) -> int:
        return int(self._mav.srcSystem)

    @property
    def source_component(self) -> int:
        return int(self._mav.srcComponent)

    @property
    def signing_timestamp(self) -> int:
        """The next outgoing signing timestamp; persist it to never reuse one after a restart."""
        return self._mav.signing.timestamp

    def advance_signing_timestamp(self, at_least: int) -> None:
        """Sign from ``at_least`` on, if that is later than the next timestamp (never back).
        Like ``pack``, not thread-safe: hold the link's lock where another thread packs."""
        self._mav.signing.timestamp = max(self._mav.signing.timestamp, at_least)

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Serialise ``msg`` (MAVLink 2, signed if configured) and advance the sequence number."""
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return data

    def feed(self, data: bytes) -> list[MAVLinkMessage]:
        """Parse ``data`` (any chunk of a byte stream) into the messages accepted; never raises.

        Partial frames wait for the next call. Rejects are counted in ``counters``."""
        out: list[MAVLinkMessage] = []
        chunk = bytes(data)
        while True:
            try:
                msg = self._mav.parse_char(chunk)
            except Exception:  # pymavlink must never take the daemon down
                self.counters.parser_errors += 1
                self._mav.buf = bytearray()
                self._mav.buf_index = 0
                self._mav.expected_length = dialect.HEADER_LEN_V1 + 2
                return out
            chunk = b""
            if msg is None:
                return out
            self._classify(msg, out)

    def _classify(self, msg: MAVLinkMessage, out: list[MAVLinkMessage]) -> None:
        if isinstance(msg, dialect.MAVLink_bad_data):
            reason = msg.reason
            if reason == "Bad prefix":
                self.counters.garbage_bytes += len(msg.data)
            elif "CRC" in reason:
                self.counters.bad_crc += 1
            elif reason == "Invalid signature":
                signed = (len(msg.data) > 2 and msg.data[0] == dialect.PROTOCOL_MARKER_V2
                          and msg.data[2] & dialect.MAVLINK_IFLAG_SIGNED)
                if signed:
                    self.counters.bad_signature += 1
                    self.counters.stale_timestamp += int(self._mav.stale_timestamp)
                else:
                    self.counters.unsigned_rejected += 1
            else:
                self.counters.malformed += 1
        elif isinstance(msg, dialect.MAVLink_unknown):
            self.counters.unknown_id += 1
        else:
            self.counters.accepted += 1
            self.counters.signed_accepted += int(msg.get_signed())
            out.append(msg)
