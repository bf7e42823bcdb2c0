"""The one controller interface: a pure per-wheel object, ``step(inp, dt_s) -> WheelCommand``.

A controller reads no clock and does no I/O. The lockstep simulator, the emulator loop and the
daemon on the aircraft all call the same object. One instance controls one braked wheel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final, Protocol

from protocols.errors import ConfigError


@dataclass(frozen=True, slots=True)
class NominalModel:
    """What a controller may know of the plant: geometry and the EMA, never the friction.

    Built from a scenario's plant parameters in the simulator, and from ``configs/service.toml``
    on the aircraft.
    """

    mass_kg: float
    braked_wheels: int
    wheel_radius_m: float
    wheel_inertia_kgm2: float
    axle_friction_nmps: float
    torque_per_force_m: float
    """K_b [N m/N]."""
    torque_constant_nmpa: float
    rotor_inertia_kgm2: float
    viscous_damping_nmps: float
    screw_lead_m: float
    """L0 [m per screw turn]."""
    gear_ratio: float
    """N_g, motor turns per screw turn [-]."""
    gear_efficiency: float
    disc_stiffness_npm: float
    current_limit_a: float

    @property
    def screw_travel_per_motor_rad_m(self) -> float:
        """L0/(2*pi*N_g) [m/rad]."""
        return self.screw_lead_m / (2.0 * math.pi * self.gear_ratio)

    @property
    def stall_clamp_force_n(self) -> float:
        """Clamp force at which the motor at its current limit stalls [N]."""
        return (self.torque_constant_nmpa * self.current_limit_a * self.gear_efficiency
                / self.screw_travel_per_motor_rad_m)

    # The paper's eq. (4) constants. K1 depends on speed, so it is a method.
    def k1(self, speed_mps: float) -> float:
        """K1 = R*K_b/(v*J_w) [1/(N s)], eq. (4)."""
        return self.wheel_radius_m * self.torque_per_force_m / (speed_mps * self.wheel_inertia_kgm2)

    @property
    def k2(self) -> float:
        """K2 = c_b*L0/(2*pi*N_g) [N/rad], eq. (4)."""
        return self.disc_stiffness_npm * self.screw_travel_per_motor_rad_m

    @property
    def k3(self) -> float:
        """K3 = K_T/J [rad/(s^2 A)], eq. (4)."""
        return self.torque_constant_nmpa / self.rotor_inertia_kgm2

    @property
    def k4(self) -> float:
        """K4 = L0/(2*pi*N_g*eta*J) [rad/(s^2 N)], eq. (4)."""
        return self.screw_travel_per_motor_rad_m / (self.gear_efficiency * self.rotor_inertia_kgm2)

    @property
    def k5(self) -> float:
        """K5 = B_v/J [1/s], eq. (4)."""
        return self.viscous_damping_nmps / self.rotor_inertia_kgm2


@dataclass(init=False, unsafe_hash=True, slots=True)
class WheelInput:
    """Everything a wheel controller sees in one loop, already validated by the caller."""

    aircraft_speed_mps: Final[float]
    """Reference (aircraft) ground speed estimate [m/s]."""
    aircraft_accel_mps2: Final[float]
    """Longitudinal acceleration, positive forward [m/s^2]."""
    wheel_speed_radps: Final[float]
    """This wheel's angular speed [rad/s]."""
    motor_current_a: Final[float]
    """EMA motor current [A]."""
    clamp_force_n: Final[float]
    """EMA clamp force, the paper's 'pressure' P_A [N]."""
    motor_speed_radps: Final[float]
    """EMA motor speed [rad/s]."""
    force_ceiling_n: Final[float]
    """The brake mode's clamp-force ceiling [N] (``service.core.brake_modes``; inf: none, the
    ``max`` mode). A controller applies no more than it, as it applies no more than the EMA's
    stall force, and releases below it whenever its slip loop asks less."""

    # Final fields and an explicit __init__, not frozen=True: mypyc compiles this __init__
    # (a frozen dataclass's is generated at run time, 0.4-1.1 us a call); compiled, the
    # fields are read-only at run time too, and mypy holds them read-only everywhere.
    def __init__(self, aircraft_speed_mps: float, aircraft_accel_mps2: float,
                 wheel_speed_radps: float, motor_current_a: float, clamp_force_n: float,
                 motor_speed_radps: float, force_ceiling_n: float = math.inf) -> None:
        self.aircraft_speed_mps = aircraft_speed_mps
        self.aircraft_accel_mps2 = aircraft_accel_mps2
        self.wheel_speed_radps = wheel_speed_radps
        self.motor_current_a = motor_current_a
        self.clamp_force_n = clamp_force_n
        self.motor_speed_radps = motor_speed_radps
        self.force_ceiling_n = force_ceiling_n


@dataclass(init=False, unsafe_hash=True, slots=True)
class WheelCommand:
    current_a: Final[float]
    """Motor-current command [A], within the EMA current limit."""
    slip_reference: Final[float]
    """The slip the controller is tracking this loop [-] (for logging)."""
    at_ceiling: Final[bool]
    """The brake mode's force ceiling (``WheelInput.force_ceiling_n``) limits this command:
    the slip loop asked more."""

    # Final fields and a compiled __init__, as WheelInput.
    def __init__(self, current_a: float, slip_reference: float,
                 at_ceiling: bool = False) -> None:
        self.current_a = current_a
        self.slip_reference = slip_reference
        self.at_ceiling = at_ceiling


class WheelController(Protocol):
    """A per-wheel slip controller. Implementations register in ``service.core.controllers``.

    ``gains`` is the controller's ``Gains`` instance; assigning a new one retunes it live
    (the MAVLink parameter protocol does). A class may name ``CONSTRUCTION_GAINS`` that only
    take effect at construction; those are not offered for live tuning.
    """

    gains: Any

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        """Advance the controller by ``dt_s`` seconds and return the command for this loop."""
        ...

    def state(self) -> dict[str, float]:
        """Internal state for logging: estimates, integrators, excitation; flat, float values."""
        ...

    def restart(self) -> None:
        """Braking resumes after a release (the wheel was in FAULT or STANDBY, and its pads
        opened): restart the tracking loop from the pads open, keeping what was learned about
        the runway. The pipeline calls it on a re-entry after more than
        ``restart_after_release_s`` out of BRAKING, never before the first step."""
        ...

    def resume(self, slip: float, gap_s: float) -> None:
        """The loop ran again after ``gap_s`` [s] without a step, beyond its period (the
        service stalled) while the wheel stayed in BRAKING; ``slip`` [-] is the one measured
        now. Re-enter from what is measured, not from the state held before the gap. The
        pipeline calls it before the step that follows the gap."""
        ...


def slip(speed_mps: float, wheel_speed_radps: float, radius_m: float) -> float:
    """Wheel slip lambda = (v - R*omega)/v, eq. (2). The caller keeps v above the cut-off."""
    return (speed_mps - radius_m * wheel_speed_radps) / speed_mps


@dataclass(frozen=True, slots=True)
class SlipReference:
    """``fixed:VALUE`` (track a constant slip) or ``auto`` (track the estimated optimum)."""

    mode: str
    value: float = math.nan

    @classmethod
    def parse(cls, text: str) -> SlipReference:
        text = text.strip()
        if text == "auto":
            return cls("auto")
        if text.startswith("fixed:"):
            try:
                value = float(text.removeprefix("fixed:"))
            except ValueError:
                raise ConfigError(f"slip reference {text!r}: VALUE must be a number") from None
            if not 0.0 < value < 0.5:
                raise ConfigError(f"slip reference {text!r}: VALUE must lie in (0, 0.5)")
            return cls("fixed", value)
        raise ConfigError(f"slip reference {text!r}: expected 'fixed:VALUE' or 'auto'")

    def __str__(self) -> str:
        return "auto" if self.mode == "auto" else f"fixed:{self.value:g}"
