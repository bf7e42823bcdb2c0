"""The aircraft's brake mode, and the governor that turns it into a clamp-force ceiling per wheel.

The anti-skid (the slip controller of each wheel, ``service/core/pipeline.py``) stays underneath
every mode, with priority over it, as CS 25.735 gives the anti-skid priority over an autobrake:
a mode only sets a *ceiling* on the clamp force, which each wheel's controller treats as it
treats the EMA's stall force (``WheelInput.force_ceiling_n``), as an anti-skid valve lowers the
metered pressure of a hydraulic brake and never raises it. Modes (docs/service.md#brake-modes):

- ``max``: no ceiling: braking at the friction limit, today's behaviour and the default.
- ``manual:D``: the demand ``D`` (0..1) sets the clamp force, from 0 to ``manual_max_force_n``.
- ``decel:A``, ``decel:low|medium|high``: a target deceleration [m/s^2] (the presets are
  parameters, 1.7, 3.0 and 4.5 by default: the A320's LO and MED autobrake, and a HIGH above).
  A PI governor on the reference speed's filtered deceleration, with the force the target needs
  as feed-forward (docs/derivation.md section 12), sets the ceiling, as FlyByWire's A32NX
  ``AutobrakeDecelerationGovernor`` is a PI on filtered longitudinal acceleration.
- ``rto``, ``rto:D``: rejected take-off, as the 737's RTO. It arms on the ground below
  ``rto_arm_speed_mps`` with no demand, and disarms off the ground or above
  ``rto_liftoff_speed_mps``. A reject (a demand, D; the autopilot's throttle-idle flag is
  demand 1) at or above ``rto_min_speed_mps`` while armed brakes at ``max`` from that loop to
  the stop; otherwise the brake follows the demand, as ``manual:D``.
- ``stop-at:X``: stop X metres past the runway threshold. Each loop the deceleration that stops
  the aircraft there, ``v^2 / (2 (X - x))`` from the position along the runway ``x`` (GNSS
  fixes projected on the runway axis, integrated between them with the reference speed), is
  ``decel``'s target; the stop point it predicts at the deceleration achieved is published. One
  the runway cannot give (the controller's friction estimate, or ``planning_friction``) brakes
  at the limit and is said; a position lost for ``position_timeout_s`` falls back to ``decel``
  at the last target.

Every change of the ceiling once braking has begun (a change of mode, an override, a new demand,
the governor's own corrections) is rate-limited at ``force_rate_n_per_s``; the anti-skid's
releases are not, because the controller asks less than the ceiling whenever its slip loop
does. Braking that begins in a mode begins at the mode's force, as ``max`` begins at the
controller's onset. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from protocols import mavlink_codec as mc
from protocols.errors import ConfigError
from service.core.controllers.base import NominalModel
from service.core.typed_toml import Bound, build

DECEL_PRESETS = ("low", "medium", "high")
"""The named targets of ``decel``, each a parameter (``ModeConfig.decel_<name>_mps2``)."""


MAX_STOP_POSITION_M = mc.MAX_STOP_POSITION_M
"""The farthest stop point ``stop-at`` takes [m past the threshold]."""
POSITION_GAIN = 0.3
"""Share of each GNSS fix's residual applied to the position along the runway [-], as the
reference speed's ground-speed gain."""
GRAVITY_MPS2 = 9.80665
EARTH_RADIUS_M = 6_371_008.8
"""The Earth's mean radius (IUGG) [m]."""
CEILING_LEAD_STEPS = 2.0
"""A falling ceiling stays within this many loops' rate of the measured force [-]."""


class BrakeModeKind(StrEnum):
    MAX = "max"
    MANUAL = "manual"
    DECEL = "decel"
    RTO = "rto"
    STOP_AT = "stop-at"


@dataclass(frozen=True, slots=True)
class BrakeMode:
    """One brake mode as chosen by the autopilot, the ground station or ``--brake-mode``."""

    kind: BrakeModeKind
    value: float = 0.0
    """``manual`` and ``rto``: the demand 0..1; ``decel``: the target [m/s^2] (0 with a
    preset, and for ``max``); ``stop-at``: the stop point [m past the runway threshold]."""
    preset: str = ""
    """``decel`` by name: one of ``DECEL_PRESETS`` (its value comes from the parameters)."""

    @classmethod
    def parse(cls, text: str) -> BrakeMode:
        """``max``, ``manual:D`` (0 <= D <= 1), ``decel:A`` (A > 0 [m/s^2]),
        ``decel:low|medium|high``, ``rto`` or ``rto:D`` (the reject's demand, 1 without D);
        ConfigError saying what is expected otherwise."""
        name, _, arg = text.strip().partition(":")
        expected = ("expected max, manual:D (0..1), decel:A (m/s^2), decel:low|medium|high, "
                    "rto, rto:D or stop-at:X (m past the threshold)")
        if name == "max" and not arg:
            return MAX_MODE
        if name == "rto" and not arg:
            return cls(BrakeModeKind.RTO, 1.0)
        if name in ("manual", "rto") and arg:
            d = _number(arg, text, expected)
            if not 0.0 <= d <= 1.0:
                raise ConfigError(f"brake mode {text!r}: the {name} demand must lie in 0..1")
            return cls(BrakeModeKind(name), d)
        if name == "stop-at" and arg:
            x = _number(arg, text, expected)
            if not 0.0 <= x <= MAX_STOP_POSITION_M:
                raise ConfigError(f"brake mode {text!r}: the stop point must lie in 0.."
                                  f"{MAX_STOP_POSITION_M:g} m past the threshold")
            return cls(BrakeModeKind.STOP_AT, x)
        if name == "decel" and arg in DECEL_PRESETS:
            return cls(BrakeModeKind.DECEL, preset=arg)
        if name == "decel" and arg:
            a = _number(arg, text, expected)
            if not 0.0 < a <= 20.0:
                raise ConfigError(f"brake mode {text!r}: the deceleration must lie in "
                                  f"(0, 20] m/s^2")
            return cls(BrakeModeKind.DECEL, a)
        raise ConfigError(f"brake mode {text!r}: {expected}")

    def __str__(self) -> str:
        if self.kind == BrakeModeKind.MAX:
            return "max"
        if self.kind == BrakeModeKind.RTO and self.value == 1.0:
            return "rto"
        return f"{self.kind}:{self.preset or format(self.value, 'g')}"

    @classmethod
    def from_command(cls, command: mc.BrakeCommand) -> BrakeMode:
        """The mode a (parsed, so valid) BRAKE_COMMAND sets: MANUAL takes its demand."""
        mode_id = command.brake_mode
        if mode_id == mc.BrakeModeId.MANUAL:
            return cls(BrakeModeKind.MANUAL, command.demand)
        if mode_id == mc.BrakeModeId.RTO:
            return cls(BrakeModeKind.RTO, 1.0 if command.throttle_idle else command.demand)
        if mode_id == mc.BrakeModeId.STOP_AT:
            return cls(BrakeModeKind.STOP_AT, command.target)
        if mode_id == mc.BrakeModeId.DECEL:
            return cls(BrakeModeKind.DECEL, command.target)
        if mode_id in _PRESET_OF:
            return cls(BrakeModeKind.DECEL, preset=_PRESET_OF[mode_id])
        return MAX_MODE

    def same_as(self, other: BrakeMode) -> bool:
        """The same mode, whatever its demand: ``manual`` and ``rto`` carry the pilot's or the
        autopilot's demand, which moves all the time; a change of it is not a change of mode."""
        if self.kind in (BrakeModeKind.MANUAL, BrakeModeKind.RTO):
            return other.kind == self.kind
        return self == other

    def command_fields(self) -> tuple[mc.BrakeModeId, float, float]:
        """(brake_mode, demand, target) of the BRAKE_COMMAND that sets this mode and brakes:
        ``manual`` sends its demand, every other mode demand 1."""
        if self.kind in (BrakeModeKind.MANUAL, BrakeModeKind.RTO):
            return self.to_mav(), self.value, 0.0
        if (self.kind == BrakeModeKind.DECEL and not self.preset) \
                or self.kind == BrakeModeKind.STOP_AT:
            return self.to_mav(), 1.0, self.value
        return self.to_mav(), 1.0, 0.0

    def to_mav(self) -> mc.BrakeModeId:
        """The mode as BRAKE_COMMAND and BRAKE_STATUS carry it."""
        if self.kind == BrakeModeKind.MANUAL:
            return mc.BrakeModeId.MANUAL
        if self.kind == BrakeModeKind.RTO:
            return mc.BrakeModeId.RTO
        if self.kind == BrakeModeKind.STOP_AT:
            return mc.BrakeModeId.STOP_AT
        if self.kind == BrakeModeKind.DECEL:
            return _ID_OF.get(self.preset, mc.BrakeModeId.DECEL)
        return mc.BrakeModeId.MAX


MAX_MODE = BrakeMode(BrakeModeKind.MAX)
_PRESET_OF = {mc.BrakeModeId.DECEL_LOW: "low", mc.BrakeModeId.DECEL_MEDIUM: "medium",
              mc.BrakeModeId.DECEL_HIGH: "high"}
_ID_OF = {name: mode_id for mode_id, name in _PRESET_OF.items()}


Timeline = list[tuple[float, BrakeMode]]
"""Brake modes in time order, each from its instant [s after the brake onset]."""


def parse_timeline(text: str) -> Timeline:
    """``MODE[,MODE@T]...`` (``uavbrake sim --brake-mode``): the first mode from the onset
    (or from its ``@T``), each next one from T seconds after it, in time order; ConfigError
    otherwise."""
    timeline: Timeline = []
    for part in text.split(","):
        mode_text, at, t_text = part.strip().partition("@")
        t_s = 0.0
        if at:
            try:
                t_s = float(t_text)
            except ValueError:
                raise ConfigError(f"brake mode {part.strip()!r}: @T must be seconds after the "
                                  f"onset, e.g. max@3") from None
            if not (math.isfinite(t_s) and t_s >= 0.0):
                raise ConfigError(f"brake mode {part.strip()!r}: @T must be >= 0 s")
        elif timeline:
            raise ConfigError(f"brake modes {text!r}: every mode after the first needs its "
                              f"@T, e.g. decel:low,max@3")
        if timeline and t_s < timeline[-1][0]:
            raise ConfigError(f"brake modes {text!r}: the times must not decrease")
        timeline.append((t_s, BrakeMode.parse(mode_text)))
    return timeline


def mode_at(timeline: Sequence[tuple[float, BrakeMode]], since_onset_s: float) -> BrakeMode:
    """The mode of ``timeline`` (seconds after the onset, mode) at ``since_onset_s``: the last
    entry that has begun, and the first before any has."""
    mode = timeline[0][1]
    for t_s, m in timeline:
        if t_s <= since_onset_s + 1e-12:
            mode = m
    return mode


def timeline_text(timeline: Sequence[tuple[float, BrakeMode]]) -> str:
    """``decel:low`` for one mode, ``decel:low,max@3`` for a timeline (``--brake-mode``'s
    form)."""
    return ",".join(str(m) if i == 0 and t == 0.0 else f"{m}@{t:g}"
                    for i, (t, m) in enumerate(timeline))


def _number(arg: str, text: str, expected: str) -> float:
    try:
        value = float(arg)
    except ValueError:
        raise ConfigError(f"brake mode {text!r}: {expected}") from None
    if not math.isfinite(value):
        raise ConfigError(f"brake mode {text!r}: not a finite number")
    return value


@dataclass(frozen=True, slots=True)
class ModeConfig:
    """The brake modes' settings: ``configs/service.toml`` ``[modes]``, every key optional."""

    decel_low_mps2: float = 1.7
    """``decel:low`` [m/s^2] (the A320's LO) ..."""
    decel_medium_mps2: float = 3.0
    """... ``decel:medium`` (its MED) ..."""
    decel_high_mps2: float = 4.5
    """... and ``decel:high``."""
    force_rate_n_per_s: float = 100_000.0
    """Fastest change of a mode's clamp-force ceiling [N/s]: 0 to this EMA's stall force
    (56.5 kN) in 0.57 s."""
    manual_max_force_n: float = 0.0
    """The clamp force of ``manual:1`` [N]; 0: the EMA's stall force."""
    decel_kp: float = 0.5
    """The governor's proportional share: each m/s^2 of deceleration error adds this many to
    the deceleration whose force is commanded [-] ..."""
    decel_ki_per_s: float = 2.0
    """... and its integral gain [1/s] (docs/derivation.md section 12) ..."""
    decel_filter_s: float = 0.1
    """... on the reference speed's deceleration low-passed with this time constant [s]."""
    limit_margin_mps2: float = 0.3
    """``decel`` is limited (BRAKE_STATUS flag, a STATUSTEXT) when the anti-skid holds every
    braking wheel below the ceiling and the deceleration falls short of the target by more than
    this [m/s^2] ..."""
    limit_after_s: float = 0.5
    """... for this long [s] (``manual``: the anti-skid holding every braking wheel below the
    demanded force for this long)."""
    force_gain_apn: float = 0.01
    """The mode's force law: the static current for the ceiling, this gain on the force
    error [A/N] ..."""
    force_damping_asprad: float = 0.01
    """... and this damping on the motor speed [A s/rad] (the controllers' hold's)."""
    rto_arm_speed_mps: float = 10.0
    """``rto`` arms on the ground below this ground speed with no demand [m/s] (a taxi speed:
    armed before the take-off roll) ..."""
    rto_min_speed_mps: float = 30.0
    """... a reject at or above this brakes at ``max`` [m/s] (the 737's is 88 kt, 45 m/s; below
    it the brake follows the demand) ..."""
    rto_liftoff_speed_mps: float = 0.0
    """... and it disarms above this [m/s] (0: only when the aircraft leaves the ground)."""
    threshold_lat_deg: float = 0.0
    """``stop-at``: the runway threshold's latitude [deg] (0 with a longitude of 0: no
    runway, and ``stop-at`` is refused; (0, 0) is also MAVLink's position unknown) ..."""
    threshold_lon_deg: float = 0.0
    """... its longitude [deg] ..."""
    runway_heading_deg: float = 0.0
    """... and the runway's true heading, the direction of the landing roll [deg from north,
    clockwise]."""
    planning_friction: float = 0.3
    """``stop-at``: the friction that plans the stop while the controller has no estimate of
    its own [-] (a wet runway's) ..."""
    position_timeout_s: float = 1.0
    """... and without a GNSS fix for this long it falls back to ``decel`` at its last
    target [s]."""
    antiskid_handback_ratio: float = 0.5
    """A wheel's controller held at the ceiling with its slip below this share of its slip
    reference ... [-]"""
    antiskid_handback_s: float = 0.1
    """... this long [s] hands the wheel to the mode's force loop, ..."""
    antiskid_handover_ratio: float = 0.8
    """... which hands it back to the controller once its slip reaches this share of the
    reference [-] (docs/derivation.md section 12)."""

    @classmethod
    def from_table(cls, values: dict[str, Any], where: str) -> ModeConfig:
        """From a parsed ``[modes]`` table; every value finite and >= 0, the presets, the
        rate and the filter > 0; the threshold on the globe, the heading in [0, 360)."""
        cfg = build(cls, values, where,
                    {**{k: Bound.POSITIVE for k in ("decel_low_mps2", "decel_medium_mps2",
                                                   "decel_high_mps2", "force_rate_n_per_s",
                                                   "decel_filter_s")},
                     "threshold_lat_deg": None, "threshold_lon_deg": None})
        for key, limit in (("threshold_lat_deg", 90.0), ("threshold_lon_deg", 180.0)):
            value = getattr(cfg, key)
            if not -limit <= value <= limit:
                raise ConfigError(f"{where}: {key} = {value!r} must lie in -{limit:g}..{limit:g} "
                                  f"(both 0: no runway)")
        if not cfg.runway_heading_deg < 360.0:
            raise ConfigError(f"{where}: runway_heading_deg = {cfg.runway_heading_deg!r} must "
                              f"lie in [0, 360)")
        return cfg

    @property
    def runway(self) -> bool:
        """A runway threshold is configured (``stop-at`` needs one)."""
        return not (self.threshold_lat_deg == 0.0 and self.threshold_lon_deg == 0.0)

    def along_runway_m(self, lat_deg: float, lon_deg: float) -> float:
        """A position's distance past the threshold along the runway [m]: projected on the
        local tangent plane at the threshold (an equirectangular projection, exact to a
        millimetre over a few kilometres) and on the runway's heading."""
        lat0 = math.radians(self.threshold_lat_deg)
        north_m = math.radians(lat_deg - self.threshold_lat_deg) * EARTH_RADIUS_M
        east_m = math.radians(lon_deg - self.threshold_lon_deg) * EARTH_RADIUS_M * math.cos(lat0)
        heading = math.radians(self.runway_heading_deg)
        return north_m * math.cos(heading) + east_m * math.sin(heading)

    def runway_position(self, along_m: float) -> tuple[float, float]:
        """The (latitude, longitude) [deg] ``along_m`` past the threshold on the runway's
        axis: the inverse of ``along_runway_m`` (the emulator sends it)."""
        heading = math.radians(self.runway_heading_deg)
        lat0 = math.radians(self.threshold_lat_deg)
        return (self.threshold_lat_deg
                + math.degrees(along_m * math.cos(heading) / EARTH_RADIUS_M),
                self.threshold_lon_deg
                + math.degrees(along_m * math.sin(heading) / (EARTH_RADIUS_M * math.cos(lat0))))

    def target_mps2(self, mode: BrakeMode) -> float:
        """A ``decel`` mode's target [m/s^2], its preset's value where it names one."""
        if mode.preset == "low":
            return self.decel_low_mps2
        if mode.preset == "medium":
            return self.decel_medium_mps2
        if mode.preset == "high":
            return self.decel_high_mps2
        return mode.value


class ModeGovernor:
    """Per aircraft: the brake mode -> a clamp-force ceiling for each braked wheel.

    ``step`` once a loop before the wheels' controllers; ``note_antiskid`` after them, with
    which wheels the anti-skid held below the ceiling (the governor's anti-windup and the
    limit flag read it)."""

    def __init__(self, model: NominalModel, config: ModeConfig, n_wheels: int) -> None:
        self.model = model
        self.config = config
        self.n_wheels = n_wheels
        self.rto_armed = False
        """``rto`` is armed: a reject at or above ``rto_min_speed_mps`` brakes at ``max``."""
        self.rto_triggered = False
        """A reject triggered ``rto``: ``max`` to the stop."""
        self.position_m = math.nan
        """The position along the runway [m past the threshold] (NaN before a GNSS fix)."""
        self._fix_age_s = math.inf
        """Since the last GNSS fix arrived [s]."""
        self.position_lost = False
        """``stop-at`` has fallen back to ``decel``: no fix for ``position_timeout_s``."""
        self.predicted_stop_m = math.nan
        """Where the aircraft stops at the deceleration achieved [m past the threshold]."""
        self.overrun_m = math.nan
        """``stop-at``: how far beyond its point the runway's friction stops the aircraft [m]
        (NaN or <= 0: it can stop there)."""
        self.planning_decel_mps2 = math.nan
        """The deceleration the stop is planned with [m/s^2] ..."""
        self.planned_from_estimate = False
        """... from the controllers' friction estimate (else ``planning_friction``)."""
        self._stop_decel_mps2 = math.nan
        stall_n = model.stall_clamp_force_n
        self.max_force_n = config.manual_max_force_n if 0.0 < config.manual_max_force_n \
            < stall_n else stall_n
        # Steady braking: each braked wheel's tyre force r F_x balances its brake torque
        # K_b P (the wheel's own inertia and axle friction are small), and the tyre forces
        # decelerate the mass: a = n K_b P / (m r), so P = m r a / (n K_b) per wheel.
        self.n_per_mps2 = model.mass_kg * model.wheel_radius_m / (
            model.braked_wheels * model.torque_per_force_m)
        self.reset()

    def reset(self) -> None:
        """No mode engaged: released, or a new landing."""
        self.mode = MAX_MODE
        self.ceilings_n: list[float] = [math.inf] * self.n_wheels
        """Per wheel, the ceiling the wheels follow this loop [N] (inf: none, ``max``)."""
        self.target_mps2 = math.nan
        self.decel_mps2 = math.nan
        """The reference speed's deceleration, low-passed [m/s^2] (NaN before two loops)."""
        self.limited = False
        """The anti-skid holds the mode below what it asks, ``limit_after_s`` or longer."""
        self._integral_mps2 = 0.0
        self._v_prev: float | None = None
        self._limited_s = 0.0
        self._antiskid = [False] * self.n_wheels
        self._braking = [False] * self.n_wheels
        self._engaging = True

    def arm_rto(self) -> None:
        """Arm ``rto`` now, whatever the speed: the simulator's, whose plant starts at the
        reject's speed and cannot fly the take-off roll before it."""
        self.rto_armed = True

    def step(self, mode: BrakeMode, v_ref_mps: float | None, dt_s: float,
             forces_n: Sequence[float], engaged: bool, on_ground: bool = True,
             position_fix: tuple[float, float] | None = None,
             friction_decel_mps2: float = math.nan) -> list[float]:
        """The ceilings for this loop [N] per wheel (inf: none). ``forces_n``: each wheel's
        measured clamp force (a mode that engages, or takes over from ``max``, ramps from
        it); ``engaged``: braking is allowed (else everything resets but ``rto``'s arming and
        the position); ``on_ground``: the autopilot's landed state (``rto`` disarms in the
        air); ``position_fix``: a new GNSS fix, (position [m past the threshold], its age [s]);
        ``friction_decel_mps2``: the deceleration the controllers' friction estimate gives
        (NaN: none; ``stop-at`` then plans with ``planning_friction``)."""
        cfg = self.config
        self._track_position(v_ref_mps, dt_s, position_fix)
        mode = self._resolve_rto(mode, v_ref_mps, on_ground, engaged)
        mode = self._resolve_stop_at(mode, v_ref_mps, engaged, friction_decel_mps2)
        if not engaged:
            self.reset()
            return self.ceilings_n
        self._filter_decel(v_ref_mps, dt_s)
        self.mode = mode
        goal_n = math.inf
        if mode.kind == BrakeModeKind.MANUAL:
            goal_n = mode.value * self.max_force_n
            self.target_mps2 = math.nan
            self._integral_mps2 = 0.0
        elif mode.kind == BrakeModeKind.DECEL:
            goal_n = self._govern(cfg.target_mps2(mode), dt_s)
        else:
            self.target_mps2 = math.nan
            self._integral_mps2 = 0.0
        step_n = cfg.force_rate_n_per_s * dt_s
        ceilings = self.ceilings_n
        for w in range(self.n_wheels):
            c = ceilings[w]
            if math.isinf(c) and math.isinf(goal_n):
                continue  # max, as today: no ceiling at all
            if math.isinf(c) and self._engaging:
                c = goal_n  # braking begins in this mode: the controller's own onset
            elif math.isinf(c):
                c = max(forces_n[w], 0.0)  # a mode takes over from max: from the force there is
            if goal_n < c:
                # Down: at the rate, and never further below the force there is than the
                # ceiling's lead: the EMA lags a ramp, and a ceiling far below its force asked
                # it to catch up faster than the rate (157 kN/s in 10 ms from 100 kN/s).
                c = max(goal_n, c - step_n, forces_n[w] - CEILING_LEAD_STEPS * step_n)
            elif self._antiskid[w] or not self._braking[w]:
                c = min(goal_n, c + step_n)  # the controller asks less: no force to lead
            else:
                c = min(goal_n, c + step_n, max(forces_n[w], 0.0) + CEILING_LEAD_STEPS * step_n)
            ceilings[w] = math.inf if c >= self.model.stall_clamp_force_n \
                and math.isinf(goal_n) else c
        self._engaging = False
        self._note_limit(dt_s)
        return ceilings

    def _track_position(self, v_ref_mps: float | None, dt_s: float,
                        fix: tuple[float, float] | None) -> None:
        """The position along the runway: the reference speed integrated, and each fix,
        carried to now over its age at the speed and deceleration there are, corrects it by
        ``POSITION_GAIN`` of its residual (the first one sets it)."""
        v = 0.0 if v_ref_mps is None else v_ref_mps
        self._fix_age_s += dt_s
        if not math.isnan(self.position_m):
            self.position_m += v * dt_s
        if fix is None:
            return
        position_m, age_s = fix
        decel = 0.0 if math.isnan(self.decel_mps2) else self.decel_mps2
        now_m = position_m + v * age_s + 0.5 * decel * age_s * age_s
        self.position_m = now_m if math.isnan(self.position_m) \
            else self.position_m + POSITION_GAIN * (now_m - self.position_m)
        self._fix_age_s = age_s

    def _resolve_stop_at(self, mode: BrakeMode, v_ref_mps: float | None, engaged: bool,
                         friction_decel_mps2: float) -> BrakeMode:
        """The ``decel`` that ``stop-at`` stands for this loop: ``v^2 / (2 d)`` to its point
        ``d`` ahead (the EMA's reach once past it), the last one while the position is lost;
        and the predicted stop and overrun."""
        cfg = self.config
        v = v_ref_mps
        reach = self.model.stall_clamp_force_n / self.n_per_mps2
        self.predicted_stop_m = math.nan
        if engaged and v is not None and not math.isnan(self.position_m) \
                and not math.isnan(self.decel_mps2) and self.decel_mps2 > 0.1:
            self.predicted_stop_m = self.position_m + v * v / (2.0 * self.decel_mps2)
        if mode.kind != BrakeModeKind.STOP_AT:
            self.position_lost = False
            self._stop_decel_mps2 = self.overrun_m = self.planning_decel_mps2 = math.nan
            return mode
        lost = math.isnan(self.position_m) or self._fix_age_s > cfg.position_timeout_s
        if lost or v is None:
            self.position_lost = True
            if math.isnan(self._stop_decel_mps2):
                return MAX_MODE  # never had a target: the friction limit is the safe side
            return BrakeMode(BrakeModeKind.DECEL, self._stop_decel_mps2)
        self.position_lost = False
        ahead_m = mode.value - self.position_m
        a = reach if ahead_m <= 0.0 else min(v * v / (2.0 * ahead_m), reach)
        if engaged:
            self._stop_decel_mps2 = max(a, 0.01)
        estimated = math.isfinite(friction_decel_mps2)
        plan = friction_decel_mps2 if estimated else cfg.planning_friction * GRAVITY_MPS2
        self.planning_decel_mps2 = plan
        self.planned_from_estimate = estimated
        self.overrun_m = math.nan if not engaged else \
            self.position_m + v * v / (2.0 * plan) - mode.value if plan > 0.0 else math.inf
        return BrakeMode(BrakeModeKind.DECEL, max(a, 0.01))

    def _resolve_rto(self, mode: BrakeMode, v_ref_mps: float | None, on_ground: bool,
                     demanding: bool) -> BrakeMode:
        """The mode ``rto`` stands for this loop: ``max`` once a reject triggered it, else its
        demand as ``manual``; any other mode as it is (and ``rto``'s state cleared)."""
        cfg = self.config
        if mode.kind != BrakeModeKind.RTO:
            self.rto_armed = self.rto_triggered = False
            return mode
        v = v_ref_mps
        if not on_ground or (cfg.rto_liftoff_speed_mps > 0.0 and v is not None
                             and v > cfg.rto_liftoff_speed_mps):
            self.rto_armed = self.rto_triggered = False  # airborne: nothing to reject
        elif not demanding and not self.rto_triggered and v is not None \
                and v < cfg.rto_arm_speed_mps:
            self.rto_armed = True
        elif self.rto_armed and demanding and v is not None and v >= cfg.rto_min_speed_mps:
            self.rto_triggered = True
        if self.rto_triggered:
            return MAX_MODE
        return BrakeMode(BrakeModeKind.MANUAL, mode.value)

    def target_of(self, mode: BrakeMode) -> float:
        """``mode``'s target as BRAKE_STATUS reports it: [m/s^2] for ``decel``, the demand for
        ``manual``, NaN for ``max``."""
        if mode.kind == BrakeModeKind.DECEL:
            return self.config.target_mps2(mode)
        if mode.kind in (BrakeModeKind.MANUAL, BrakeModeKind.RTO, BrakeModeKind.STOP_AT):
            return mode.value
        return math.nan

    def record(self, mode: BrakeMode) -> dict[str, Any] | None:
        """The loop record's ``aircraft.brake`` for the commanded ``mode``: its name, target,
        the deceleration and the limit flag; None in ``max`` with no ceiling left (the record
        then has no ``brake``, which means ``max``)."""
        if mode.kind == BrakeModeKind.MAX and all(math.isinf(c) for c in self.ceilings_n):
            return None
        record: dict[str, Any] = {"mode": str(mode), "target": self.target_of(mode),
                                  "decel_mps2": self.decel_mps2, "limited": self.limited}
        if mode.kind == BrakeModeKind.RTO:
            record["rto"] = "triggered" if self.rto_triggered else \
                "armed" if self.rto_armed else "disarmed"
        if mode.kind == BrakeModeKind.STOP_AT:
            record.update(position_m=self.position_m, predicted_stop_m=self.predicted_stop_m,
                          stop_decel_mps2=self._stop_decel_mps2,
                          planning_decel_mps2=self.planning_decel_mps2,
                          overrun_m=self.overrun_m, position_lost=self.position_lost)
        return record

    def note_antiskid(self, braking: Sequence[bool], antiskid: Sequence[bool]) -> None:
        """After the wheels' step: per wheel, whether it is braking under the slip loop or the
        low-speed hold, and whether the anti-skid's command was the lower one (it held the
        wheel below the ceiling)."""
        for w in range(self.n_wheels):
            self._braking[w] = braking[w]
            self._antiskid[w] = antiskid[w]

    def _all_held(self) -> bool:
        """Every braking wheel was held below the ceiling by the anti-skid last loop (False
        while none brakes)."""
        held = [a for a, b in zip(self._antiskid, self._braking, strict=True) if b]
        return bool(held) and all(held)

    def _filter_decel(self, v_ref_mps: float | None, dt_s: float) -> None:
        if v_ref_mps is None or dt_s <= 0.0:
            return
        if self._v_prev is not None:
            raw = (self._v_prev - v_ref_mps) / dt_s
            if math.isnan(self.decel_mps2):
                self.decel_mps2 = raw
            else:
                k = 1.0 - math.exp(-dt_s / self.config.decel_filter_s)
                self.decel_mps2 += k * (raw - self.decel_mps2)
        self._v_prev = v_ref_mps

    def _govern(self, target_mps2: float, dt_s: float) -> float:
        """The decel governor's ceiling [N]: the force ``target + kp e + integral`` needs,
        the integral clamped to what the EMA can reach (anti-windup). While the anti-skid
        holds every braking wheel, the integral may still rise, so that the ceiling leaves the
        anti-skid alone (``max``) where the surface cannot give the target."""
        cfg = self.config
        self.target_mps2 = target_mps2
        measured = self.decel_mps2
        error = 0.0 if math.isnan(measured) else target_mps2 - measured
        reach_mps2 = self.model.stall_clamp_force_n / self.n_per_mps2
        self._integral_mps2 = min(max(self._integral_mps2 + cfg.decel_ki_per_s * error * dt_s,
                                      -target_mps2), reach_mps2 - target_mps2)
        command = min(max(target_mps2 + cfg.decel_kp * error + self._integral_mps2, 0.0),
                      reach_mps2)
        return command * self.n_per_mps2

    def _note_limit(self, dt_s: float) -> None:
        cfg = self.config
        short = True
        if self.mode.kind == BrakeModeKind.DECEL:
            short = not math.isnan(self.decel_mps2) and \
                self.target_mps2 - self.decel_mps2 > cfg.limit_margin_mps2
        held = self.mode.kind != BrakeModeKind.MAX and self._all_held() and short
        self._limited_s = self._limited_s + dt_s if held else 0.0
        self.limited = self._limited_s >= cfg.limit_after_s
