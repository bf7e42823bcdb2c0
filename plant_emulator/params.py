"""Physical parameters of the landing gear, as frozen dataclasses with units in every name.

Every numeric value is finite and >= 0; a class's ``POSITIVE`` names are > 0 and its
``FRACTIONS`` are <= 1 (``plant_emulator.scenario`` checks them when it loads a scenario).

The classes carry no default values: every value lives once, in ``configs/scenarios/``
(``_common.toml`` and the scenario files), beside a comment that says where it comes from (the
paper's Table 1, a published figure it names, or a documented departure; docs/plant.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class AircraftParams:
    """Rigid aircraft, longitudinal motion only."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset({
        "braked_load_fraction", "braked_wheels", "mass_kg"})
    FRACTIONS: ClassVar[frozenset[str]] = frozenset({"braked_load_fraction"})

    mass_kg: float
    """Landing mass [kg] (paper Table 1: 5000 kg)."""
    braked_wheels: int
    """Number of braked main wheels, each with its own EMA and controller (paper: n = 2)."""
    braked_load_fraction: float
    """Share of the on-ground weight carried by the braked wheels together [-]; the rest is on
    unbraked wheels (nose gear). The paper's loading, F_z = m*g/4 per braked wheel, is 0.5."""
    wing_area_m2: float
    """Reference area for lift and drag [m^2]."""
    air_density_kgpm3: float
    """Air density [kg/m^3]."""
    lift_coefficient: float
    """Ground-roll lift coefficient with lift dumpers retracted [-]."""
    lift_coefficient_dumped: float
    """Lift coefficient once the lift dumpers are deployed [-]."""
    lift_dumper_delay_s: float
    """Time after touchdown at which lift dumpers deploy [s] (no dumpers: set both lift
    coefficients equal)."""
    drag_coefficient: float
    """Ground-roll drag coefficient [-]."""
    rolling_resistance: float
    """Rolling-resistance coefficient of the unbraked wheels [-] (about 0.02 on asphalt)."""

    def lift_n(self, speed_mps: float, t_s: float) -> float:
        """Aerodynamic lift [N] at airspeed ``speed_mps`` (ground speed plus headwind),
        ``t_s`` after touchdown."""
        cl = self.lift_coefficient
        if t_s >= self.lift_dumper_delay_s:
            cl = self.lift_coefficient_dumped
        return 0.5 * self.air_density_kgpm3 * self.wing_area_m2 * cl * speed_mps * speed_mps

    def drag_n(self, speed_mps: float) -> float:
        """Aerodynamic drag [N] at airspeed ``speed_mps``, against the aircraft's motion
        through the air (negative, a push, when a tailwind outruns it)."""
        return (0.5 * self.air_density_kgpm3 * self.wing_area_m2 * self.drag_coefficient
                * speed_mps * abs(speed_mps))


@dataclass(frozen=True, slots=True)
class WheelParams:
    """One braked main wheel and its tyre."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset({"inertia_kgm2", "radius_m"})

    radius_m: float
    """Effective rolling radius R [m] (paper Table 1)."""
    inertia_kgm2: float
    """Wheel moment of inertia J_w [kg m^2] (paper Table 1)."""
    axle_friction_nmps: float
    """Axle viscous friction B_w [N m s/rad] (paper Table 1)."""


@dataclass(frozen=True, slots=True)
class EmaParams:
    """Electro-mechanical actuator: motor -> gear -> ball screw -> pads -> disc stack.

    Departures from the paper's Table 1 (its sizing cannot stop the aircraft; see
    ``docs/plant.md`` section 2) are ``gear_ratio``, ``gear_efficiency``,
    ``torque_per_force_m`` and ``current_limit_a``.
    """

    POSITIVE: ClassVar[frozenset[str]] = frozenset({
        "current_limit_a", "disc_stiffness_npm", "gear_efficiency", "gear_ratio",
        "rotor_inertia_kgm2", "screw_lead_m", "torque_constant_nmpa", "torque_per_force_m"})
    FRACTIONS: ClassVar[frozenset[str]] = frozenset({"gear_efficiency"})

    torque_constant_nmpa: float
    """Motor torque constant K_T [N m/A] (paper Table 1)."""
    rotor_inertia_kgm2: float
    """Motor + gear inertia J at the motor shaft [kg m^2] (paper Table 1)."""
    viscous_damping_nmps: float
    """Motor viscous damping B_v [N m s/rad] (paper Table 1)."""
    current_limit_a: float
    """Motor current limit [A], symmetric (departure: the paper gives none)."""
    electrical_time_constant_s: float
    """Current-loop time constant [s]; 0 means the drive tracks the current command at once."""
    gear_ratio: float
    """Motor turns per ball-screw turn N_g [-] (departure: the paper has none, i.e. 1)."""
    gear_efficiency: float
    """Gear + screw efficiency eta [-] (departure: the paper has none, i.e. 1)."""
    screw_lead_m: float
    """Ball-screw lead L0 [m per screw turn] (paper Table 1)."""
    disc_stiffness_npm: float
    """Disc-stack stiffness c_b [N/m] (paper Table 1)."""
    pad_clearance_m: float
    """Running clearance between pads and disc at full release [m]."""
    torque_per_force_m: float
    """Brake torque per clamp force K_b [N m/N] (departure: paper 3.7e-4 is inconsistent).
    Multi-disc: pad friction 0.35 x 4 faces x 0.12 m mean radius."""

    @property
    def screw_travel_per_motor_rad_m(self) -> float:
        """Ball-screw travel per radian of motor rotation, L0/(2*pi*N_g) [m/rad]."""
        return self.screw_lead_m / (2.0 * math.pi * self.gear_ratio)

    @property
    def stall_clamp_force_n(self) -> float:
        """Clamp force at which the motor at its current limit stalls [N]:
        K_T*i_max = L0*P_A/(2*pi*N_g*eta)."""
        return (self.torque_constant_nmpa * self.current_limit_a * self.gear_efficiency
                / self.screw_travel_per_motor_rad_m)


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Sensor models; all noise is drawn from the run's seeded generator."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset({
        "encoder_counts_per_rev", "ground_speed_rate_hz", "wheel_speed_rate_hz",
        "accel_rate_hz"})
    SOURCES: ClassVar[tuple[str, ...]] = ("mavlink", "can")
    """The values of ``wheel_speed_source``."""
    ANY_SIGN: ClassVar[frozenset[str]] = frozenset({"autopilot_clock_drift_ppm"})
    """Numbers that may be negative (checked finite only)."""
    MAVLINK_LATENCIES: ClassVar[tuple[str, ...]] = ("ground_speed_latency_s",
                                                    "accel_latency_s")
    """The latencies of the streams that always cross the MAVLink link (the wheel speed's too,
    with ``wheel_speed_source = "mavlink"``)."""

    encoder_counts_per_rev: int
    """Wheel-speed encoder resolution [counts/rev]."""
    ground_speed_rate_hz: float
    """Ground-speed update rate, as from GNSS over MAVLink [Hz]."""
    ground_speed_latency_s: float
    """Ground-speed latency [s]."""
    ground_speed_noise_mps: float
    """Ground-speed noise, standard deviation [m/s]."""
    accel_noise_mps2: float
    """Longitudinal accelerometer noise, standard deviation [m/s^2]."""
    current_noise_a: float
    """EMA motor-current sensor noise, standard deviation [A]."""
    clamp_force_noise_n: float
    """EMA clamp-force sensor noise, standard deviation [N]."""
    motor_speed_noise_radps: float
    """EMA motor-speed sensor noise, standard deviation [rad/s]."""
    # The sensor paths (docs/simulator.md "Sensor paths"). Optional keys, each defaulting to
    # the model they were added to: every stream at the control rate, on time.
    wheel_speed_source: str = "mavlink"
    """Where the service reads wheel speed: ``mavlink`` (WHEEL_DISTANCE from the autopilot,
    at the ``wheel_speed_*`` rate, latency and jitter) or ``can`` (EMA_STATUS_WHEEL from the
    EMA board, at the EMA status' rate, latency and jitter)."""
    wheel_speed_rate_hz: float | None = None
    """WHEEL_DISTANCE rate the autopilot can deliver [Hz]; None: every control tick."""
    wheel_speed_latency_s: float = 0.0
    """WHEEL_DISTANCE latency, measurement to arrival [s]."""
    wheel_speed_jitter_s: float = 0.0
    """WHEEL_DISTANCE delivery jitter: each message a further uniform 0..jitter later, in
    order [s]."""
    position_noise_m: float = 1.0
    """The GNSS position's noise along the runway, standard deviation [m] (optional; a
    standalone receiver's; it comes in the ground speed's message, GLOBAL_POSITION_INT, at its
    rate and latency)."""
    ground_speed_jitter_s: float = 0.0
    """Ground-speed delivery jitter [s], as ``wheel_speed_jitter_s``."""
    accel_rate_hz: float | None = None
    """Acceleration (HIGHRES_IMU) rate the autopilot can deliver [Hz]; None: every tick."""
    accel_latency_s: float = 0.0
    """Acceleration latency [s]."""
    accel_jitter_s: float = 0.0
    """Acceleration delivery jitter [s]."""
    ema_status_latency_s: float = 0.0
    """EMA status latency, measurement to arrival [s]; its rate is the control rate."""
    ema_status_jitter_s: float = 0.0
    """EMA status delivery jitter [s]."""
    link_latency_s: float = 0.0
    """One-way latency of the autopilot's MAVLink link [s], the same both ways. Each MAVLink
    stream's ``*_latency_s`` is the autopilot's processing delay plus this, so it is at least
    this; MAVLink TIMESYNC crosses it twice (docs/simulator.md "Sensor paths")."""
    link_jitter_s: float = 0.0
    """Each TIMESYNC leg a further uniform 0..jitter later [s] (a stream's own
    ``*_jitter_s`` is its jitter)."""
    autopilot_clock_offset_s: float = 0.0
    """The autopilot's clock when the emulator starts [s]: its time since boot."""
    autopilot_clock_drift_ppm: float = 0.0
    """How much faster the autopilot's clock runs than the companion computer's [ppm]; may
    be negative."""


@dataclass(frozen=True, slots=True)
class FrictionPatch:
    """A stretch of runway with one friction law, from ``start_m`` to the next patch."""

    start_m: float
    """Distance from the touchdown point where the patch begins [m]."""
    surface: str
    """Surface name (a row of the surface table, e.g. 'dry-asphalt'), for reports."""
    model: str
    """Friction model name in the registry ('burckhardt')."""
    coefficients: tuple[float, ...]
    """Model coefficients; Burckhardt: (c1, c2, c3, c4 [s/m])."""


@dataclass(frozen=True, slots=True)
class Runway:
    """The runway as a sequence of patches; each braked wheel has its own sequence (mu-split)."""

    patches_by_wheel: tuple[tuple[FrictionPatch, ...], ...]


@dataclass(frozen=True, slots=True)
class InitialConditions:
    """Where the landing starts."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset({"speed_mps"})
    FRACTIONS: ClassVar[frozenset[str]] = frozenset({"wheel_slip"})

    speed_mps: float
    """Aircraft ground speed at touchdown [m/s] (paper: 87 m/s)."""
    wheel_slip: float | None
    """Initial slip of every braked wheel [-]; None means the wheels are at rest (spin-up)."""
    brake_onset_s: float
    """Time after touchdown at which braking is allowed to start [s]."""
    touchdown_position_m: float = 0.0
    """Where the touchdown point lies past the runway threshold [m] (optional; runway
    patches' ``start_m`` stay measured from the touchdown point)."""


@dataclass(frozen=True, slots=True)
class DisturbanceParams:
    """Bounded disturbances of the paper's Assumption 1, as sinusoids (eq. (1): Delta_1, 2)."""

    clamp_force_rate_amplitude_nps: float
    """Amplitude of D1, added to the clamp-force rate [N/s]."""
    clamp_force_rate_frequency_hz: float
    """Frequency of D1 [Hz]."""
    motor_accel_amplitude_radps2: float
    """Amplitude of D2, added to the motor acceleration [rad/s^2]."""
    motor_accel_frequency_hz: float
    """Frequency of D2 [Hz]."""


@dataclass(frozen=True, slots=True)
class PlantParams:
    aircraft: AircraftParams
    wheel: WheelParams
    ema: EmaParams
    sensors: SensorParams
    runway: Runway
    initial: InitialConditions
    disturbance: DisturbanceParams
    plant_rate_hz: float
    """Fixed integration rate of the plant [Hz]; the controller rate must divide it."""
    headwind_mps: float = 0.0
    """Steady wind along the runway [m/s], positive against the landing direction (a
    headwind), negative a tailwind: lift and drag act on airspeed = ground speed + headwind.
    The scenario's optional top-level ``headwind_mps`` key; 0, the default, is still air."""

    def static_load_per_braked_wheel_n(self) -> float:
        """Vertical load on each braked wheel with no lift [N]."""
        a = self.aircraft
        return a.mass_kg * GRAVITY_MPS2 * a.braked_load_fraction / a.braked_wheels
