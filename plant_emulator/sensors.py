"""Sensor models: what the controller would see on the aircraft, sampled from the plant.

Each stream (wheel speed, ground speed, acceleration, EMA status) is measured on its own
schedule (its rate, or every control tick) and delivered after its latency plus a jitter,
uniform in [0, jitter] and in order (a serial link does not reorder); the scenario's
``[sensors]`` table sets them (``SensorParams``; docs/simulator.md "Sensor paths"). The
lockstep simulator reads the frame as the service would have it; the emulator sends what
arrived.

Noise comes from one ``random.Random(seed)`` per run, so a run is reproducible; the jitter
has a generator of its own, so a stream without jitter draws exactly the noise it drew before
jitter existed.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from typing import Final, cast

from plant_emulator.params import SensorParams
from plant_emulator.plant import Plant

_TWO_PI = math.tau
"""``random.TWOPI``."""
DUE_TOLERANCE_S = 1e-9
"""A measurement due within this of a tick is taken at that tick [s] (rounding of the two
clocks, far below a tick)."""
STREAMS = ("wheel_speed", "ground_speed", "accel", "ema_status")
"""The streams, by the name their ``[sensors]`` keys start with."""


@dataclass(init=False, unsafe_hash=True, slots=True)
class GroundSpeedSample:
    speed_mps: Final[float]
    """Measured ground speed [m/s]."""
    measured_at_s: Final[float]
    """Plant time at which it was measured [s]; it arrives ``latency`` later."""
    position_m: Final[float]
    """The GNSS position of the same fix [m past the runway threshold]."""

    # Final fields and an explicit __init__, not frozen=True: mypyc compiles this __init__
    # (a frozen dataclass's is generated at run time, 0.4-1.1 us a call); compiled, the
    # fields are read-only at run time too, and mypy holds them read-only everywhere.
    def __init__(self, speed_mps: float, measured_at_s: float,
                 position_m: float = math.nan) -> None:
        self.speed_mps = speed_mps
        self.measured_at_s = measured_at_s
        self.position_m = position_m


@dataclass(init=False, unsafe_hash=True, slots=True)
class WheelSample:
    """One WHEEL_DISTANCE measurement: the encoder counts of every braked wheel."""

    measured_at_s: Final[float]
    """Sampling-clock time of the measurement [s]."""
    counts: Final[tuple[int, ...]]
    """Encoder counts per wheel (``SensorParams.encoder_counts_per_rev`` a turn)."""

    def __init__(self, measured_at_s: float, counts: tuple[int, ...]) -> None:
        self.measured_at_s = measured_at_s
        self.counts = counts


@dataclass(init=False, unsafe_hash=True, slots=True)
class SensorFrame:
    """One controller tick's worth of measurements, as they have arrived by ``t_s``."""

    t_s: Final[float]
    wheel_speed_radps: Final[tuple[float, ...]]
    """The wheel speed the service computes from the configured source [rad/s]: Delta counts
    over Delta t between the last two WHEEL_DISTANCE samples that arrived (``mavlink``), or
    the EMA board's over its last control period, in the last EMA status (``can``). NaN
    before any arrived."""
    motor_current_a: Final[tuple[float, ...]]
    clamp_force_n: Final[tuple[float, ...]]
    motor_speed_radps: Final[tuple[float, ...]]
    """The last EMA status that arrived (NaN before the first)."""
    accel_mps2: Final[float]
    """The last acceleration that arrived [m/s^2] (NaN before the first)."""
    ground_speed: Final[GroundSpeedSample | None]
    """A ground-speed sample that arrived since the last tick, or None."""
    wheel_speed_age_s: Final[float]
    """Time since the wheel speed's last sample arrived [s]; inf before the first."""
    accel_age_s: Final[float]
    """Time since the last acceleration arrived [s]; inf before the first."""
    ema_age_s: Final[float]
    """Time since the last EMA status arrived [s]; inf before the first."""
    wheel_samples: Final[tuple[WheelSample, ...]]
    """WHEEL_DISTANCE samples that arrived since the last tick (``mavlink`` source)."""
    accel_measured_at_s: Final[float | None]
    """Measurement time of an acceleration that arrived since the last tick, else None."""
    ema_new: Final[bool]
    """An EMA status arrived since the last tick."""
    ema_wheel_speed_radps: Final[tuple[float, ...] | None]
    """The wheel speed in the last EMA status (``can`` source; None otherwise) [rad/s]."""

    # Final fields and a compiled __init__, as GroundSpeedSample.
    def __init__(self, t_s: float, wheel_speed_radps: tuple[float, ...],
                 motor_current_a: tuple[float, ...], clamp_force_n: tuple[float, ...],
                 motor_speed_radps: tuple[float, ...], accel_mps2: float,
                 ground_speed: GroundSpeedSample | None, wheel_speed_age_s: float = 0.0,
                 accel_age_s: float = 0.0, ema_age_s: float = 0.0,
                 wheel_samples: tuple[WheelSample, ...] = (),
                 accel_measured_at_s: float | None = None, ema_new: bool = True,
                 ema_wheel_speed_radps: tuple[float, ...] | None = None) -> None:
        self.t_s = t_s
        self.wheel_speed_radps = wheel_speed_radps
        self.motor_current_a = motor_current_a
        self.clamp_force_n = clamp_force_n
        self.motor_speed_radps = motor_speed_radps
        self.accel_mps2 = accel_mps2
        self.ground_speed = ground_speed
        self.wheel_speed_age_s = wheel_speed_age_s
        self.accel_age_s = accel_age_s
        self.ema_age_s = ema_age_s
        self.wheel_samples = wheel_samples
        self.accel_measured_at_s = accel_measured_at_s
        self.ema_new = ema_new
        self.ema_wheel_speed_radps = ema_wheel_speed_radps


_EmaReading = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...],
                    tuple[float, ...] | None]
"""(motor current, clamp force, motor speed, the board's wheel speed or None), per wheel."""


class Stream:
    """One stream's schedule and delivery: a measurement every ``1 / rate_hz`` (None: every
    tick), each delivered ``latency_s`` plus a uniform 0..``jitter_s`` later, never before
    the one measured before it."""

    def __init__(self, rate_hz: float | None, latency_s: float, jitter_s: float,
                 rng: random.Random, start_s: float) -> None:
        self.rate_hz = rate_hz
        self.period_s = 0.0 if rate_hz is None else 1.0 / rate_hz
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.rng = rng
        self.next_s = start_s
        self.immediate = rate_hz is None and latency_s == 0.0 and jitter_s == 0.0
        """Every tick, on time: measured and delivered in the same tick (no queue)."""
        self._arrival_s: deque[float] = deque()
        self._measured_s: deque[float] = deque()
        self._values: deque[object] = deque()
        self._last_arrival_s = -math.inf
        self.arrived_at_s = -math.inf
        """When the last delivered measurement arrived [s]."""

    def set_rate(self, rate_hz: float | None) -> None:
        """A new rate [Hz] (None: every tick) from the next measurement on."""
        self.rate_hz = rate_hz
        self.period_s = 0.0 if rate_hz is None else 1.0 / rate_hz
        self.immediate = rate_hz is None and self.latency_s == 0.0 and self.jitter_s == 0.0

    def due(self, now_s: float) -> bool:
        """Whether a measurement is due at the tick ``now_s`` [s] (it then counts as taken)."""
        if self.period_s == 0.0:
            return True
        if self.next_s > now_s + DUE_TOLERANCE_S:
            return False
        self.next_s += self.period_s
        if self.next_s <= now_s + DUE_TOLERANCE_S:  # faster than the ticks: once a tick
            self.next_s = now_s + self.period_s
        return True

    def send(self, measured_s: float, value: object) -> None:
        """A measurement taken at ``measured_s`` [s], on its way."""
        arrival = measured_s + self.latency_s
        if self.jitter_s > 0.0:
            arrival += self.jitter_s * self.rng.random()
        arrival = max(arrival, self._last_arrival_s)
        self._last_arrival_s = arrival
        self._arrival_s.append(arrival)
        self._measured_s.append(measured_s)
        self._values.append(value)

    def receive(self, now_s: float) -> list[tuple[float, object]]:
        """(measurement time, value) of every measurement that has arrived by ``now_s``."""
        out: list[tuple[float, object]] = []
        while self._arrival_s and self._arrival_s[0] <= now_s + 1e-12:
            self.arrived_at_s = self._arrival_s.popleft()
            out.append((self._measured_s.popleft(), self._values.popleft()))
        return out


def effective_rate_hz(scenario_hz: float | None, requested_hz: float | None
                      ) -> float | None:
    """The rate a stream runs at [Hz]: the lower of what the autopilot can deliver (the
    scenario's; None: every tick) and what the service asked for (None: no request)."""
    if scenario_hz is None:
        return requested_hz
    if requested_hz is None:
        return scenario_hz
    return min(scenario_hz, requested_hz)


class Sensors:
    """The sensor models of one run. ``sample(plant)`` once per controller tick."""

    def __init__(self, params: SensorParams, plant: Plant, seed: int,
                 requested_hz: dict[str, float] | None = None,
                 tick_rate_hz: float | None = None, start_s: float | None = None) -> None:
        """``requested_hz``: the rates the service asks for, by stream (``STREAMS``; see
        ``set_requested_rate``); ``tick_rate_hz``: the control rate [Hz], at or above which a
        rate means every tick; ``start_s``: the sampling clock's time now (``sample``'s
        ``now_s``; default the plant's)."""
        self.params = params
        self.rng = random.Random(seed)
        self._random = self.rng.random
        self._gauss_next: float | None = None
        self.tick_rate_hz = tick_rate_hz
        self.jitter_rng = random.Random(f"uavbrake-sensor-jitter-{seed}")
        # The GNSS position's noise from a generator of its own: the other streams' draws, and
        # so every landing of a seed, are as they were before the position was modelled.
        self.position_rng = random.Random(f"uavbrake-sensor-position-{seed}")
        self._position_noise_m = params.position_noise_m
        self._touchdown_position_m = plant.params.initial.touchdown_position_m
        # The noise levels as plain attributes: SensorParams is not compiled (plant.py says why).
        self._ground_speed_noise_mps = params.ground_speed_noise_mps
        self._ground_speed_latency_s = params.ground_speed_latency_s
        self._ground_speed_jitter_s = params.ground_speed_jitter_s
        self._current_noise_a = params.current_noise_a
        self._clamp_force_noise_n = params.clamp_force_noise_n
        self._motor_speed_noise_radps = params.motor_speed_noise_radps
        self._accel_noise_mps2 = params.accel_noise_mps2
        self._counts_per_rad = params.encoder_counts_per_rev / (2.0 * math.pi)
        self.can_wheel_speed = params.wheel_speed_source == "can"
        start = plant.t_s if start_s is None else start_s
        counts = tuple(self._counts(a) for a in plant.wheel_angle_rad)
        self._initial_wheel_speed = tuple(plant.wheel_speed_radps)
        nw = len(counts)
        nan = (math.nan,) * nw
        self._nan = nan
        # The EMA board's encoder (CAN) differences its counts tick to tick.
        self._last_counts = counts
        self._last_t_s = start
        # The service's last two WHEEL_DISTANCE samples: it differences them (MAVLink).
        self._wheel_prev = WheelSample(start, counts)
        self._wheel_speed: tuple[float, ...] = nan
        self._ema: _EmaReading = (nan, nan, nan, None)
        self._accel = math.nan
        requested = requested_hz or {}
        self.scenario_rate_hz: dict[str, float | None] = {
            "wheel_speed": None if self.can_wheel_speed else params.wheel_speed_rate_hz,
            "ground_speed": params.ground_speed_rate_hz,
            "accel": params.accel_rate_hz,
            "ema_status": None,
        }
        """What the autopilot (or the bus) can deliver, by stream [Hz]; None: every tick."""
        self.wheel = Stream(None, params.wheel_speed_latency_s, params.wheel_speed_jitter_s,
                            self.jitter_rng, start)
        self.accel = Stream(None, params.accel_latency_s, params.accel_jitter_s,
                            self.jitter_rng, start)
        self.ema = Stream(None, params.ema_status_latency_s, params.ema_status_jitter_s,
                          self.jitter_rng, start)
        self._gs_period_s = 1.0 / params.ground_speed_rate_hz
        for name in ("wheel_speed", "accel", "ground_speed"):
            self.set_requested_rate(name, requested.get(name))
        # The aircraft had ground speed in the air: the first sample, measured one latency
        # before touchdown, arrives at touchdown.
        self._next_gs_s = plant.t_s - params.ground_speed_latency_s
        self._in_flight: deque[GroundSpeedSample] = deque()
        self._gs_arrival_s: deque[float] = deque()
        self._gs_last_arrival_s = -math.inf

    def rate_hz(self, stream: str) -> float | None:
        """The rate ``stream`` runs at now [Hz]; None: every tick."""
        if stream == "ground_speed":
            return 1.0 / self._gs_period_s
        return {"wheel_speed": self.wheel, "accel": self.accel,
                "ema_status": self.ema}[stream].rate_hz

    def set_requested_rate(self, stream: str, requested_hz: float | None) -> float | None:
        """The service asked for ``requested_hz`` on ``stream`` (None: withdrawn): it runs at
        the lower of that and the scenario's rate from now on, and every tick once that
        reaches the tick rate. Returns the rate granted [Hz] (None: every tick)."""
        if stream not in self.scenario_rate_hz or stream == "ema_status":
            raise ValueError(f"no stream {stream!r} with a rate; known: wheel_speed, "
                             f"ground_speed, accel")
        rate = effective_rate_hz(self.scenario_rate_hz[stream], requested_hz)
        if rate is not None and self.tick_rate_hz is not None and rate >= self.tick_rate_hz:
            rate = None
        if stream == "ground_speed":
            assert rate is not None  # the scenario's ground-speed rate is never None
            self._gs_period_s = 1.0 / rate
        elif stream == "wheel_speed":
            if not self.can_wheel_speed:
                self.wheel.set_rate(rate)
        else:
            self.accel.set_rate(rate)
        return rate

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

    def _speed(self, c0: tuple[int, ...], t0: float, c1: tuple[int, ...], t1: float
               ) -> tuple[float, ...]:
        """Delta counts over Delta t [rad/s]; the wheel's speed at the start when no time has
        passed (the first tick)."""
        dt = t1 - t0
        if dt > 0.0:
            return tuple((c - c_prev) / self._counts_per_rad / dt
                         for c, c_prev in zip(c1, c0, strict=True))
        return self._initial_wheel_speed

    def sample(self, plant: Plant, now_s: float | None = None) -> SensorFrame:
        """Measure the plant now. Call once per controller tick, after the plant steps.
        ``now_s``: the sampling clock of the streams but ground speed [s], by default the
        plant's time (the emulator passes a clock that runs on in the air, where its plant
        stands still)."""
        now = plant.t_s if now_s is None else now_s
        counts = tuple(self._counts(a) for a in plant.wheel_angle_rad)
        # The EMA board's wheel speed (CAN): its own counts, tick to tick.
        board_speed = self._speed(self._last_counts, self._last_t_s, counts, now) \
            if self.can_wheel_speed else None
        self._last_counts, self._last_t_s = counts, now
        # Ground speed is measured on its own schedule and delivered after the latency, on the
        # plant's time: the GNSS of an aircraft in the air (the emulator's pre-roll, when its
        # plant stands still) is the emulator's to send.
        gs_now = plant.t_s
        while self._next_gs_s <= gs_now + 1e-12:
            self._in_flight.append(GroundSpeedSample(
                max(plant.speed_mps + self._gauss(0.0, self._ground_speed_noise_mps), 0.0),
                self._next_gs_s, self._touchdown_position_m + plant.position_m
                + self.position_rng.gauss(0.0, self._position_noise_m)))
            arrival = self._next_gs_s + self._ground_speed_latency_s
            if self._ground_speed_jitter_s > 0.0:
                arrival += self._ground_speed_jitter_s * self.jitter_rng.random()
            arrival = max(arrival, self._gs_last_arrival_s)
            self._gs_last_arrival_s = arrival
            self._gs_arrival_s.append(arrival)
            self._next_gs_s += self._gs_period_s
        arrived = None
        while self._in_flight and self._gs_arrival_s[0] <= gs_now + 1e-12:
            arrived = self._in_flight.popleft()
            self._gs_arrival_s.popleft()
        # WHEEL_DISTANCE (MAVLink): counts on the stream's schedule, differenced on arrival.
        wheel_samples: tuple[WheelSample, ...] = ()
        if not self.can_wheel_speed:
            wheel = self.wheel
            if wheel.immediate:
                wheel_samples = (WheelSample(now, counts),)
                wheel.arrived_at_s = now
            else:
                if wheel.due(now):
                    wheel.send(now, WheelSample(now, counts))
                wheel_samples = tuple(v for _, v in wheel.receive(now)
                                      if isinstance(v, WheelSample))
            for s in wheel_samples:
                prev = self._wheel_prev
                self._wheel_speed = self._speed(prev.counts, prev.measured_at_s, s.counts,
                                                s.measured_at_s)
                self._wheel_prev = s
        # The EMA status: every tick, after its latency.
        ema = self.ema
        ema_new = False
        if ema.immediate or ema.due(now):
            reading = (tuple(i + self._gauss(0.0, self._current_noise_a)
                             for i in plant.motor_current_a),
                       tuple(f + self._gauss(0.0, self._clamp_force_noise_n)
                             for f in plant.clamp_force_n),
                       tuple(w + self._gauss(0.0, self._motor_speed_noise_radps)
                             for w in plant.motor_speed_radps),
                       board_speed)
            if ema.immediate:
                self._ema, ema_new = reading, True
                ema.arrived_at_s = now
            else:
                ema.send(now, reading)
        if not ema.immediate:
            for _, value in ema.receive(now):
                self._ema, ema_new = cast(_EmaReading, value), True
        # Acceleration: on its schedule, after its latency.
        accel = self.accel
        accel_measured: float | None = None
        if accel.immediate:
            self._accel = plant.accel_mps2 + self._gauss(0.0, self._accel_noise_mps2)
            accel.arrived_at_s = accel_measured = now
        else:
            if accel.due(now):
                accel.send(now, plant.accel_mps2 + self._gauss(0.0, self._accel_noise_mps2))
            for measured, value in accel.receive(now):
                self._accel, accel_measured = cast(float, value), measured
        current, force, motor, ema_wheel = self._ema
        if self.can_wheel_speed:
            self._wheel_speed = ema_wheel if ema_wheel is not None else self._nan
            wheel_age = now - ema.arrived_at_s
        else:
            wheel_age = now - self.wheel.arrived_at_s
        return SensorFrame(
            t_s=plant.t_s,
            wheel_speed_radps=self._wheel_speed,
            motor_current_a=current,
            clamp_force_n=force,
            motor_speed_radps=motor,
            accel_mps2=self._accel,
            ground_speed=arrived,
            wheel_speed_age_s=wheel_age,
            accel_age_s=now - accel.arrived_at_s,
            ema_age_s=now - ema.arrived_at_s,
            wheel_samples=wheel_samples,
            accel_measured_at_s=accel_measured,
            ema_new=ema_new,
            ema_wheel_speed_radps=ema_wheel,
        )
