"""MAVLink: dialect, round trips of every message used, plausibility, parser counters, signing."""

from __future__ import annotations

import math
import os
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import all as all_dialects

from protocols import ProtocolError
from protocols import mavlink_codec as mc
from protocols.generated import uavbrake as dialect
from protocols.regenerate import DIALECT_XML, GENERATED_MODULE, generate

KEY = bytes(range(32))
T0 = mc.signing_timestamp(1_760_000_000.0)


def _trip(msg: mc.MAVLinkMessage) -> mc.MAVLinkMessage:
    """Pack on one endpoint, parse on another: exactly one message comes out."""
    out = mc.MavlinkEndpoint(1, 191).feed(mc.MavlinkEndpoint(1, 1).pack(msg))
    assert len(out) == 1
    return out[0]


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_generated_dialect_is_up_to_date(tmp_path) -> None:
    fresh = tmp_path / "uavbrake.py"
    generate(fresh, DIALECT_XML)
    assert fresh.read_bytes() == GENERATED_MODULE.read_bytes(), (
        "protocols/generated/uavbrake.py is stale: run python -m protocols.regenerate")


def test_dialect_ids_are_free_in_every_shipped_dialect() -> None:
    ours = {dialect.MAVLINK_MSG_ID_BRAKE_STATUS, dialect.MAVLINK_MSG_ID_BRAKE_COMMAND}
    assert ours == {42650, 42651}
    assert not ours & set(all_dialects.mavlink_map)


def test_component_metadata_is_mavlinks_definition() -> None:
    """COMPONENT_METADATA (397) is in MAVLink's development.xml, not in pymavlink 2.4.50's
    dialects: ours must hash like the upstream one, whose CRC_EXTRA is 182 (the generated C
    header, mavlink_msg_component_metadata.h), or no ground station would accept it."""
    msg = dialect.MAVLink_component_metadata_message(1, 2, b"mftp://general.json")
    assert (msg.id, msg.crc_extra) == (397, 182)
    assert 397 not in all_dialects.mavlink_map
    assert _trip(msg).uri == "mftp://general.json"


@given(st.integers(0, 2**64 - 1),
       st.lists(st.floats(-1e9, 1e9), min_size=1, max_size=16))
def test_wheel_distance_round_trip(time_usec: int, distances: list[float]) -> None:
    got = mc.parse_message(_trip(mc.build_wheel_distance(time_usec, distances)))
    assert got == mc.WheelDistance(time_usec, tuple(distances))  # float64 on the wire


@given(st.integers(0, 2**32 - 1), st.floats(-100, 100), st.floats(-100, 100))
def test_global_position_int_round_trip(time_boot_ms: int, vx: float, vy: float) -> None:
    msg = mc.build_global_position_int(time_boot_ms, vx, vy)
    got = mc.parse_message(_trip(msg))
    expected = math.hypot(round(vx * 100), round(vy * 100)) / 100
    assert got == mc.GroundSpeed(time_boot_ms, pytest.approx(expected), "GLOBAL_POSITION_INT")
    assert abs(got.speed_mps - math.hypot(vx, vy)) <= 0.01  # cm/s quantisation


@given(st.floats(0, 150))
def test_vfr_hud_round_trip(groundspeed: float) -> None:
    got = mc.parse_message(_trip(mc.build_vfr_hud(groundspeed)))
    assert got == mc.GroundSpeed(None, _f32(groundspeed), "VFR_HUD")


@given(st.integers(0, 2**32 - 1), st.floats(-150, 150))
def test_scaled_imu_round_trip(time_boot_ms: int, xacc: float) -> None:
    got = mc.parse_message(_trip(mc.build_scaled_imu(time_boot_ms, xacc)))
    assert isinstance(got, mc.BodyAccel) and got.source == "SCALED_IMU"
    assert got.time_usec == time_boot_ms * 1000
    assert got.accel_x_mps2 == pytest.approx(xacc, abs=mc.STANDARD_GRAVITY_MPS2 * 5e-4 + 1e-9)


@given(st.integers(0, 2**64 - 1), st.floats(-150, 150))
def test_highres_imu_round_trip(time_usec: int, xacc: float) -> None:
    got = mc.parse_message(_trip(mc.build_highres_imu(time_usec, xacc)))
    assert got == mc.BodyAccel(time_usec, _f32(xacc), "HIGHRES_IMU")


@given(st.sampled_from(mc.LandedState))
def test_extended_sys_state_round_trip(state: mc.LandedState) -> None:
    got = mc.parse_message(_trip(mc.build_extended_sys_state(state)))
    assert got == mc.LandedStateReport(state)
    assert got.on_ground == (state is mc.LandedState.ON_GROUND)


brake_commands = st.builds(mc.BrakeCommand, st.integers(0, 255), st.integers(0, 255),
                           st.integers(0, 2**32 - 1), st.floats(0, 1), st.booleans(),
                           st.sampled_from(mc.BrakeModeId),
                           st.floats(0.5, mc.MAX_TARGET_DECEL_MPS2, width=32), st.booleans())


@given(brake_commands)
def test_brake_command_round_trip(command: mc.BrakeCommand) -> None:
    got = mc.parse_message(_trip(mc.build_brake_command(command)))
    target = command.target if command.brake_mode in (mc.BrakeModeId.DECEL,
                                                      mc.BrakeModeId.STOP_AT) else 0.0
    assert got == mc.BrakeCommand(command.target_system, command.target_component,
                                  command.time_boot_ms, _f32(command.demand), command.armed,
                                  command.brake_mode, target, command.throttle_idle)


def test_brake_command_from_a_sender_without_the_mode_fields() -> None:
    """brake_mode and target are MAVLink 2 extensions: a BRAKE_COMMAND packed without them
    (today's senders) parses as MAX, and the message's CRC_EXTRA is the one before them."""
    old = dialect.MAVLink_brake_command_message(1, 191, 7, 0.8, 1)
    assert old.crc_extra == dialect.MAVLink_brake_command_message.crc_extra
    got = mc.parse_message(_trip(old))
    assert isinstance(got, mc.BrakeCommand)
    assert (got.brake_mode, got.target, got.demand) == (mc.BrakeModeId.MAX, 0.0, _f32(0.8))


f32s = st.floats(-1e6, 1e6, width=32)
wheel_telemetry = st.builds(mc.WheelTelemetry, f32s, f32s, f32s, f32s, f32s, f32s,
                            st.sampled_from(mc.BrakeMode), st.integers(0, 255))


@given(st.builds(mc.BrakeStatus, st.integers(0, 2**64 - 1), f32s, st.sampled_from(mc.BrakeMode),
                 st.integers(0, 511).map(mc.BrakeFault),
                 st.lists(wheel_telemetry, max_size=4).map(tuple),
                 st.integers(-2**63, 2**63 - 1), st.integers(0, 2**32 - 1), f32s,
                 st.sampled_from(mc.BrakeModeId), f32s, f32s, st.sampled_from(mc.BrakeFlags),
                 f32s, st.sampled_from(mc.ServiceRole)))
def test_brake_status_round_trip(status: mc.BrakeStatus) -> None:
    assert mc.parse_message(_trip(mc.build_brake_status(status))) == status


def test_brake_status_from_a_sender_without_the_clock_fields() -> None:
    """The clock fields are MAVLink 2 extensions: a BRAKE_STATUS packed without them (an
    older uavbrake) parses with 0s, and the message's CRC_EXTRA is the one before them."""
    old = dialect.MAVLink_brake_status_message(5, 30.0, *[[0.0] * 4] * 6, 0, 2, [2] * 4,
                                                [0] * 4, 1)
    assert old.crc_extra == 162
    got = mc.parse_message(_trip(old))
    assert isinstance(got, mc.BrakeStatus)
    assert (got.clock_offset_us, got.timesync_rtt_us, got.sample_age_max_s) == (0, 0, 0.0)
    assert (got.brake_mode, got.brake_flags) == (mc.BrakeModeId.MAX, mc.BrakeFlags.NONE)


@given(st.integers(0, 2**63 - 1), st.integers(0, 2**63 - 1))
def test_timesync_round_trip(tc1: int, ts1: int) -> None:
    got = mc.parse_message(_trip(mc.build_timesync(tc1, ts1)))
    assert got == mc.TimeSync(tc1, ts1)
    assert got.is_request == (tc1 == 0)


@given(st.integers(0, 7), st.text(max_size=80))
def test_statustext_and_heartbeat_round_trip(severity: int, text: str) -> None:
    got = _trip(mc.build_statustext(severity, text))
    assert got.severity == severity
    assert got.text == "".join(c if " " <= c <= "~" else "?" for c in text)[:50]
    heartbeat = _trip(mc.build_heartbeat())
    assert heartbeat.type == dialect.MAV_TYPE_ONBOARD_CONTROLLER
    assert heartbeat.autopilot == dialect.MAV_AUTOPILOT_INVALID
    assert mc.parse_message(heartbeat) is None  # produced, not consumed


def test_parsers_reject_implausible_values() -> None:
    bad = [
        dialect.MAVLink_brake_command_message(1, 191, 0, math.nan, 1),
        dialect.MAVLink_brake_command_message(1, 191, 0, 1.5, 1),
        dialect.MAVLink_brake_command_message(1, 191, 0, 0.5, 7),
        dialect.MAVLink_brake_command_message(1, 191, 0, 0.5, 1, 9, 0.0),
        dialect.MAVLink_brake_command_message(1, 191, 0, 0.5, 1, int(mc.BrakeModeId.DECEL),
                                              0.0),
        dialect.MAVLink_brake_command_message(1, 191, 0, 0.5, 1, int(mc.BrakeModeId.DECEL),
                                              math.nan),
        dialect.MAVLink_brake_command_message(1, 191, 0, 0.5, 1, int(mc.BrakeModeId.DECEL),
                                              25.0),
        dialect.MAVLink_vfr_hud_message(0, -1.0, 0, 0, 0, 0),
        dialect.MAVLink_vfr_hud_message(0, math.inf, 0, 0, 0, 0),
        dialect.MAVLink_highres_imu_message(0, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1),
        dialect.MAVLink_highres_imu_message(0, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        dialect.MAVLink_extended_sys_state_message(0, 9),
        dialect.MAVLink_wheel_distance_message(0, 0, [0.0] * 16),
        dialect.MAVLink_wheel_distance_message(0, 1, [math.nan] + [0.0] * 15),
        dialect.MAVLink_brake_status_message(0, 0, *[[0.0] * 4] * 6, 0, 9, [0] * 4, [0] * 4, 1),
        dialect.MAVLink_timesync_message(-5, 10),
    ]
    for msg in bad:
        with pytest.raises(ProtocolError):
            mc.parse_message(_trip(msg))


def test_builders_refuse_what_the_wire_cannot_carry() -> None:
    with pytest.raises(ProtocolError):
        mc.build_global_position_int(0, 400.0, 0.0)
    with pytest.raises(ProtocolError):
        mc.build_scaled_imu(0, math.nan)
    with pytest.raises(ProtocolError):
        mc.build_wheel_distance(0, [])
    with pytest.raises(ProtocolError):
        mc.build_brake_command(mc.BrakeCommand(1, 1, 0, 1.01, True))
    with pytest.raises(ProtocolError):
        mc.build_statustext(8, "x")


def test_wheel_speeds_from_distances() -> None:
    a = mc.WheelDistance(1_000_000, (10.0, 20.0))
    b = mc.WheelDistance(1_100_000, (12.0, 21.0))
    assert mc.wheel_speeds_mps(a, b) == pytest.approx((20.0, 10.0))
    with pytest.raises(ProtocolError):
        mc.wheel_speeds_mps(b, a)
    with pytest.raises(ProtocolError):
        mc.wheel_speeds_mps(a, mc.WheelDistance(2_000_000, (1.0,)))


def test_brake_command_addressing() -> None:
    command = mc.BrakeCommand(1, 191, 0, 0.3, True)
    assert command.is_for(1, 191)
    assert not command.is_for(1, 192)
    assert mc.BrakeCommand(0, 0, 0, 0.3, True).is_for(5, 5)


def test_parser_counts_garbage_bad_crc_and_unknown_and_splits_across_feeds() -> None:
    tx = mc.MavlinkEndpoint(1, 1)
    rx = mc.MavlinkEndpoint(1, 191)
    good = tx.pack(mc.build_vfr_hud(12.0))
    corrupt = bytearray(tx.pack(mc.build_vfr_hud(13.0)))
    corrupt[12] ^= 0xFF
    unknown = bytearray(tx.pack(mc.build_vfr_hud(14.0)))
    unknown[7:10] = (0xFFFFFF).to_bytes(3, "little")  # an id no dialect has; CRC then unknowable
    stream = b"\x00garbage" + good + bytes(corrupt) + good
    out = []
    for i in range(0, len(stream), 5):  # arbitrary split points
        out += rx.feed(stream[i:i + 5])
    assert [m.groundspeed for m in out] == [12.0, 12.0]
    assert rx.counters.garbage_bytes == 8
    assert rx.counters.bad_crc == 1
    assert rx.feed(bytes(unknown)) == [] and rx.counters.unknown_id == 1
    assert rx.counters.accepted == 2 and rx.counters.parser_errors == 0


def _signed(key: bytes, timestamp: int = T0, system: int = 1, component: int = 1) -> bytes:
    tx = mc.MavlinkEndpoint(system, component, mc.SigningConfig(key, timestamp))
    return tx.pack(mc.build_brake_command(mc.BrakeCommand(1, 191, 0, 0.4, True)))


def _receiver() -> mc.MavlinkEndpoint:
    return mc.MavlinkEndpoint(1, 191, mc.SigningConfig(KEY, T0))


def test_signing_accepts_the_right_key_and_rejects_unsigned_and_wrong_keys() -> None:
    rx = _receiver()
    assert len(rx.feed(_signed(KEY))) == 1
    unsigned = mc.MavlinkEndpoint(1, 1).pack(mc.build_brake_command(
        mc.BrakeCommand(1, 191, 0, 0.9, True)))
    assert rx.feed(unsigned) == []
    assert rx.feed(_signed(os.urandom(32), T0 + 10)) == []
    mavlink1 = mc.build_heartbeat().pack(dialect.MAVLink(None, 1, 1), force_mavlink1=True)
    assert mavlink1[0] == dialect.PROTOCOL_MARKER_V1
    assert rx.feed(mavlink1) == []  # a MAVLink 1 frame cannot be signed at all
    c = rx.counters
    assert (c.accepted, c.unsigned_rejected, c.bad_signature) == (1, 2, 1)
    assert (c.signed_accepted, c.stale_timestamp) == (1, 0)  # the wrong key: not a timestamp


def test_signing_rejects_a_replay() -> None:
    rx = _receiver()
    frame = _signed(KEY, T0 + 5)
    assert len(rx.feed(frame)) == 1
    assert rx.feed(frame) == []
    assert rx.counters.bad_signature == 1
    assert rx.counters.stale_timestamp == 1


def test_a_new_stream_more_than_a_minute_behind_is_a_stale_timestamp_not_a_key() -> None:
    rx = _receiver()
    behind = mc.SIGNING_TICKS_PER_S * 61
    assert rx.feed(_signed(KEY, T0 - behind)) == []
    assert rx.feed(_signed(os.urandom(32), T0 - behind, system=2)) == []
    c = rx.counters
    assert (c.bad_signature, c.stale_timestamp, c.signed_accepted) == (2, 1, 0)
    assert len(rx.feed(_signed(KEY, T0 - 1000, system=3))) == 1  # within the minute
    assert c.signed_accepted == 1


def test_a_forged_future_timestamp_does_not_lock_out_the_genuine_stream() -> None:
    forged = _signed(os.urandom(32), T0 + 10**12)
    genuine = _signed(KEY, T0 + 1)
    rx = _receiver()
    assert rx.feed(forged) == [] and len(rx.feed(genuine)) == 1
    # plain pymavlink 2.4.50 records the forged timestamp first and then drops the genuine one;
    # if this starts failing, upstream fixed it and mavlink_codec._MAVLink can go
    plain = dialect.MAVLink(None)
    plain.robust_parsing = True
    plain.signing.secret_key = KEY
    plain.signing.timestamp = T0
    plain.parse_buffer(forged)
    assert isinstance(plain.parse_buffer(genuine)[0], dialect.MAVLink_bad_data)


def test_allow_unsigned_ids_lets_only_those_through() -> None:
    rx = mc.MavlinkEndpoint(1, 191, mc.SigningConfig(
        KEY, T0, allow_unsigned_msgids=frozenset({dialect.MAVLINK_MSG_ID_HEARTBEAT})))
    tx = mc.MavlinkEndpoint(1, 1)
    assert len(rx.feed(tx.pack(mc.build_heartbeat()))) == 1
    assert rx.feed(tx.pack(mc.build_brake_command(mc.BrakeCommand(1, 191, 0, 1.0, True)))) == []
    # accepted unsigned: not a correctly signed message (it cannot clear a signing mismatch)
    assert (rx.counters.accepted, rx.counters.signed_accepted) == (1, 0)


def test_outgoing_messages_are_signed_with_increasing_timestamps() -> None:
    tx = mc.MavlinkEndpoint(1, 191, mc.SigningConfig(KEY, T0))
    frames = [tx.pack(mc.build_heartbeat()) for _ in range(3)]
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps == [T0, T0 + 1, T0 + 2] and tx.signing_timestamp == T0 + 3
    assert [f[4] for f in frames] == [0, 1, 2]  # sequence numbers advance


def test_signing_helpers() -> None:
    assert mc.signing_timestamp(1420070400.0 + 1.5) == 150_000
    assert mc.signing_timestamp(0.0) == 0
    key = mc.key_from_passphrase("hello")
    assert len(key) == 32
    assert "secret_key" not in repr(mc.SigningConfig(key, 0))
    with pytest.raises(ProtocolError):
        mc.SigningConfig(b"short", 0)


@given(st.sampled_from([9000, 33, 105, 26, 245]), st.integers(-1, 10_000_000),
       st.integers(0, 255))
def test_set_message_interval_round_trip(message_id: int, interval: int,
                                         confirmation: int) -> None:
    got = mc.parse_message(_trip(mc.build_set_message_interval(1, 1, message_id, interval,
                                                               confirmation)))
    assert got == mc.MessageIntervalRequest(1, 1, message_id, interval, confirmation)
    assert got.rate_hz == (1e6 / interval if interval > 0 else None)


def test_interval_and_ack_codecs() -> None:
    assert mc.interval_us(50.0) == 20_000 and mc.interval_us(3e6) == 1
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ProtocolError):
            mc.interval_us(bad)
    with pytest.raises(ProtocolError):
        mc.build_set_message_interval(1, 1, 9000, -2)
    ack = mc.parse_message(_trip(mc.build_command_ack(511, mc.CommandResult.DENIED, 1, 191)))
    assert ack == mc.CommandAck(511, mc.CommandResult.DENIED, 1, 191)
    unknown = mc.parse_message(_trip(mc.build_command_ack(511, 200)))
    assert isinstance(unknown, mc.CommandAck) and unknown.result == 200
    # Another command is not ours to parse; a broken interval request is implausible.
    other = dialect.MAVLink(None).command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert mc.parse_message(_trip(other)) is None
    broken = dialect.MAVLink(None).command_long_encode(1, 1, 511, 0, 9000.5, 100, 0, 0, 0, 0, 0)
    with pytest.raises(ProtocolError, match="message id"):
        mc.parse_message(_trip(broken))
