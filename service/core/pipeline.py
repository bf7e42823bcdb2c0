"""The pure brake pipeline: reference speed, per-wheel modes, and the slip controllers.

``BrakePipeline.step(inputs, dt_s)`` is what runs every control loop, in the lockstep simulator,
against the emulator and on the aircraft. It reads no clock and does no I/O.

Modes per wheel (SAE AIR1739 features in brackets):

- ``STANDBY``: braking not allowed yet (in the air, or before the brake onset). Pads released.
- ``SPIN_UP``: on the ground, waiting for the wheel to spin up [touchdown protection]: no clamp
  force until ``R*omega >= spin_up_ratio * v_ref``.
- ``BRAKING``: the slip controller is in command.
- ``LOW_SPEED``: below ``cutoff_speed_mps`` slip is ill-conditioned (it divides by v), so the
  clamp force of the last 0.2 s of braking is held by a force loop down to the stop
  [low-speed hand-over].
- ``FAULT``: this wheel's inputs are missing or implausible; its brake is released. It
  re-enters through ``SPIN_UP`` once the inputs are good again [fault detection]; after more
  than ``restart_after_release_s`` out of ``BRAKING`` its controller restarts (``restart``).

Slip is measured against each wheel's rolling radius as calibrated in ``STANDBY``
(``radius_ratio``): while the wheel rolls free above ``cutoff_speed_mps`` before the brake is
allowed, ``v_ref / (R_nom*omega)`` averaged over at least ``radius_calibration_s`` is the ratio
of its true rolling radius to the nominal one (a worn or under-inflated tyre), and every slip
and every wheel speed the controller sees is scaled by it (``docs/derivation.md`` section 6).

In ``BRAKING``, a wheel whose slip exceeds its lock threshold (``lock_threshold``: twice the
slip the controller tracks, within [``lock_protection_slip``, ``lock_protection_slip_max``]) is
released for that loop, whatever the controller asks, and the controller is not stepped
[locked-wheel protection].

The aircraft's brake mode (``service/core/brake_modes.py``: ``max``, ``manual``, ``decel``)
sets a clamp-force ceiling per wheel. In BRAKING the controller applies no more than it, as it
applies no more than the EMA's stall force, and less whenever its slip loop asks less, so the
anti-skid keeps priority; LOW_SPEED holds the lower of its force and the ceiling.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from protocols.errors import ConfigError
from service.core.brake_modes import MAX_MODE, BrakeMode, BrakeModeKind, ModeConfig, ModeGovernor
from service.core.controllers.base import (
    NominalModel,
    WheelCommand,
    WheelController,
    WheelInput,
    slip,
)
from service.core.controllers.estimator import log_spaced
from service.core.modes import Mode
from service.core.typed_toml import Bound, build, read_toml, table
from service.core.wheel_observer import ObserverBank, ObserverGains, shape_laws

HOLD_FORCE_AVERAGE_S = 0.2
"""Time constant of the clamp-force average that LOW_SPEED holds [s]."""
CEILING_BOUND_FRACTION = 0.95
"""A wheel whose average clamp force is below this share of the brake mode's ceiling is held
there by the anti-skid, not by the mode [-]: the force law holds a steady ceiling within 5 %
(the ``manual`` mode's tolerance, docs/service.md#brake-modes)."""


@dataclass(frozen=True, slots=True)
class PipelineConfig:
    """Settings shared by every controller; loaded from ``configs/service.toml`` ``[pipeline]``."""

    cutoff_speed_mps: float
    """Below this reference speed the slip loop hands over to the force hold [m/s]."""
    spin_up_ratio: float
    """Touchdown protection: braking starts once R*omega >= ratio * v_ref [-]."""
    release_current_a: float
    """Command meaning RELEASE (any negative current): the daemon sends EMA mode RELEASE, the
    simulator applies the EMA's release behaviour [A]."""
    force_hold_gain_apn: float
    """Proportional gain of the low-speed clamp-force hold [A/N]."""
    ground_speed_gain: float
    """Share of each ground-speed residual applied to the reference speed [-], in (0, 1]."""
    ground_speed_history_s: float
    """How far back the reference-speed history reaches to meet late samples [s]."""
    lock_protection_slip: float
    """Locked-wheel protection releases a braking wheel above this slip at least [-]: the
    threshold before the controller has tracked a reference, and its floor."""
    restart_after_release_s: float
    """A wheel that was out of BRAKING longer than this re-enters with its controller
    restarted (``WheelController.restart``): its pads are open by then [s]."""
    lock_protection_ratio: float = 0.0
    """... and above this multiple of the slip reference the controller tracked last [-], so
    that the protection follows the estimated optimum of the surface (optional; 0, a file
    without the key: the fixed ``lock_protection_slip``) ..."""
    lock_protection_slip_max: float = 1.0
    """... up to this slip [-] (optional; 1 without the key)."""
    radius_calibration_s: float = 0.0
    """Free rolling before the brake is allowed needed to calibrate a wheel's rolling radius
    against the reference speed [s] (optional; 0, a file without the key: no calibration,
    slip from the nominal radius)."""
    radius_error_max: float = 0.1
    """A calibration sample counts only while ``|R_nom*omega/v_ref - 1|`` is below this (the
    wheel rolls free), and a calibrated ratio further than this from 1 is not used [-]."""
    wheel_speed_observer: bool = False
    """Each wheel's speed comes from the wheel-speed observer (``service.core.wheel_observer``)
    when its samples are late (optional; false, a file without the key: the controller acts on
    the last sample as it is). Its settings (docs/derivation.md section 11): ..."""
    observer_noise_radps: float = 0.3
    """... a sample's standard deviation [rad/s] ..."""
    observer_scale_walk_per_sqrt_s: float = 1.0
    """... the random walk of the scale by which each friction shape is off [1 / sqrt(s)] ..."""
    observer_history_s: float = 0.2
    """... how far back it meets a sample [s] ..."""
    observer_c2_min: float = 2.5
    """... the friction shapes it predicts with: a grid in Burckhardt's ``c2``, log-spaced
    from this ..."""
    observer_c2_max: float = 330.0
    """... to this (the estimator's range, docs/derivation.md section 6) ..."""
    observer_c2_count: int = 10
    """... in this many shapes ..."""
    observer_decline: float = 0.4
    """... their decline past the peak, Burckhardt's ``c3 / c1`` [-] ..."""
    observer_c4: float = 0.03
    """... and each shape once without a fall with speed and once with this one, Burckhardt's
    ``c4`` [s/m] (0: once, without)."""

    @classmethod
    def load(cls, path: Path) -> PipelineConfig:
        """The ``[pipeline]`` table of the service config file ``path``."""
        return cls.from_table(table(read_toml(path, "config"), "pipeline", str(path)), path)

    @classmethod
    def from_table(cls, values: dict[str, Any], path: Path) -> PipelineConfig:
        """From a parsed ``[pipeline]`` table; ``path`` names it in errors. Every value is
        finite and >= 0, but ``release_current_a`` < 0 (a negative command is the EMA's
        RELEASE) and ``ground_speed_gain`` in (0, 1]."""
        where = f"{path} [pipeline]"
        cfg = build(cls, values, where,
                    {"release_current_a": Bound.NEGATIVE,
                     "ground_speed_gain": Bound.POSITIVE_FRACTION,
                     "observer_noise_radps": Bound.POSITIVE,
                     "observer_history_s": Bound.POSITIVE,
                     "observer_c2_min": Bound.POSITIVE})
        if cfg.observer_c2_count < 2 or cfg.observer_c2_max <= cfg.observer_c2_min:
            raise ConfigError(f"{where}: the observer's shapes need observer_c2_count >= 2 and "
                              f"observer_c2_max > observer_c2_min; got "
                              f"{cfg.observer_c2_count}, {cfg.observer_c2_min:g}, "
                              f"{cfg.observer_c2_max:g}")
        return cfg


class ReferenceSpeedEstimator:
    """Aircraft speed between slow, late ground-speed samples: integrate the accelerometer and
    correct with each ground-speed sample against the estimate *at the time it was measured*."""

    def __init__(self, gain: float, history_s: float) -> None:
        self.gain = gain
        self.history_s = history_s
        self.t_s = 0.0
        self.speed_mps: float | None = None
        # The history as two deques of floats, times and estimates, not one of tuples: a
        # float is not tracked by the garbage collector, a tuple is.
        self._times: deque[float] = deque()
        self._speeds: deque[float] = deque()

    def step(self, accel_mps2: float, dt_s: float, ground_speed_mps: float | None = None,
             ground_speed_age_s: float = 0.0) -> float | None:
        """Advance by ``dt_s``; ``ground_speed_mps`` is a new sample measured ``age`` ago.
        Returns the estimate [m/s], or None until the first sample."""
        self.t_s += dt_s
        times, speeds = self._times, self._speeds
        speed = self.speed_mps
        if speed is not None:
            speed = max(speed + accel_mps2 * dt_s, 0.0)
            self.speed_mps = speed
            times.append(self.t_s)
            speeds.append(speed)
            oldest = self.t_s - self.history_s
            while times and times[0] < oldest:
                times.popleft()
                speeds.popleft()
        if ground_speed_mps is not None:
            measured_at = self.t_s - ground_speed_age_s
            if speed is None:
                speed = ground_speed_mps + accel_mps2 * ground_speed_age_s
                self.speed_mps = speed
                times.append(self.t_s)
                speeds.append(speed)
            else:
                then = self._at(measured_at)
                correction = self.gain * (ground_speed_mps - then)
                self.speed_mps = max(speed + correction, 0.0)
                self._speeds = deque([v + correction for v in speeds])
        return self.speed_mps

    def _at(self, t_s: float) -> float:
        """The estimate at time ``t_s``, from the history (clamped to its ends)."""
        times, speeds = self._times, self._speeds
        if not times or t_s >= times[-1]:
            return self.speed_mps if self.speed_mps is not None else 0.0
        if t_s <= times[0]:
            return speeds[0]
        lo, hi = 0, len(times) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if times[mid] <= t_s:
                lo = mid
            else:
                hi = mid
        t0, v0, t1, v1 = times[lo], speeds[lo], times[hi], speeds[hi]
        return v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)


@dataclass(init=False, unsafe_hash=True, slots=True)
class WheelSensors:
    wheel_speed_radps: Final[float]
    motor_current_a: Final[float]
    clamp_force_n: Final[float]
    motor_speed_radps: Final[float]
    wheel_speed_age_s: Final[float]
    """Since the instant the wheel speed stands for [s] (a mean over a period: its middle);
    only the observer reads it."""
    wheel_speed_new: Final[bool]
    """The wheel speed is a sample that arrived since the last loop; only the observer reads
    it."""

    # Final fields and an explicit __init__, not frozen=True: mypyc compiles this __init__
    # (a frozen dataclass's is generated at run time, 0.4-1.1 us a call); compiled, the
    # fields are read-only at run time too, and mypy holds them read-only everywhere.
    def __init__(self, wheel_speed_radps: float, motor_current_a: float, clamp_force_n: float,
                 motor_speed_radps: float, wheel_speed_age_s: float = 0.0,
                 wheel_speed_new: bool = True) -> None:
        self.wheel_speed_radps = wheel_speed_radps
        self.motor_current_a = motor_current_a
        self.clamp_force_n = clamp_force_n
        self.motor_speed_radps = motor_speed_radps
        self.wheel_speed_age_s = wheel_speed_age_s
        self.wheel_speed_new = wheel_speed_new


@dataclass(init=False, unsafe_hash=True, slots=True)
class WheelOutput:
    mode: Final[str]
    slip: Final[float]
    """Measured slip against the reference speed [-] (NaN without a reference speed): the
    observer's, while it is in use."""
    command: Final[WheelCommand]
    observed_radps: Final[float]
    """The wheel-speed observer's estimate the loop acted on [rad/s]; NaN: the sample itself
    (no observer, or a fresh sample)."""
    force_ceiling_n: Final[float]
    """The brake mode's clamp-force ceiling this loop [N]; inf: none (``max``)."""
    antiskid: Final[bool]
    """Under a ceiling, the anti-skid's command was the lower one: it held the wheel below the
    mode's force (False without a ceiling)."""

    # Final fields and a compiled __init__, as WheelSensors.
    def __init__(self, mode: str, slip: float, command: WheelCommand,
                 observed_radps: float = math.nan, force_ceiling_n: float = math.inf,
                 antiskid: bool = False) -> None:
        self.mode = mode
        self.slip = slip
        self.command = command
        self.observed_radps = observed_radps
        self.force_ceiling_n = force_ceiling_n
        self.antiskid = antiskid


class BrakePipeline:
    """Reference speed + per-wheel supervisor + per-wheel controller, one ``step`` per loop."""

    def __init__(self, model: NominalModel, config: PipelineConfig,
                 make_controller: Callable[[], WheelController], n_wheels: int,
                 tyre_laws: list[Callable[[float, float], float]] | None = None,
                 modes: ModeConfig | None = None) -> None:
        self.model = model
        self.config = config
        self.modes_config = modes if modes is not None else ModeConfig()
        """The brake modes' settings (``[modes]``; the defaults without it)."""
        self.make_controller = make_controller
        self.n_wheels = n_wheels
        self.lock_releases = [0] * n_wheels
        """Loops in which locked-wheel protection overrode the controller, per wheel."""
        self.tyre_laws = tyre_laws
        """Per wheel, the one tyre force [N] of slip [-] and ground speed [m/s] the observer
        predicts with; None: the bank of ``observer_c2_*`` shapes. The simulator gives the
        plant's true laws to measure the shapes' share."""
        self.rearm()

    def rearm(self) -> None:
        """A new landing: fresh controllers and reference speed, every wheel in STANDBY, as
        built; nothing estimated on the last runway carries over (the daemon calls it once the
        aircraft is in the air after a landing). ``lock_releases`` keeps counting."""
        n_wheels, config = self.n_wheels, self.config
        self.controllers = [self.make_controller() for _ in range(n_wheels)]
        self.reference = ReferenceSpeedEstimator(config.ground_speed_gain,
                                                 config.ground_speed_history_s)
        self.modes = [Mode.STANDBY] * n_wheels
        self._hold_force_n = [0.0] * n_wheels
        self._stepped = [False] * n_wheels
        """Whether wheel w's controller has run: from then on a re-entry may restart it."""
        self._released_s = [0.0] * n_wheels
        """How long wheel w has been out of BRAKING and LOW_SPEED [s]."""
        self._tracked_slip = [float("nan")] * n_wheels
        """The slip reference wheel w's controller returned last [-] (NaN: none yet)."""
        self.radius_ratio = [1.0] * n_wheels
        """Wheel w's calibrated rolling radius over the nominal one [-] (1 until calibrated)."""
        self._free_roll_s = [0.0] * n_wheels
        self._free_roll_speed_m = [0.0] * n_wheels
        """Integral of v_ref over wheel w's free-rolling samples [m] ..."""
        self._free_roll_wheel_m = [0.0] * n_wheels
        """... and of R_nom*omega over the same samples [m]."""
        cfg = self.config
        gains = ObserverGains(cfg.observer_noise_radps, cfg.observer_scale_walk_per_sqrt_s,
                              cfg.observer_history_s)
        laws = shape_laws(self.model, log_spaced(cfg.observer_c2_min, cfg.observer_c2_max,
                                                 cfg.observer_c2_count),
                          cfg.observer_decline,
                          (0.0, cfg.observer_c4) if cfg.observer_c4 > 0.0 else (0.0,))
        self.observers = [ObserverBank(self.model, gains, laws if self.tyre_laws is None
                                       else [self.tyre_laws[w]]) for w in range(n_wheels)] \
            if cfg.wheel_speed_observer else []
        """Per wheel, with ``wheel_speed_observer``."""
        self.governor = ModeGovernor(self.model, self.modes_config, n_wheels)
        """The brake mode's clamp-force ceilings (``service.core.brake_modes``)."""
        self._governed = [False] * n_wheels
        """Whether the mode's force loop commands wheel w, not its controller (``_governs``)."""
        self._bind_s = [0.0] * n_wheels
        """How long wheel w's controller has been held at the ceiling far below its slip
        reference [s]."""

    def set_gains(self, gains: object) -> None:
        """Give every wheel's controller new gains (its own ``Gains`` type); state is kept."""
        for c in self.controllers:
            c.gains = gains

    def step(self, wheels: Sequence[WheelSensors], accel_mps2: float, dt_s: float,
             brake_allowed: bool, ground_speed_mps: float | None = None,
             ground_speed_age_s: float = 0.0,
             wheel_ok: Sequence[bool] | None = None, gap_s: float = 0.0,
             brake_mode: BrakeMode = MAX_MODE, on_ground: bool = True,
             position_fix: tuple[float, float] | None = None) -> list[WheelOutput]:
        """One loop. ``wheel_ok[w]`` False: wheel w's inputs failed validation (FAULT).
        ``gap_s`` [s]: how much longer than ``dt_s`` it has been since the last loop (0: on
        time); a braking wheel's controller then re-enters (``WheelController.resume``).
        ``brake_mode``: the aircraft's brake mode (``max``: no ceiling, as without it);
        ``on_ground``: the autopilot's landed state (``rto`` disarms in the air);
        ``position_fix``: a new GNSS fix, (position [m past the runway threshold], its age
        [s]), for ``stop-at``."""
        cfg, model = self.config, self.model
        # The reference speed integrates the acceleration over the time that passed, a gap's
        # included: over one period after a 50 ms stall it was 0.4 m/s fast at 6 m/s, a slip
        # of 0.07 that the wheel did not have.
        v_ref = self.reference.step(accel_mps2, dt_s + gap_s, ground_speed_mps,
                                    ground_speed_age_s)
        release = WheelCommand(cfg.release_current_a, float("nan"))
        out: list[WheelOutput] = []
        # Only STANDBY and FAULT are reachable without a reference speed; NaN keeps the
        # comparisons below false there.
        ref_mps = v_ref if v_ref is not None else float("nan")
        ceilings = self.governor.step(brake_mode, v_ref, dt_s + gap_s,
                                      [s.clamp_force_n for s in wheels], brake_allowed,
                                      on_ground, position_fix,
                                      self._friction_decel_mps2()
                                      if brake_mode.kind == BrakeModeKind.STOP_AT else math.nan)
        braking = [False] * len(wheels)
        held = [False] * len(wheels)
        for w, sensors in enumerate(wheels):
            mode = self.modes[w]
            if wheel_ok is not None and not wheel_ok[w]:
                mode = Mode.FAULT
            elif not brake_allowed or v_ref is None:
                mode = Mode.STANDBY
                if v_ref is not None and cfg.radius_calibration_s > 0.0:
                    self._calibrate_radius(w, v_ref, sensors.wheel_speed_radps, dt_s)
            elif mode in (Mode.STANDBY, Mode.FAULT):
                mode = Mode.SPIN_UP
            # The wheel speed as the nominal radius would turn at the calibrated one's surface
            # speed: the controller's slip (eq. 2) is then the true rolling radius's.
            wheel_radps = sensors.wheel_speed_radps * self.radius_ratio[w]
            observed = math.nan
            if self.observers:
                observed = self._observe(w, wheel_radps, sensors, ref_mps, dt_s, gap_s)
                if not math.isnan(observed):
                    wheel_radps = observed
            lam = float("nan")
            if v_ref is not None and v_ref > 0.0:
                lam = slip(v_ref, wheel_radps, model.wheel_radius_m)
            if mode == Mode.SPIN_UP and (model.wheel_radius_m * wheel_radps
                                    >= cfg.spin_up_ratio * ref_mps):
                mode = Mode.BRAKING
                if self._released_s[w] > cfg.restart_after_release_s and self._stepped[w]:
                    self.controllers[w].restart()  # its pads have opened
            self._released_s[w] = 0.0 if mode in (Mode.BRAKING, Mode.LOW_SPEED) \
                else self._released_s[w] + dt_s
            if self._released_s[w] > 0.0:
                self._governed[w] = False  # a wheel brakes first under its controller
                self._bind_s[w] = 0.0
            if mode == Mode.BRAKING:
                # The force to hold below the cut-off is the recent average, not the force of
                # the last loop: a controller may be in a momentary release at the hand-over.
                k = min(dt_s / HOLD_FORCE_AVERAGE_S, 1.0)
                self._hold_force_n[w] += k * (max(sensors.clamp_force_n, 0.0)
                                              - self._hold_force_n[w])
            if mode == Mode.BRAKING and ref_mps < cfg.cutoff_speed_mps:
                mode = Mode.LOW_SPEED
            ceiling_n = ceilings[w]
            if mode == Mode.BRAKING and lam > self.lock_threshold(w):
                self.lock_releases[w] += 1
                cmd = release
                held[w] = True
            elif mode == Mode.BRAKING and self._governs(w, lam, ceiling_n):
                # The mode holds its force; the controller waits (as in LOW_SPEED).
                cmd = WheelCommand(self._mode_force_a(ceiling_n, sensors), self._tracked_slip[w])
            elif mode == Mode.BRAKING:
                if gap_s > 0.0 and self._stepped[w] and self.modes[w] == Mode.BRAKING:
                    self.controllers[w].resume(lam, gap_s)
                self._stepped[w] = True
                cmd = self.controllers[w].step(WheelInput(
                    aircraft_speed_mps=ref_mps, aircraft_accel_mps2=accel_mps2,
                    wheel_speed_radps=wheel_radps,
                    motor_current_a=sensors.motor_current_a,
                    clamp_force_n=sensors.clamp_force_n,
                    motor_speed_radps=sensors.motor_speed_radps,
                    force_ceiling_n=ceiling_n), dt_s)
                if not math.isnan(cmd.slip_reference):
                    self._tracked_slip[w] = cmd.slip_reference
                held[w] = not cmd.at_ceiling
                self._note_binding(w, lam, ceiling_n, cmd.at_ceiling, dt_s)
            elif mode == Mode.LOW_SPEED:
                # Below the cut-off the force of the last 0.2 s is held, under the mode's
                # ceiling (it may lower the force, never raise it above what was braked).
                hold_n = self._hold_force_n[w]
                held[w] = hold_n < CEILING_BOUND_FRACTION * ceiling_n
                target_n = min(hold_n, ceiling_n)
                cmd = WheelCommand(self._force_hold_a(target_n, sensors.clamp_force_n)
                                   if math.isinf(ceiling_n)
                                   else self._mode_force_a(target_n, sensors), float("nan"))
            else:
                cmd = release
            braking[w] = mode in (Mode.BRAKING, Mode.LOW_SPEED)
            self.modes[w] = mode
            out.append(WheelOutput(mode, lam, cmd, observed, ceiling_n,
                                   held[w] and not math.isinf(ceiling_n)))
        self.governor.note_antiskid(braking, held)
        return out

    def _friction_decel_mps2(self) -> float:
        """The deceleration the controllers' friction estimates give [m/s^2]: the sum of their
        peak tyre forces (state ``peak_friction_force_n``) over the mass; NaN while any has
        none it trusts (a baseline; before the estimate is excited: its prior)."""
        total_n = 0.0
        for c in self.controllers:
            state = c.state()
            force_n = state.get("peak_friction_force_n", math.nan)
            if not (math.isfinite(force_n) and force_n > 0.0
                    and state.get("estimate_trusted", 0.0) > 0.5):
                return math.nan
            total_n += force_n
        return total_n / self.model.mass_kg

    def _governs(self, w: int, slip: float, ceiling_n: float) -> bool:
        """Whether the brake mode's force loop commands braking wheel ``w`` this loop, not its
        controller. A wheel brakes first under its controller, capped at the ceiling; once the
        ceiling has held it ``antiskid_handback_s`` well below its slip reference
        (``_note_binding``), the mode commands, and the controller waits, until the slip
        reaches ``antiskid_handover_ratio`` of the reference it tracked, or the ceiling goes
        (``max``): then the controller restarts from what is measured, as after a release.
        Capped far below its reference for long, the slip loop passed only the downward
        spikes of its noisy command (the encoder's slip quantum, 0.23/v), and the force bled
        away (dry, ``decel:1.7``, below 24 m/s: a 0.5 m/s^2 stop)."""
        if not self._governed[w]:
            return False
        cfg = self.modes_config
        reference = self._tracked_slip[w]
        if math.isinf(ceiling_n) or not slip <= cfg.antiskid_handover_ratio * reference:
            self._governed[w] = False
            self._bind_s[w] = 0.0
            self.controllers[w].restart()
            return False
        return True

    def _note_binding(self, w: int, slip: float, ceiling_n: float, bound: bool,
                      dt_s: float) -> None:
        """After a controller's step: wheel ``w`` at the ceiling with its slip below
        ``antiskid_handback_ratio`` of its reference, ``antiskid_handback_s`` on end, passes to
        the mode's force loop (``_governs``)."""
        cfg = self.modes_config
        binding = bound and not math.isinf(ceiling_n) \
            and slip < cfg.antiskid_handback_ratio * self._tracked_slip[w]
        self._bind_s[w] = self._bind_s[w] + dt_s if binding else 0.0
        if self._bind_s[w] >= cfg.antiskid_handback_s:
            self._governed[w] = True

    def _mode_force_a(self, target_n: float, sensors: WheelSensors) -> float:
        """The current that holds a brake mode's force ``target_n`` [A]: the static current,
        ``force_gain_apn`` on the force error and ``force_damping_asprad`` on the motor speed,
        within the current limit, and never the EMA's RELEASE (a negative command), so that
        the force comes down at the ceiling's rate."""
        m, cfg = self.model, self.modes_config
        i = (target_n / m.stall_clamp_force_n * m.current_limit_a
             + cfg.force_gain_apn * (target_n - sensors.clamp_force_n)
             - cfg.force_damping_asprad * sensors.motor_speed_radps)
        return min(max(i, 0.0), m.current_limit_a)

    def _observe(self, w: int, wheel_radps: float, sensors: WheelSensors, v_ref_mps: float,
                 dt_s: float, gap_s: float) -> float:
        """Wheel ``w``'s speed for this loop from its observer [rad/s]: its estimate now; or
        NaN, meaning the sample itself, when it is new and no older than a loop and a half
        (the CAN wheel speed at the control rate, on time), and then the observer stops, so
        that it changes nothing and costs nothing on such a path and starts afresh from the
        next late one."""
        observer = self.observers[w]
        fresh_sample = sensors.wheel_speed_new and sensors.wheel_speed_age_s <= 1.5 * dt_s
        if fresh_sample or math.isnan(v_ref_mps) or v_ref_mps <= 0.0:
            observer.reset()
            return math.nan
        sample = wheel_radps if sensors.wheel_speed_new else math.nan
        return observer.step(dt_s + gap_s, sensors.clamp_force_n, v_ref_mps, sample,
                             sensors.wheel_speed_age_s)

    def _calibrate_radius(self, w: int, v_ref_mps: float, wheel_speed_radps: float,
                          dt_s: float) -> None:
        """One STANDBY loop of wheel ``w``'s rolling-radius calibration: a free-rolling sample
        adds to both integrals, and once ``radius_calibration_s`` of them are in, their ratio
        (a ratio of sums: the encoder's quantisation and the reference's noise average out)
        is ``radius_ratio[w]`` if it lies within ``radius_error_max`` of 1."""
        cfg = self.config
        if v_ref_mps <= cfg.cutoff_speed_mps:
            return
        wheel_mps = self.model.wheel_radius_m * wheel_speed_radps
        if not abs(wheel_mps / v_ref_mps - 1.0) < cfg.radius_error_max:
            return  # not rolling free: in the air, spinning up, a sensor fault, or NaN
        self._free_roll_s[w] += dt_s
        self._free_roll_speed_m[w] += v_ref_mps * dt_s
        self._free_roll_wheel_m[w] += wheel_mps * dt_s
        if self._free_roll_s[w] >= cfg.radius_calibration_s:
            ratio = self._free_roll_speed_m[w] / self._free_roll_wheel_m[w]
            self.radius_ratio[w] = ratio if abs(ratio - 1.0) < cfg.radius_error_max else 1.0

    def lock_threshold(self, wheel: int) -> float:
        """Slip above which locked-wheel protection releases ``wheel`` [-]:
        ``lock_protection_ratio`` times the slip reference its controller tracked last, within
        [``lock_protection_slip``, ``lock_protection_slip_max``] (the floor until it has
        tracked one). A surface whose peak lies at 0.45 is braked at its peak, and a wheel far
        past a low peak is still released early."""
        cfg = self.config
        tracked = self._tracked_slip[wheel]
        if math.isnan(tracked):
            return cfg.lock_protection_slip
        return min(cfg.lock_protection_slip_max,
                   max(cfg.lock_protection_slip, cfg.lock_protection_ratio * tracked))

    def _force_hold_a(self, target_n: float, measured_n: float) -> float:
        """Static torque balance K_T i = a P/eta as feed-forward, plus a proportional term."""
        m = self.model
        i = (target_n / m.stall_clamp_force_n * m.current_limit_a
             + self.config.force_hold_gain_apn * (target_n - measured_n))
        return min(max(i, -m.current_limit_a), m.current_limit_a)
