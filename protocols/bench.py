"""Costs of the protocols: encode/decode per frame, per message, per loop record; log volume.

``run(quick)`` returns a JSON-able dict; ``uavbrake bench`` prints it. A benchmark, not a test:
it asserts nothing. Figures are means over many calls on this machine, in microseconds.
"""

from __future__ import annotations

import io
import os
import random
import time
from collections.abc import Callable
from typing import Any

import msgpack
import zstandard

from protocols import mavlink_codec as mc
from protocols.can_codec import (
    EmaCommand,
    EmaMode,
    EmaStatus,
    FrameKind,
    FrameValidator,
    bus_load,
    decode_frame,
    encode_command,
    encode_status,
)
from protocols.mcap_log import LogWriter, LogWriterConfig, encode_record

CONTROL_RATE_HZ = 500
WHEELS = 2


def _mean_us(fn: Callable[[int], object], calls: int) -> float:
    """Mean wall time of fn(i) over ``calls`` calls [us]."""
    start_ns = time.perf_counter_ns()
    for i in range(calls):
        fn(i)
    return (time.perf_counter_ns() - start_ns) / calls / 1000.0


def sample_loop_record(index: int, wheels: int = WHEELS) -> dict[str, Any]:
    """A loop record of the size the daemon writes (log_schema.json), no simulator truth.

    Measured values carry seeded noise so that they print at full precision and compress as
    real ones do (identical records would compress to nothing)."""
    rng = random.Random(index)

    def noisy(value: float, sigma: float) -> float:
        return value + rng.gauss(0.0, sigma)

    return {
        "t_s": index / CONTROL_RATE_HZ,
        "loop": {"index": index, "start_ns": 10**9 + index * 2_000_000 + rng.randrange(90_000),
                 "compute_us": noisy(150.0, 20.0), "lateness_us": noisy(85.0, 15.0),
                 "overruns": 0},
        "aircraft": {"speed_mps": noisy(60.0 - index * 1e-3, 0.05),
                     "speed_age_s": (index % 50) * 0.002, "accel_mps2": noisy(-3.1, 0.3),
                     "accel_age_s": 0.002, "mode": "BRAKING"},
        "wheels": [{"wheel_speed_radps": noisy(180.0 - index * 1e-3, 0.2),
                    "wheel_speed_age_s": 0.002, "motor_current_a": noisy(12.3, 0.05),
                    "clamp_force_n": round(noisy(21000.0, 20.0) / 4) * 4.0,
                    "motor_speed_radps": round(noisy(-2.5, 0.5) * 2) / 2,
                    "ema_age_s": noisy(0.0012, 1e-4), "slip": noisy(0.09, 0.005),
                    "slip_reference": 0.1, "current_cmd_a": noisy(12.75, 0.1), "mode": "BRAKING",
                    "controller": {"theta_hat_0": noisy(0.8, 0.01),
                                   "theta_hat_1": noisy(-0.05, 0.01),
                                   "critic_w_0": noisy(1.5e-3, 1e-5),
                                   "critic_w_1": noisy(2.5e-4, 1e-6),
                                   "excitation": noisy(0.01, 0.001),
                                   "optimal_slip": noisy(0.11, 0.001)}}
                   for _ in range(wheels)],
    }


def _can(calls: int) -> dict[str, float]:
    status = EmaStatus(12.5, 21000.0, -3.0, 60.0)
    command = EmaCommand(12.75, EmaMode.CURRENT)
    status_frames = [encode_status(1, status, i % 16) for i in range(16)]
    command_frame = encode_command(1, command, 3)
    validator = FrameValidator([1], [FrameKind.STATUS], max_age_s=1.0)
    return {
        "encode_status_us": _mean_us(lambda i: encode_status(1, status, i % 16), calls),
        "decode_status_us": _mean_us(lambda i: decode_frame(*status_frames[i % 16]), calls),
        "encode_command_us": _mean_us(lambda i: encode_command(1, command, i % 16), calls),
        "decode_command_us": _mean_us(lambda _i: decode_frame(*command_frame), calls),
        "validator_accept_status_us": _mean_us(
            lambda i: validator.accept(*status_frames[i % 16], rx_time_s=0.0, now_s=0.0), calls),
    }


def _mavlink(calls: int) -> dict[str, float]:
    key = bytes(range(32))
    status = mc.BrakeStatus(1, 55.0, mc.BrakeMode.BRAKING, mc.BrakeFault(0), tuple(
        mc.WheelTelemetry(0.09, 0.1, 12.3, 21000.0, 0.8, 0.11, mc.BrakeMode.BRAKING, 0)
        for _ in range(WHEELS)))
    command = mc.BrakeCommand(1, 191, 1000, 0.6, True)
    plain = mc.MavlinkEndpoint(1, 191)
    signed_tx = mc.MavlinkEndpoint(1, 1, mc.SigningConfig(key, 10**9))
    signed_rx = mc.MavlinkEndpoint(1, 191, mc.SigningConfig(key, 10**9))
    command_bytes = plain.pack(mc.build_brake_command(command))
    signed_frames = [signed_tx.pack(mc.build_brake_command(command)) for _ in range(calls)]
    return {
        "build_and_pack_brake_status_us": _mean_us(
            lambda _i: plain.pack(mc.build_brake_status(status)), calls),
        "feed_and_parse_brake_command_us": _mean_us(
            lambda _i: mc.parse_message(plain.feed(command_bytes)[0]), calls),
        "pack_signed_brake_command_us": _mean_us(
            lambda _i: signed_tx.pack(mc.build_brake_command(command)), calls),
        "feed_and_parse_signed_brake_command_us": _mean_us(
            lambda i: mc.parse_message(signed_rx.feed(signed_frames[i])[0]), calls),
    }


def _loop_record(calls: int) -> dict[str, float]:
    records = [sample_loop_record(i) for i in range(calls)]
    json_bytes = [encode_record(r) for r in records[:1000]]
    packed = [msgpack.packb(r) for r in records[:1000]]
    writer = LogWriter(io.BytesIO(), LogWriterConfig(queue_size=calls + 1))
    enqueue_us = _mean_us(lambda i: writer.write_loop(records[i]), calls)
    writer.close()
    return {
        "json_encode_us": _mean_us(lambda i: encode_record(records[i]), calls),
        "json_bytes": sum(map(len, json_bytes)) / len(json_bytes),
        "log_writer_enqueue_us": enqueue_us,
        # a binary reference: what msgpack would save (not an encoding the viewers open)
        "msgpack_encode_us": _mean_us(lambda i: msgpack.packb(records[i]), calls),
        "msgpack_bytes": sum(map(len, packed)) / len(packed),
        "json_zstd_bytes": len(zstandard.compress(b"".join(json_bytes))) / len(json_bytes),
        "msgpack_zstd_bytes": len(zstandard.compress(b"".join(packed))) / len(packed),
    }


def _log_volume(seconds: float) -> dict[str, float]:
    """Write ``seconds`` of 500 Hz loops (and, separately, their raw CAN) and scale to 1 min.

    Records cycle through a pool of 1000 (longer than a 0.5 s chunk), so the producer costs
    nothing and the wall time until ``close()`` returns is the writer thread's work."""
    loops = int(seconds * CONTROL_RATE_HZ)
    pool = [sample_loop_record(i) for i in range(1000)]
    out: dict[str, float] = {}
    status_frame = encode_status(0, EmaStatus(12.5, 21000.0, -3.0, 60.0), 0)[1]
    for label, with_can in (("loop_only", False), ("loop_and_can_raw", True)):
        buf = io.BytesIO()
        writer = LogWriter(buf, LogWriterConfig(queue_size=loops * 5 + 1))
        start_ns = time.perf_counter_ns()
        for i in range(loops):
            log_time_ns = i * 2_000_000
            writer.write_loop(pool[i % len(pool)], log_time_ns=log_time_ns)
            if with_can:
                for w in range(WHEELS):
                    writer.write_can_raw(i / 500, 0x110 + w, status_frame, "rx",
                                         log_time_ns=log_time_ns)
                    writer.write_can_raw(i / 500, 0x100 + w, status_frame[:4], "tx",
                                         log_time_ns=log_time_ns)
        health = writer.close(timeout_s=120.0)
        elapsed_s = (time.perf_counter_ns() - start_ns) * 1e-9
        out[f"{label}_bytes_per_min"] = len(buf.getvalue()) * 60.0 / seconds
        out[f"{label}_records_per_loop"] = health.records_written / loops
        out[f"{label}_writer_us_per_loop"] = elapsed_s * 1e6 / loops
    return out


def run(quick: bool) -> dict[str, Any]:
    """All figures; ``quick`` (under 5 s) uses fewer calls and 2 s of log instead of 60 s."""
    calls = 1_000 if quick else 20_000
    return {
        "quick": quick,
        "cpu_count": os.cpu_count(),
        "can": _can(calls),
        "can_bus_load_worst_case": {
            f"{rate}hz_{wheels}wheels_{bitrate // 1000}kbps": round(
                bus_load(rate, wheels, bitrate), 3)
            for rate in (500, 1000) for wheels in (2, 4) for bitrate in (500_000, 1_000_000)},
        "mavlink": _mavlink(calls),
        "loop_record": _loop_record(calls),
        "log_500hz_2wheels_zstd": _log_volume(2.0 if quick else 60.0),
    }
