"""When an input is too old to use, and which wheel-speed source a loop takes: the one
definition that the daemon (``service/daemon/validation.py``) and the lockstep simulator
(``plant_emulator/sim.py``) both apply, so that a 25 Hz stream is not stale to one and fresh
to the other. Pure: ages and limits in, decisions out.

A stream's staleness bound follows its configured rate: the configured age limit, or
``STALE_PERIODS`` of the stream's period if that is longer. The arming floor
(``min_wheel_speed_rate_hz``) is derived in docs/integration.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

STALE_PERIODS = 2.5
"""A stream is stale once its last sample is this many of its periods old: one lost message
(2 periods) and half a period of arrival jitter [-]."""
WHEEL_SPEED_SOURCES = ("can", "mavlink")
"""The wheel-speed sources: ``can`` (EMA_STATUS_WHEEL) and ``mavlink`` (WHEEL_DISTANCE)."""
RATE_TOLERANCE = 0.01
"""A stream at the arming floor's rate is measured up to this share below it [-]: over the
0.5 s window, 2 ms of arrival jitter at each end is 0.8 %; without the margin a 100 Hz stream
measured at 99.9 Hz was refused at the 100 Hz floor."""
MAX_WHEEL_SPEED_RADPS = 150.0 / 0.3
"""Faster than a 150 m/s roll is implausible for these wheels [rad/s] (checked with R)."""


def stale_after_s(max_age_s: float, rate_hz: float | None) -> float:
    """The age [s] beyond which a stream configured at ``rate_hz`` [Hz] (None or 0: no rate
    configured) is stale: ``max_age_s``, or ``STALE_PERIODS`` periods if longer."""
    if rate_hz is None or rate_hz <= 0.0:
        return max_age_s
    return max(max_age_s, STALE_PERIODS / rate_hz)


@dataclass(frozen=True, slots=True)
class StalenessLimits:
    """The age limits of one service configuration [s] (``service.config.staleness_limits``
    builds them from ``[mavlink]``, ``[can]`` and ``[sensors]``)."""

    wheel_speed_s: float
    """MAVLink wheel speed (WHEEL_DISTANCE), since its receipt."""
    ema_status_s: float
    """EMA status, and the CAN wheel speed in it, since its receipt."""
    ground_speed_s: float
    """Ground speed, since its measurement: older samples are not used."""
    ground_speed_coast_s: float
    """No usable ground speed this long: every wheel is released."""
    accel_s: float
    """Acceleration, since its receipt: older is taken as 0."""
    wheel_speed_sources: tuple[str, ...]
    """The wheel-speed sources, in order of preference (``WHEEL_SPEED_SOURCES``)."""
    min_wheel_speed_rate_hz: float
    """A MAVLink wheel speed slower than this [Hz] is not safe to brake on: arming is
    refused (0: no floor)."""
    max_wheel_speed_arrival_age_s: float = 0.0
    """Nor is one older than this on arrival [s], since the instant it stands for (midway
    between its two WHEEL_DISTANCE, placed by TIMESYNC) (0: no bound)."""


def fresh(age_s: float, limit_s: float) -> bool:
    """Whether an input ``age_s`` old [s] is within ``limit_s`` (a NaN age is not)."""
    return age_s <= limit_s


def accel_or_zero(accel_mps2: float, age_s: float, limits: StalenessLimits) -> float:
    """The acceleration to integrate [m/s^2]: 0 once it is stale."""
    return accel_mps2 if fresh(age_s, limits.accel_s) else 0.0


def plausible_wheel_speed(omega_radps: float) -> bool:
    """A finite wheel speed in 0..``MAX_WHEEL_SPEED_RADPS``."""
    return math.isfinite(omega_radps) and 0.0 <= omega_radps <= MAX_WHEEL_SPEED_RADPS


@dataclass(init=False, unsafe_hash=True, slots=True)
class WheelSpeedChoice:
    """One wheel's wheel speed for a loop."""

    source: Final[str | None]
    """The source taken (``can`` or ``mavlink``), None: no configured source is fresh and
    valid (the wheel is then faulted, as before there were two)."""
    speed_radps: Final[float]
    """[rad/s]; NaN without a source."""
    age_s: Final[float]
    """Its age since receipt [s]; inf without a source."""
    fresh: Final[bool]
    """Some configured source is fresh (if ``source`` is None, its value was implausible:
    ``speed_radps`` and ``age_s`` are then that source's)."""

    # Final fields and an explicit __init__, not frozen=True: mypyc compiles this __init__
    # (built per wheel and loop), as pipeline.WheelSensors.
    def __init__(self, source: str | None, speed_radps: float, age_s: float,
                 fresh: bool) -> None:
        self.source = source
        self.speed_radps = speed_radps
        self.age_s = age_s
        self.fresh = fresh


def choose_wheel_speed(limits: StalenessLimits, can_radps: float, can_age_s: float,
                       mavlink_radps: float, mavlink_age_s: float) -> WheelSpeedChoice:
    """The first source of ``limits.wheel_speed_sources`` that is fresh and plausible. With
    none, ``source`` is None and the value reported (so the log still shows what the sensor
    said) is the first fresh source's, else the most recent one's."""
    fallback = WheelSpeedChoice(None, math.nan, math.inf, False)
    for source in limits.wheel_speed_sources:
        if source == "can":
            value, age, limit = can_radps, can_age_s, limits.ema_status_s
        else:
            value, age, limit = mavlink_radps, mavlink_age_s, limits.wheel_speed_s
        is_fresh = fresh(age, limit)
        if is_fresh and plausible_wheel_speed(value):
            return WheelSpeedChoice(source, value, age, True)
        if (is_fresh and not fallback.fresh) or (not fallback.fresh and age < fallback.age_s):
            fallback = WheelSpeedChoice(None, value, age, is_fresh)
    return fallback


def arming_refused_for_age(choices: Sequence[WheelSpeedChoice], arrival_age_s: float,
                           limits: StalenessLimits) -> bool:
    """Whether a loop whose wheels take ``choices`` must refuse to arm: some wheel brakes on
    the MAVLink wheel speed and its samples arrive older than
    ``max_wheel_speed_arrival_age_s`` (a NaN age, not yet measured, is not)."""
    return limits.max_wheel_speed_arrival_age_s > 0.0 and \
        arrival_age_s > limits.max_wheel_speed_arrival_age_s and \
        any(c.source == "mavlink" for c in choices)


def arming_refused_for_rate(choices: Sequence[WheelSpeedChoice], mavlink_rate_hz: float,
                            limits: StalenessLimits) -> bool:
    """Whether a loop whose wheels take ``choices`` must refuse to arm: some wheel brakes on
    the MAVLink wheel speed and that stream runs below ``min_wheel_speed_rate_hz``, by more
    than ``RATE_TOLERANCE`` (a NaN rate, not yet measured, is not below it)."""
    return limits.min_wheel_speed_rate_hz > 0.0 and \
        mavlink_rate_hz < limits.min_wheel_speed_rate_hz * (1.0 - RATE_TOLERANCE) and \
        any(c.source == "mavlink" for c in choices)
