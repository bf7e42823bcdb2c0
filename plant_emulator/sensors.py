"""Sensor models: what the controller would see on the aircraft, sampled from the plant.

Noise comes from one ``random.Random(seed)`` per run, so a run is reproducible.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from typing import Final

from plant_emulator.params import SensorParams
from plant_emulator.plant import Plant

_TWO_PI = math.tau
"""``random.TWOPI``."""


@dataclass(init=False, unsafe_hash=True, slots=True)
class GroundSpeedSample:
    speed_mps: Final[float]
    """Measured ground speed [m/s]."""
    measured_at_s: Final[float]
    """Plant time at which it was measured [s]; it arrives ``latency`` later."""

    # Final fields and an explicit __init__, not frozen=True: mypyc compiles this __init__
    # (a frozen dataclass's is generated at run time, 0.4-1.1 us a call); compiled, the
    # fields are read-only at run time too, and mypy holds them read-only everywhere.
    def __init__(self, speed_mps: float, measured_at_s: float) -> None:
        self.speed_mps = speed_mps
        self.measured_at_s = measured_at_s


@dataclass(init=False, unsafe_hash=True, slots=True)
class SensorFrame:
    """One controller tick's worth of measurements."""

    t_s: Final[float]
    wheel_speed_radps: Final[tuple[float, ...]]
    motor_current_a: Final[tuple[float, ...]]
    clamp_force_n: Final[tuple[float, ...]]
    motor_speed_radps: Final[tuple[float, ...]]
    accel_mps2: Final[float]
    ground_speed: Final[GroundSpeedSample | None]
    """A ground-speed sample that arrived since the last tick, or None."""

    # Final fields and a compiled __init__, as GroundSpeedSample.
    def __init__(self, t_s: float, wheel_speed_radps: tuple[float, ...],
                 motor_current_a: tuple[float, ...], clamp_force_n: tuple[float, ...],
                 motor_speed_radps: tuple[float, ...], accel_mps2: float,
                 ground_speed: GroundSpeedSample | None) -> None:
        self.t_s = t_s
        self.wheel_speed_radps = wheel_speed_radps
        self.motor_current_a = motor_current_a
        self.clamp_force_n = clamp_force_n
        self.motor_speed_radps = motor_speed_radps
        self.accel_mps2 = accel_mps2
        self.ground_speed = ground_speed


class Sensors:
    def __init__(self, params: SensorParams, plant: Plant, seed: int) -> None:
        self.params = params
        self.rng = random.Random(seed)
        self._random = self.rng.random
        self._gauss_next: float | None = None
        # The noise levels as plain attributes: SensorParams is not compiled (plant.py says why).
        self._ground_speed_noise_mps = params.ground_speed_noise_mps
        self._ground_speed_latency_s = params.ground_speed_latency_s
        self._current_noise_a = params.current_noise_a
        self._clamp_force_noise_n = params.clamp_force_noise_n
        self._motor_speed_noise_radps = params.motor_speed_noise_radps
        self._accel_noise_mps2 = params.accel_noise_mps2
        self._counts_per_rad = params.encoder_counts_per_rev / (2.0 * math.pi)
        self._last_counts = [self._counts(a) for a in plant.wheel_angle_rad]
        self._last_t_s = plant.t_s
        self._gs_period_s = 1.0 / params.ground_speed_rate_hz
        # The aircraft had ground speed in the air: the first sample, measured one latency
        # before touchdown, arrives at touchdown.
        self._next_gs_s = plant.t_s - params.ground_speed_latency_s
        self._in_flight: deque[GroundSpeedSample] = deque()

    def _gauss(self, mu: float, sigma: float) -> float:
        """``self.rng.gauss(mu, sigma)``: CPython 3.11's ``random.Random.gauss``, the same draws
        of ``random()`` and the same float operations, so a seed gives the same noise to the
        last bit (``tests/plant/test_sensors_noise.py``); compiled here, where the standard
        library's is Python code (a tenth of a compiled lockstep landing, docs/profile.md)."""
        z = self._gauss_next
        self._gauss_next = None
        if z is None:
            x2pi = self._random() * _TWO_PI
            g2rad = math.sqrt(-2.0 * math.log(1.0 - self._random()))
            z = math.cos(x2pi) * g2rad
            self._gauss_next = math.sin(x2pi) * g2rad
        return mu + z * sigma

    def _counts(self, angle_rad: float) -> int:
        return math.floor(angle_rad * self._counts_per_rad)

    def sample(self, plant: Plant) -> SensorFrame:
        """Measure the plant now. Call once per controller tick, after the plant steps."""
        dt = plant.t_s - self._last_t_s
        counts = [self._counts(a) for a in plant.wheel_angle_rad]
        if dt > 0.0:
            wheel = tuple((c - c0) / self._counts_per_rad / dt
                          for c, c0 in zip(counts, self._last_counts, strict=True))
        else:
            wheel = tuple(plant.wheel_speed_radps)
        self._last_counts, self._last_t_s = counts, plant.t_s
        # Ground speed is measured on its own schedule and delivered after the latency.
        while self._next_gs_s <= plant.t_s + 1e-12:
            self._in_flight.append(GroundSpeedSample(
                max(plant.speed_mps + self._gauss(0.0, self._ground_speed_noise_mps), 0.0),
                self._next_gs_s))
            self._next_gs_s += self._gs_period_s
        arrived = None
        while self._in_flight and (self._in_flight[0].measured_at_s
                                   + self._ground_speed_latency_s <= plant.t_s + 1e-12):
            arrived = self._in_flight.popleft()
        return SensorFrame(
            t_s=plant.t_s,
            wheel_speed_radps=wheel,
            motor_current_a=tuple(i + self._gauss(0.0, self._current_noise_a)
                                  for i in plant.motor_current_a),
            clamp_force_n=tuple(f + self._gauss(0.0, self._clamp_force_noise_n)
                                for f in plant.clamp_force_n),
            motor_speed_radps=tuple(w + self._gauss(0.0, self._motor_speed_noise_radps)
                                    for w in plant.motor_speed_radps),
            accel_mps2=plant.accel_mps2 + self._gauss(0.0, self._accel_noise_mps2),
            ground_speed=arrived,
        )
