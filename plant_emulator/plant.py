"""The landing-gear plant: aircraft, braked wheels, EMAs and runway, stepped at a fixed rate.

Pure computation, no I/O and no clock: ``Plant.step(currents_a, dt_s)`` advances explicit state.
The state is plain floats in lists (not numpy) because a step touches a handful of scalars and
CPython's float arithmetic beats numpy's per-call overhead by far at this size.

Equations (derived in ``docs/plant.md`` section 1; the paper's eq. (1) is the slip form):

    m v'           = -sum_w mu_w F_z - D(v + v_w) - F_roll           aircraft, headwind v_w
    J_w omega_w'   = mu_w F_z R - K_b P_A sgn(omega) - B_w omega      wheel w
    J omega_m'     = K_T i - B_v omega_m - a P_A / eta + J D2(t)      EMA motor, a = L0/(2 pi N_g)
    theta_m'       = omega_m,   P_A = max(0, c_b (a theta_m - clearance) + D1 integral)

Integration: the wheel is stiff at low speed (d(omega')/d(omega) ~ -mu' F_z R^2 / (J_w v), about
-7000 1/s at 5 m/s on dry), so it takes a linearly implicit Euler step; the rest is explicit
(semi-implicit Euler for the motor). Energies are accumulated from powers with the trapezoid
rule, independently of the update formulas, so the energy balance is a real check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant_emulator.friction import FrictionLaw, make_law
from plant_emulator.params import GRAVITY_MPS2, FrictionPatch, PlantParams

SLIP_SPEED_FLOOR_MPS = 0.5
"""Below this ground speed the slip denominator is held, so the model stays finite to a stop."""
RETRACT_HOLD_CURRENT_A = -1.0
"""Current the EMA's RELEASE mode applies once the screw is on its retract stop [A]."""


@dataclass(slots=True)
class Energies:
    """Accumulated work [J] since touchdown, each from its own power, for the balance test."""

    brake_j: float = 0.0
    """Dissipated in the brake discs: integral of K_b P_A |omega|."""
    tyre_slip_j: float = 0.0
    """Dissipated in the tyre contact: integral of mu F_z (v - R omega)."""
    axle_j: float = 0.0
    """Axle friction: integral of B_w omega^2."""
    drag_j: float = 0.0
    """Aerodynamic drag: integral of D v."""
    rolling_j: float = 0.0
    """Rolling resistance of the unbraked wheels: integral of F_roll v."""

    def total_j(self) -> float:
        return self.brake_j + self.tyre_slip_j + self.axle_j + self.drag_j + self.rolling_j


class RunwayTrack:
    """The friction law under one wheel as a function of distance along the runway."""

    def __init__(self, patches: tuple[FrictionPatch, ...]) -> None:
        ordered = sorted(patches, key=lambda p: p.start_m)
        self.starts_m = [p.start_m for p in ordered]
        self.patches = ordered
        self.laws: list[FrictionLaw] = [make_law(p.model, p.coefficients) for p in ordered]
        self._last = 0

    def index_at(self, position_m: float) -> int:
        """Index of the patch at ``position_m``; fast when called with growing positions."""
        i = self._last
        if position_m < self.starts_m[i]:
            i = 0
        while i + 1 < len(self.starts_m) and position_m >= self.starts_m[i + 1]:
            i += 1
        self._last = i
        return i

    def law_at(self, position_m: float) -> FrictionLaw:
        return self.laws[self.index_at(position_m)]


class Plant:
    """The whole landing gear. Attributes are the state; read them, don't write them."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        a, w, e = params.aircraft, params.wheel, params.ema
        dist = params.disturbance
        # The parameters a step reads, as plain attributes: the parameter classes are not
        # compiled (mypyc cannot compile their ClassVar fields), and reading them from compiled
        # code costs a generic attribute lookup each. Lift and drag are v^2 times these
        # coefficients, computed by AircraftParams itself at 1 m/s (exact: x*1.0 == x).
        self._mass_kg = a.mass_kg
        self._braked_load_fraction = a.braked_load_fraction
        self._braked_wheels = a.braked_wheels
        self._rolling_resistance = a.rolling_resistance
        self._drag_n_per_v2 = a.drag_n(1.0)
        self._lift_n_per_v2 = a.lift_n(1.0, -math.inf)          # lift dumpers retracted
        self._lift_dumped_n_per_v2 = a.lift_n(1.0, math.inf)    # deployed
        self._lift_dumper_delay_s = a.lift_dumper_delay_s
        self._headwind_mps = params.headwind_mps
        self._radius_m = w.radius_m
        self._wheel_inertia_kgm2 = w.inertia_kgm2
        self._axle_friction_nmps = w.axle_friction_nmps
        self._kb = e.torque_per_force_m
        self._kt = e.torque_constant_nmpa
        self._rotor_inertia_kgm2 = e.rotor_inertia_kgm2
        self._viscous_damping_nmps = e.viscous_damping_nmps
        self._gear_efficiency = e.gear_efficiency
        self._tau_e_s = e.electrical_time_constant_s
        self._pad_clearance_m = e.pad_clearance_m
        self._disc_stiffness_npm = e.disc_stiffness_npm
        self._d1_amplitude_nps = dist.clamp_force_rate_amplitude_nps
        self._d1_frequency_hz = dist.clamp_force_rate_frequency_hz
        self._d2_amplitude_radps2 = dist.motor_accel_amplitude_radps2
        self._d2_frequency_hz = dist.motor_accel_frequency_hz
        self.n_wheels = a.braked_wheels
        self.tracks = [RunwayTrack(p) for p in params.runway.patches_by_wheel]
        self.t_s = 0.0
        self.position_m = 0.0
        self.speed_mps = params.initial.speed_mps
        slip0 = params.initial.wheel_slip
        omega0 = 0.0 if slip0 is None else self.speed_mps * (1.0 - slip0) / w.radius_m
        self.wheel_speed_radps = [omega0] * self.n_wheels
        self.wheel_angle_rad = [0.0] * self.n_wheels
        self.motor_angle_rad = [0.0] * self.n_wheels
        self.motor_speed_radps = [0.0] * self.n_wheels
        self.motor_current_a = [0.0] * self.n_wheels
        self.disturbance_force_n = [0.0] * self.n_wheels
        self.clamp_force_n = [0.0] * self.n_wheels
        self.mu = [0.0] * self.n_wheels
        self.slip = [self._slip(omega0)] * self.n_wheels
        self.load_per_wheel_n = self._load_n()
        self.accel_mps2 = 0.0
        self.energies = Energies()
        self._travel_m_per_rad = e.screw_travel_per_motor_rad_m
        self.current_limit_a = e.current_limit_a
        """The EMA current limit in force [A]; a fault injector may lower it mid-landing."""

    # --- helpers -----------------------------------------------------------------------------
    def _slip(self, omega: float) -> float:
        v = self.speed_mps
        return (v - self.params.wheel.radius_m * omega) / max(v, SLIP_SPEED_FLOOR_MPS)

    def _lift_n(self, speed_mps: float, t_s: float) -> float:
        """``AircraftParams.lift_n`` at ground speed ``speed_mps`` plus the headwind, from the
        coefficients taken in ``__init__`` [N]."""
        k = self._lift_dumped_n_per_v2 if t_s >= self._lift_dumper_delay_s \
            else self._lift_n_per_v2
        airspeed = speed_mps + self._headwind_mps
        return k * airspeed * airspeed

    def _load_n(self) -> float:
        weight = self._mass_kg * GRAVITY_MPS2 - self._lift_n(self.speed_mps, self.t_s)
        return max(weight, 0.0) * self._braked_load_fraction / self._braked_wheels

    def kinetic_energy_j(self) -> float:
        """Aircraft translation plus braked-wheel rotation [J]."""
        ke = 0.5 * self.params.aircraft.mass_kg * self.speed_mps ** 2
        return ke + sum(0.5 * self.params.wheel.inertia_kgm2 * w * w
                        for w in self.wheel_speed_radps)

    def release_current_a(self, wheel: int) -> float:
        """What the EMA's own RELEASE mode drives: full reverse current while the pads press,
        then a small current holding the screw on its retract stop [A]."""
        if self.clamp_force_n[wheel] > 0.0 or self.motor_angle_rad[wheel] > 0.0:
            return -self.current_limit_a
        return RETRACT_HOLD_CURRENT_A

    def friction_law(self, wheel: int) -> FrictionLaw:
        """The law under ``wheel`` at the aircraft's current position."""
        return self.tracks[wheel].law_at(self.position_m)

    # --- dynamics ----------------------------------------------------------------------------
    def _powers(self, drag_n: float, rolling_n: float) -> tuple[float, float, float, float, float]:
        """Instantaneous dissipation [W]: brake, tyre slip, axle, drag, rolling."""
        v = self.speed_mps
        r = self._radius_m
        kb = self._kb
        bw = self._axle_friction_nmps
        load = self.load_per_wheel_n
        brake = tyre = axle = 0.0
        for w in range(self.n_wheels):
            o = self.wheel_speed_radps[w]
            brake += kb * self.clamp_force_n[w] * abs(o)
            tyre += self.mu[w] * load * (v - r * o)
            axle += bw * o * o
        return brake, tyre, axle, drag_n * v, rolling_n * v

    def step(self, current_cmd_a: list[float], dt_s: float) -> None:
        """Advance by ``dt_s`` with the motor-current commands held (zero-order hold)."""
        v = self.speed_mps
        r, jw, bw = self._radius_m, self._wheel_inertia_kgm2, self._axle_friction_nmps
        kb = self._kb
        load = self.load_per_wheel_n
        airspeed = v + self._headwind_mps
        drag = self._drag_n_per_v2 * airspeed * abs(airspeed)
        unbraked_load = max(self._mass_kg * GRAVITY_MPS2 - self._lift_n(v, self.t_s), 0.0) * (
            1.0 - self._braked_load_fraction)
        rolling = self._rolling_resistance * unbraked_load if v > 0.0 else 0.0
        p_before = self._powers(drag, rolling)

        vden = max(v, SLIP_SPEED_FLOOR_MPS)
        travel = self._travel_m_per_rad
        limit = self.current_limit_a
        kt, jm, bv, eta = (self._kt, self._rotor_inertia_kgm2, self._viscous_damping_nmps,
                           self._gear_efficiency)
        d1 = self._d1_amplitude_nps * math.sin(2.0 * math.pi * self._d1_frequency_hz * self.t_s)
        d2 = self._d2_amplitude_radps2 * math.sin(
            2.0 * math.pi * self._d2_frequency_hz * self.t_s)
        tau_e = self._tau_e_s
        friction_force = 0.0
        for w in range(self.n_wheels):
            # EMA: current loop, then motor and screw (semi-implicit Euler).
            i_cmd = min(max(current_cmd_a[w], -limit), limit)
            if tau_e > 0.0:
                i = (self.motor_current_a[w] + dt_s / tau_e * i_cmd) / (1.0 + dt_s / tau_e)
            else:
                i = i_cmd
            self.motor_current_a[w] = i
            om = self.motor_speed_radps[w]
            om += dt_s * ((kt * i - bv * om - travel * self.clamp_force_n[w] / eta) / jm + d2)
            th = self.motor_angle_rad[w] + dt_s * om
            if th < 0.0:  # retract end stop
                th = 0.0
                om = max(om, 0.0)
            self.motor_speed_radps[w] = om
            self.motor_angle_rad[w] = th
            self.disturbance_force_n[w] += dt_s * d1
            gap = travel * th - self._pad_clearance_m
            clamp = self._disc_stiffness_npm * gap + self.disturbance_force_n[w] if gap > 0.0 \
                else 0.0
            clamp = max(clamp, 0.0)
            self.clamp_force_n[w] = clamp

            # Wheel: linearly implicit Euler on omega (stiff at low speed).
            omega = self.wheel_speed_radps[w]
            track = self.tracks[w]
            law = track.law_at(self.position_m)
            mu, dmu = law.mu_and_slope((v - r * omega) / vden, v)
            drive_torque = mu * load * r - bw * omega
            brake_torque = kb * clamp
            if omega <= 0.0 and drive_torque <= brake_torque:
                omega_next = 0.0  # a locked wheel stays locked while the brake holds it
            else:
                f = (drive_torque - brake_torque) / jw
                dfdomega = (-dmu * load * r * r / vden - bw) / jw
                denom = 1.0 - dt_s * dfdomega if dfdomega < 0.0 else 1.0
                # The brake is a friction torque: it stops the wheel, never reverses it.
                omega_next = max(omega + dt_s * f / denom, 0.0)
            self.wheel_speed_radps[w] = omega_next
            self.wheel_angle_rad[w] += 0.5 * dt_s * (omega + omega_next)
            slip_next = (v - r * omega_next) / vden
            mu_next = law.mu_and_slope(slip_next, v)[0]
            self.mu[w] = mu_next
            self.slip[w] = slip_next
            friction_force += mu_next * load

        # Aircraft: explicit in the forces just computed, trapezoid for position.
        accel = -(friction_force + drag + rolling) / self._mass_kg if v > 0.0 else 0.0
        v_next = max(v + dt_s * accel, 0.0)
        self.position_m += 0.5 * dt_s * (v + v_next)
        self.speed_mps = v_next
        self.accel_mps2 = accel
        self.t_s += dt_s

        p_after = self._powers(drag, rolling)
        self.load_per_wheel_n = self._load_n()
        en = self.energies
        h = 0.5 * dt_s
        en.brake_j += h * (p_before[0] + p_after[0])
        en.tyre_slip_j += h * (p_before[1] + p_after[1])
        en.axle_j += h * (p_before[2] + p_after[2])
        en.drag_j += h * (p_before[3] + p_after[3])
        en.rolling_j += h * (p_before[4] + p_after[4])
