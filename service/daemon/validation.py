"""The checks between the inputs and the pipeline: which wheels are usable this loop, and which
fault bits are up. Each wheel takes its wheel speed from the first source of ``[sensors]
wheel_speed_sources`` that is fresh and plausible (the EMA board's, in EMA_STATUS_WHEEL, or
WHEEL_DISTANCE); a wheel goes to FAULT (its brake released) when no source is, when its EMA
status is stale, NaN or implausible, or when its speed sensor reads as stuck; without ground
speed (or with a frozen one) the reference coasts on the accelerometer for
``ground_speed_coast_s``, then every wheel is unusable. Below ``min_wheel_speed_rate_hz`` of a
MAVLink wheel speed braked on, arming is refused. The age limits and the choice of source are
``service.core.freshness``'s, which the lockstep simulator applies too. Release never locks a
wheel.

Time comes in as arguments; the only state is what the stuck-wheel and frozen-ground-speed
checks remember between loops.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from service.config import ServiceConfig, staleness_limits
from service.core.brake_modes import MAX_MODE, BrakeMode, BrakeModeKind
from service.core.freshness import (
    MAX_WHEEL_SPEED_RADPS,
    WheelSpeedChoice,
    accel_or_zero,
    arming_refused_for_age,
    arming_refused_for_rate,
    choose_wheel_speed,
    fresh,
)
from service.core.modes import Mode
from service.core.pipeline import WheelOutput, WheelSensors
from service.daemon.inputs import Inputs, Stamped, age_in_use, age_s, measured_age_s

BRAKE_DEMAND_THRESHOLD = 0.05
"""A brake demand at or below this is no demand [-]."""
__all__ = ["MAX_WHEEL_SPEED_RADPS", "CheckedInputs", "InputAges", "InputCheck"]
WHEEL_RATE_WINDOW_S = 0.5
"""The MAVLink wheel speed's rate is measured over this last stretch of its arrivals [s]."""
MAX_CLAMP_FORCE_MARGIN = 1.2
"""A clamp force above 1.2 x the stall force is implausible [-]."""
STUCK_WHEEL_S = 0.5
"""A braking wheel that reads slip above its lock protection's threshold this long, although
locked-wheel protection has released it, has a stuck or lost speed sensor [s]: a released
wheel spins up again within 0.4 s even on ice (mu 0.05, 22 kN load)."""
FROZEN_GROUND_SPEED_SAMPLES = 5
"""This many identical ground-speed samples in a row above 1 m/s: the source is frozen (a live
GNSS velocity is noisy at the cm/s resolution of GLOBAL_POSITION_INT) [-]."""


# The fault bits as ints: an operation on the Flag costs about 1 us, and the checks run each
# loop.
_BRAKE_COMMAND_STALE = int(mc.BrakeFault.BRAKE_COMMAND_STALE)
_EMA_FAULT = int(mc.BrakeFault.EMA_FAULT)
_EMA_STATUS_STALE = int(mc.BrakeFault.EMA_STATUS_STALE)
_GROUND_SPEED_STALE = int(mc.BrakeFault.GROUND_SPEED_STALE)
_IMPLAUSIBLE_INPUT = int(mc.BrakeFault.IMPLAUSIBLE_INPUT)
_WHEEL_SPEED_STALE = int(mc.BrakeFault.WHEEL_SPEED_STALE)


@dataclass(frozen=True, slots=True)
class InputAges:
    """How long ago each input the loop read was received [s] (inf: never): for the log."""

    ground_speed_s: float
    accel_s: float
    wheel_speed_s: float
    """The MAVLink wheel speed (WHEEL_DISTANCE)."""
    ema_s: tuple[float, ...]
    """Per wheel."""
    wheel_speed_by_wheel_s: tuple[float, ...] = ()
    """Per wheel, the wheel speed taken (or reported: ``WheelSpeedChoice``)."""
    measured_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """Since their measurement, by the autopilot's stamp placed on our clock (TIMESYNC), the
    MAVLink wheel speed (midway between its two WHEEL_DISTANCE), the ground speed and the
    acceleration [s];
    NaN: none received, or none placed."""


@dataclass(frozen=True, slots=True)
class CheckedInputs:
    """One loop's inputs after the checks: what ``BrakePipeline.step`` takes, the fault bits,
    and what the log and the telemetry report of the samples read."""

    sensors: tuple[WheelSensors, ...]
    """Per wheel; a non-finite reading is replaced by 0 (the wheel is then unusable)."""
    usable: tuple[bool, ...]
    """Per wheel: False puts it in FAULT."""
    accel_mps2: float
    """Forward acceleration [m/s^2]; 0 when stale."""
    braking_allowed: bool
    """On the ground, an armed and fresh demand above the threshold, and a reference speed
    that has not coasted too long."""
    brake_mode: BrakeMode
    """The last valid BRAKE_COMMAND's brake mode (``max`` before any)."""
    on_ground: bool
    """The autopilot's landed state says ON_GROUND (fresh or not)."""
    position_fix: tuple[float, float] | None
    """With this loop's ground-speed sample, its GNSS position: (metres past the runway
    threshold along the runway, its age [s]); None without one, or without a runway."""
    mode_refused: bool
    """The last BRAKE_COMMAND asked for ``stop-at`` with no runway threshold configured: the
    brake stays in the mode it was in (``brake_mode``)."""
    ground_speed_mps: float | None
    """A new ground-speed sample for the reference [m/s], None if there is none this loop."""
    ground_speed_age_s: float
    """How long before now that sample was measured [s] (0 without one)."""
    faults: int
    """``mc.BrakeFault`` bits of the inputs."""
    ema: tuple[cc.EmaStatus | None, ...]
    """Per wheel: the EMA status read (None before the first)."""
    ages: InputAges
    wheel_speed_sources: tuple[str | None, ...] = ()
    """Per wheel: the wheel-speed source taken (None: none fresh and plausible)."""
    mavlink_wheel_rate_hz: float = math.nan
    """The MAVLink wheel speed's measured rate [Hz] (NaN before two arrivals in its window)."""
    rate_refused: bool = False
    """Arming refused: a wheel would brake on a MAVLink wheel speed slower than
    ``min_wheel_speed_rate_hz``."""
    mavlink_wheel_arrival_age_s: float = math.nan
    """The MAVLink wheel speed's median age on arrival over the last 0.5 s [s] (NaN: none
    measured)."""
    age_refused: bool = False
    """Arming refused: ... or older on arrival than ``max_wheel_speed_arrival_age_s``."""


@dataclass(frozen=True, slots=True)
class _GroundSpeed:
    sample_mps: float | None
    """A new, fresh and not frozen sample [m/s], or None."""
    sample_age_s: float
    """Its age at measurement [s], >= 0 (0 without one)."""
    age_s: float
    """Age of the reference's ground truth [s]: since the last sample's measurement, or
    since the source froze; inf before the first."""
    frozen: bool


class InputCheck:
    """Checks each loop's inputs (``check``) and remembers what the stuck-wheel
    (``track_stuck_wheels``) and frozen-ground-speed checks need from the loops before."""

    def __init__(self, cfg: ServiceConfig, period_s: float) -> None:
        self.max_ema_age_s = cfg.can.max_status_age_loops * period_s
        """[s]"""
        self.limits = dataclasses.replace(staleness_limits(cfg),
                                          ema_status_s=self.max_ema_age_s)
        """The age limits [s] (``service.core.freshness``)."""
        self.max_brake_command_age_s = cfg.mavlink.max_brake_command_age_s
        """[s]"""
        self.period_s = period_s
        """The loop period [s]."""
        self.n_wheels = cfg.model.braked_wheels
        self.max_clamp_force_n = cfg.model.stall_clamp_force_n * MAX_CLAMP_FORCE_MARGIN
        """[N]"""
        self.lock_protection_slip = cfg.pipeline.lock_protection_slip
        """[-]"""
        self.cutoff_speed_mps = cfg.pipeline.cutoff_speed_mps
        """[m/s]"""
        self._high_slip_loops = [0] * self.n_wheels
        self._ground_seq_used = -1
        self.modes = cfg.modes
        self._mode_in_force = MAX_MODE
        self._gs_repeats = (math.nan, 0)
        """(last ground speed [m/s], how many samples in a row repeated it)."""
        self._gs_frozen_since_s = 0.0
        self._arrival_ages: deque[tuple[float, float]] = deque()
        """(receipt [s], age on arrival [s]) of the recent MAVLink wheel-speed samples ..."""
        self._arrival_sorted: list[float] = []
        """... and their ages, in order (the median without a sort each loop)."""
        self._arrival_seq = -1
        self._wheel_seq = [-1] * self.n_wheels
        """Per wheel, the sequence number of the wheel-speed sample the last loop took."""
        self.unsynced_age_s = cfg.timesync.unsynced_age_s
        """[s]"""
        self.stamp_delay_s = cfg.timesync.stamp_delay_s
        """[s]"""

    def check(self, inputs: Inputs, now_s: float) -> CheckedInputs:
        """This loop's checked inputs at ``now_s`` [s]. Reads each input of ``inputs`` once."""
        limits = self.limits
        faults = 0
        ws = inputs.wheel_speed
        emas = tuple(inputs.ema)
        choices = self._wheel_speeds(ws, emas, now_s)
        if not all(c.fresh for c in choices):
            faults |= _WHEEL_SPEED_STALE
        sensors, usable, wheel_faults = self._wheels(choices, emas, ws, now_s)
        faults |= wheel_faults
        landed = inputs.landed
        on_ground = landed is not None and bool(landed.value)
        acc = inputs.accel
        accel = accel_or_zero(acc.value, age_s(acc, now_s), limits) if acc is not None else 0.0
        ground = inputs.ground_speed
        gs = self._ground_speed(ground, inputs.sender_clock, on_ground, now_s)
        if gs.frozen:
            faults |= _IMPLAUSIBLE_INPUT
        if not fresh(gs.age_s, limits.ground_speed_s):
            faults |= _GROUND_SPEED_STALE
        coasting_too_long = not fresh(gs.age_s, limits.ground_speed_coast_s)
        br = inputs.brake
        demand_ok = br is not None and now_s - br.rx_s <= self.max_brake_command_age_s
        if br is not None and not demand_ok:
            faults |= _BRAKE_COMMAND_STALE
        allowed = bool(on_ground and demand_ok and br is not None and br.value[1]
                       and br.value[0] > BRAKE_DEMAND_THRESHOLD and not coasting_too_long)
        if coasting_too_long and on_ground:
            usable = (False,) * self.n_wheels
        rate_hz = _rate_hz(inputs.wheel_distance_rx_s, now_s)
        rate_refused = arming_refused_for_rate(choices, rate_hz, limits)
        arrival_age_s = self._arrival_age(ws, inputs.clock_silent, now_s)
        age_refused = arming_refused_for_age(choices, arrival_age_s, limits)
        if rate_refused or age_refused:
            allowed = False  # STANDBY, released: the service says why (StreamMonitor)
        mode, refused = self._brake_mode(inputs.brake_mode)
        fix = None
        pos = inputs.position
        if gs.sample_mps is not None and pos is not None and self.modes.runway \
                and ground is not None and pos[0] == ground.seq:
            fix = (self.modes.along_runway_m(pos[1], pos[2]), gs.sample_age_s)
        if inputs.arm_refused:
            # The autopilot's key does not match: released, and STANDBY rather than a FAULT of
            # the inputs the key keeps out (the fault bits still say which are missing).
            allowed, usable = False, (True,) * self.n_wheels
        return CheckedInputs(
            sensors=sensors, usable=usable, accel_mps2=accel, braking_allowed=allowed,
            brake_mode=mode, on_ground=on_ground, position_fix=fix, mode_refused=refused,
            ground_speed_mps=gs.sample_mps, ground_speed_age_s=gs.sample_age_s,
            faults=faults, ema=tuple(e.value if e is not None else None for e in emas),
            ages=InputAges(age_s(ground, now_s), age_s(acc, now_s),
                           age_s(ws, now_s), tuple(age_s(e, now_s) for e in emas),
                           tuple(c.age_s for c in choices),
                           (measured_age_s(ws, now_s), measured_age_s(ground, now_s),
                            measured_age_s(acc, now_s))),
            wheel_speed_sources=tuple(c.source for c in choices),
            mavlink_wheel_rate_hz=rate_hz, rate_refused=rate_refused,
            mavlink_wheel_arrival_age_s=arrival_age_s, age_refused=age_refused)

    def _arrival_age(self, ws: Stamped[tuple[float, ...]] | None, clock_silent: bool,
                     now_s: float) -> float:
        """The MAVLink wheel speed's median age on arrival over the last ``WHEEL_RATE_WINDOW_S``
        [s] (a median: one late sample, a stall of this machine, does not refuse): each new
        sample's receipt minus the instant it stands for, plus ``stamp_delay_s``;
        ``unsynced_age_s`` for one TIMESYNC did not place once the autopilot is silent, none
        (NaN) while an answer may still come."""
        ages, ordered = self._arrival_ages, self._arrival_sorted
        if ws is not None and ws.seq != self._arrival_seq:
            self._arrival_seq = ws.seq
            age = ws.rx_s - ws.measured_s + self.stamp_delay_s
            if not math.isfinite(age) and clock_silent:
                age = self.unsynced_age_s
            if math.isfinite(age):
                ages.append((ws.rx_s, age))
                bisect.insort(ordered, age)
        while ages and ages[0][0] < now_s - WHEEL_RATE_WINDOW_S:
            del ordered[bisect.bisect_left(ordered, ages.popleft()[1])]
        return ordered[len(ordered) // 2] if ordered else math.nan

    def _wheel_speeds(self, ws: Stamped[tuple[float, ...]] | None,
                      emas: Sequence[Stamped[cc.EmaStatus] | None], now_s: float
                      ) -> list[WheelSpeedChoice]:
        """Per wheel, its wheel speed from the first configured source fresh and plausible."""
        mav_age = age_s(ws, now_s)
        out = []
        for w in range(self.n_wheels):
            ema = emas[w]
            can_radps = ema.value.wheel_speed_radps if ema is not None else None
            out.append(choose_wheel_speed(
                self.limits, math.nan if can_radps is None else can_radps,
                math.inf if can_radps is None else age_s(ema, now_s),
                ws.value[w] if ws is not None else math.nan, mav_age))
        return out

    def _sample_age(self, choice: WheelSpeedChoice, ema: Stamped[cc.EmaStatus] | None,
                     ws: Stamped[tuple[float, ...]] | None, w: int, now_s: float
                     ) -> tuple[float, bool]:
        """(age [s], new) of the wheel speed ``choice`` took, for the wheel-speed observer:
        since the instant it stands for, and whether it arrived since the last loop. The
        EMA board's is the mean over its last control period before the status; the MAVLink
        one is placed by TIMESYNC (``Stamped.measured_s``: midway between its two
        WHEEL_DISTANCE), or taken as ``[timesync] unsynced_age_s`` old before an answer."""
        if choice.source == "can" and ema is not None:
            new = ema.seq != self._wheel_seq[w]
            self._wheel_seq[w] = ema.seq
            return now_s - ema.rx_s + 0.5 * self.period_s, new
        if choice.source == "mavlink" and ws is not None:
            new = ws.seq != self._wheel_seq[w]
            self._wheel_seq[w] = ws.seq
            return age_in_use(now_s - ws.measured_s, self.stamp_delay_s,
                              self.unsynced_age_s), new
        return 0.0, False

    def _wheels(self, choices: Sequence[WheelSpeedChoice],
                emas: Sequence[Stamped[cc.EmaStatus] | None],
                ws: Stamped[tuple[float, ...]] | None, now_s: float
                ) -> tuple[tuple[WheelSensors, ...], tuple[bool, ...], int]:
        """Per wheel: the sensors, whether usable, and the fault bits of them all."""
        faults = 0
        sensors: list[WheelSensors] = []
        usable: list[bool] = []
        for w in range(self.n_wheels):
            ema = emas[w]
            ema_ok = ema is not None and now_s - ema.rx_s <= self.max_ema_age_s
            if not ema_ok:
                faults |= _EMA_STATUS_STALE
            choice = choices[w]
            wheel_speed_ok = choice.fresh
            omega = choice.speed_radps
            st = ema.value if ema is not None else None
            vals = (omega, st.motor_current_a if st else math.nan,
                    st.clamp_force_n if st else math.nan, st.motor_speed_radps if st else math.nan)
            plausible = all(math.isfinite(v) for v in vals) and \
                0.0 <= omega <= MAX_WHEEL_SPEED_RADPS and vals[2] <= self.max_clamp_force_n
            if ema_ok and wheel_speed_ok and not plausible:
                faults |= _IMPLAUSIBLE_INPUT
            ema_fault = st is not None and bool(st.faults)
            if ema_fault:
                faults |= _EMA_FAULT
            if self._high_slip_loops[w] * self.period_s > STUCK_WHEEL_S:
                faults |= _WHEEL_SPEED_STALE
                plausible = False
            sample_age_s, new = self._sample_age(choice, ema, ws, w, now_s)
            omega_f, current_f, force_f, motor_f = (v if math.isfinite(v) else 0.0
                                                    for v in vals)
            sensors.append(WheelSensors(omega_f, current_f, force_f, motor_f, sample_age_s,
                                        new))
            usable.append(bool(ema_ok and wheel_speed_ok and plausible and not ema_fault))
        return tuple(sensors), tuple(usable), faults

    def _brake_mode(self, commanded: BrakeMode) -> tuple[BrakeMode, bool]:
        """The brake mode in force, and whether the commanded one is refused: ``stop-at``
        without a runway threshold keeps the mode there was."""
        if commanded.kind == BrakeModeKind.STOP_AT and not self.modes.runway:
            return self._mode_in_force, True
        self._mode_in_force = commanded
        return commanded, False

    def _ground_speed(self, gs: Stamped[tuple[float, float | None]] | None,
                      sender_clock: tuple[float, float] | None, on_ground: bool,
                      now_s: float) -> _GroundSpeed:
        """The ground-speed sample of this loop, if new, fresh and not frozen, and the age of
        the reference's ground truth."""
        if gs is None:
            return _GroundSpeed(None, 0.0, math.inf, False)
        speed, measured = gs.value
        local_measured = (sender_clock[1] - (sender_clock[0] - measured)
                          if measured is not None and sender_clock is not None else gs.rx_s)
        gs_age = now_s - local_measured
        new = gs.seq != self._ground_seq_used
        if new:
            # On the ground only: in the air a speed may hold still (the emulator's does).
            last, repeats = self._gs_repeats
            self._gs_repeats = (speed, repeats + 1 if on_ground and speed == last
                                and speed > 1.0 else 0)
        self._ground_seq_used = gs.seq
        if self._gs_repeats[1] >= FROZEN_GROUND_SPEED_SAMPLES - 1:
            # A frozen source ages like a lost one: coast, then release.
            return _GroundSpeed(None, 0.0, now_s - self._gs_frozen_since_s, True)
        self._gs_frozen_since_s = local_measured
        if new and fresh(gs_age, self.limits.ground_speed_s):
            return _GroundSpeed(speed, max(gs_age, 0.0), gs_age, False)
        return _GroundSpeed(None, 0.0, gs_age, False)

    @property
    def min_wheel_speed_rate_hz(self) -> float:
        """The arming floor of a MAVLink wheel speed [Hz] (0: none)."""
        return self.limits.min_wheel_speed_rate_hz

    def track_stuck_wheels(self, outputs: Sequence[WheelOutput],
                           reference_speed_mps: float | None,
                           lock_slips: Sequence[float] | None = None) -> None:
        """Count loops each braking (or already faulted) wheel reads a slip above the lock
        protection's (``lock_slips``, per wheel: ``BrakePipeline.lock_threshold``, which
        follows the surface; default ``lock_protection_slip``): locked-wheel protection
        releases it, so a sensor that keeps reading it is stuck (``STUCK_WHEEL_S``)."""
        # Only above the cut-off: below it slip is ill-conditioned and the force hold may
        # legitimately stop the wheel, which must not read as a stuck sensor (it would release
        # the brakes over and over while the aircraft creeps).
        fast = reference_speed_mps is not None and reference_speed_mps > self.cutoff_speed_mps
        for w, out in enumerate(outputs):
            lock_slip = self.lock_protection_slip if lock_slips is None else lock_slips[w]
            high = fast and out.mode in (Mode.BRAKING, Mode.FAULT) and out.slip > lock_slip
            self._high_slip_loops[w] = self._high_slip_loops[w] + 1 if high else 0


def _rate_hz(arrivals_s: deque[float], now_s: float) -> float:
    """The rate of the arrivals in the last ``WHEEL_RATE_WINDOW_S`` before ``now_s`` [Hz];
    NaN (not known, so not below any floor) with fewer than two: a stream that slow is stale
    before it could be measured. Drops the older ones (the deque is appended by the receive
    thread, trimmed here)."""
    oldest = now_s - WHEEL_RATE_WINDOW_S
    while arrivals_s and arrivals_s[0] < oldest:
        arrivals_s.popleft()
    n = len(arrivals_s)
    span_s = arrivals_s[-1] - arrivals_s[0] if n >= 2 else 0.0
    return (n - 1) / span_s if span_s > 0.0 else math.nan
