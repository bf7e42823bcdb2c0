"""The inputs the receive threads hand to the control loop, and the MAVLink side that fills them.

Each sample is an immutable ``Stamped`` that its one writer thread replaces whole (atomic under
the GIL), so the control loop, reading each attribute once, always sees a consistent (value,
receive time) pair and never waits for a receive thread. The EMA statuses are written by the
CAN side (``service.daemon.ema_bus``); everything else comes over MAVLink (``MavlinkInputs``).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from service.core.brake_modes import MAX_MODE, BrakeMode
from service.core.clock_sync import ClockEstimate

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Stamped(Generic[T]):
    value: T
    rx_s: float
    """Local monotonic receive time [s]."""
    seq: int
    """Unique per sample, so the control loop can tell a new one."""
    measured_s: float = math.nan
    """Local monotonic time of the measurement [s]: the sender's stamp placed on our clock by
    TIMESYNC (``Inputs.clock``); NaN without a stamp or before the first answer."""


def age_s(sample: Stamped[Any] | None, now_s: float) -> float:
    """Time since ``sample`` was received [s]; inf for none."""
    return now_s - sample.rx_s if sample is not None else math.inf


def measured_age_s(sample: Stamped[Any] | None, now_s: float) -> float:
    """Time since ``sample`` was measured [s]; NaN for none or one not placed on our clock."""
    return now_s - sample.measured_s if sample is not None else math.nan


def age_in_use(measured_s: float, stamp_delay_s: float, unsynced_age_s: float) -> float:
    """The age a loop takes of a received sample [s]: its measured age (``measured_age_s``)
    plus ``[timesync] stamp_delay_s`` where TIMESYNC placed it, ``unsynced_age_s`` where it
    could not."""
    return measured_s + stamp_delay_s if math.isfinite(measured_s) else unsynced_age_s


class Inputs:
    """Latest inputs. Each attribute is replaced whole by one writer thread; readers take it
    once per loop, so they always see a consistent (value, time) pair."""

    def __init__(self, n_wheels: int) -> None:
        self.wheel_speed: Stamped[tuple[float, ...]] | None = None
        """value: wheel speed per braked wheel [rad/s]."""
        self.ground_speed: Stamped[tuple[float, float | None]] | None = None
        """value: (speed [m/s], sender time of measurement [s], None if the message has none)."""
        self.accel: Stamped[float] | None = None
        """value: forward acceleration [m/s^2]."""
        self.landed: Stamped[bool] | None = None
        """value: True on ground."""
        self.brake: Stamped[tuple[float, bool]] | None = None
        """value: (demand 0..1 [-], armed)."""
        self.brake_mode: BrakeMode = MAX_MODE
        """The brake mode of the last valid BRAKE_COMMAND (``max`` before any)."""
        self.position: tuple[int, float, float] | None = None
        """The last GNSS position, (the ``ground_speed`` sample's ``seq`` it came with,
        latitude [deg], longitude [deg]): the two are one GLOBAL_POSITION_INT."""
        self.ema: list[Stamped[cc.EmaStatus] | None] = [None] * n_wheels
        """value: the wheel's EMA status."""
        self.sender_clock: tuple[float, float] | None = None
        """(sender time, local receive time) [s] of the latest wheel-distance message (or, with
        none, acceleration message): the high-rate stream that ties the autopilot's clock to
        ours. A ground-speed sample measured
        at sender time t was measured at local ``rx - (sender - t)``: only the clocks' rates
        must agree over the sample's latency, never their offset."""
        self.wheel_distance_rx_s: deque[float] = deque()
        """Receive times [s] of the recent WHEEL_DISTANCE messages (the receive thread appends,
        the control loop trims): the MAVLink wheel speed's rate."""
        self.clock: ClockEstimate | None = None
        """The autopilot's clock against ours (``service.daemon.timesync``: the control thread
        replaces it whole, the receive threads read it once per message); None before the
        first TIMESYNC answer."""
        self.clock_silent = False
        """Written by the control thread (``TimeSyncClient``): True while the autopilot has not
        answered TIMESYNC for ``[timesync] answer_timeout_s``."""
        self.arm_refused = False
        """Written by the control thread (``SigningMismatchReporter``): True while the
        autopilot link's signing mismatch holds; no wheel arms and every one is in STANDBY."""
        self._seq = itertools.count(1)

    def stamp(self, value: T, rx_s: float, sender_s: float | None = None) -> Stamped[T]:
        """``value`` received at ``rx_s`` [s], with a new sequence number (``next`` on a count
        is atomic, so two writer threads never share one); ``sender_s``: the sender's stamp of
        its measurement [s, its clock], placed on ours when the clock is known."""
        clock = self.clock
        measured = clock.to_local(sender_s, rx_s) if clock is not None and \
            sender_s is not None else math.nan
        return Stamped(value, rx_s, next(self._seq), measured)


class MavlinkInputs:
    """The receive side of MAVLink: each sensor or brake message the codec parses replaces its
    sample in ``Inputs``. Wheel speeds are the mean over two WHEEL_DISTANCE messages."""

    def __init__(self, inputs: Inputs, n_wheels: int, wheel_radius_m: float, system_id: int,
                 component_id: int) -> None:
        self.inputs = inputs
        self.n_wheels = n_wheels
        self.wheel_radius_m = wheel_radius_m
        """[m]"""
        self.system_id = system_id
        self.component_id = component_id
        self._last_wheel_distance: mc.WheelDistance | None = None

    def take(self, msg: Any, now_s: float) -> None:
        """One message received at ``now_s`` [s]. ProtocolError if it is implausible."""
        parsed = mc.parse_message(msg)
        inp = self.inputs
        if isinstance(parsed, mc.WheelDistance):
            inp.sender_clock = (parsed.time_usec * 1e-6, now_s)
            inp.wheel_distance_rx_s.append(now_s)
            prev, self._last_wheel_distance = self._last_wheel_distance, parsed
            if prev is not None and len(parsed.distances_m) >= self.n_wheels:
                speeds = mc.wheel_speeds_mps(prev, parsed)
                r = self.wheel_radius_m
                # The mean speed between the two stands for the instant midway between them.
                inp.wheel_speed = inp.stamp(tuple(v / r for v in speeds[:self.n_wheels]), now_s,
                                            (prev.time_usec + parsed.time_usec) * 0.5e-6)
        elif isinstance(parsed, mc.GroundSpeed):
            measured_s = (parsed.time_boot_ms * 1e-3 if parsed.time_boot_ms is not None
                          else None)
            inp.ground_speed = inp.stamp((parsed.speed_mps, measured_s), now_s, measured_s)
            if parsed.lat_deg is not None and parsed.lon_deg is not None:
                inp.position = (inp.ground_speed.seq, parsed.lat_deg, parsed.lon_deg)
        elif isinstance(parsed, mc.BodyAccel):
            if self._last_wheel_distance is None:
                # No WHEEL_DISTANCE (wheel speed from CAN): the IMU's stream ties the clocks.
                inp.sender_clock = (parsed.time_usec * 1e-6, now_s)
            inp.accel = inp.stamp(parsed.accel_x_mps2, now_s, parsed.time_usec * 1e-6)
        elif isinstance(parsed, mc.LandedStateReport):
            inp.landed = inp.stamp(parsed.on_ground, now_s)
        elif isinstance(parsed, mc.BrakeCommand) and parsed.is_for(self.system_id,
                                                                    self.component_id):
            inp.brake_mode = BrakeMode.from_command(parsed)
            # In RTO the throttle-idle flag is a reject: demand 1.
            demand = inp.brake_mode.value if parsed.brake_mode == mc.BrakeModeId.RTO \
                else parsed.demand
            inp.brake = inp.stamp((demand, parsed.armed), now_s)
