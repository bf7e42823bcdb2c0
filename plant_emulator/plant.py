"""The landing-gear plant: aircraft, braked wheels, EMAs and runway, stepped at a fixed rate.

Pure computation, no I/O and no clock: ``Plant.step(currents_a, dt_s)`` advances explicit state.
The state is plain floats in lists (not numpy) because a step touches a handful of scalars and
CPython's float arithmetic beats numpy's per-call overhead by far at this size.

Equations (derived in ``docs/derivation.md`` section 1; the paper's eq. (1) is the slip form):

    m v'           = -sum_w mu_w F_z - D(v) - F_roll                 aircraft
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

    def index_at(self, position_m: float) -> int:
        i = 0
        for k, start in enumerate(self.starts_m):
            if position_m >= start:
                i = k
        return i

    def law_at(self, position_m: float) -> FrictionLaw:
        return self.laws[self.index_at(position_m)]


class Plant:
    """The whole landing gear. Attributes are the state; read them, don't write them."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        a, w, e = params.aircraft, params.wheel, params.ema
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

    def _load_n(self) -> float:
        a = self.params.aircraft
        weight = a.mass_kg * GRAVITY_MPS2 - a.lift_n(self.speed_mps, self.t_s)
        return max(weight, 0.0) * a.braked_load_fraction / a.braked_wheels

    def kinetic_energy_j(self) -> float:
        """Aircraft translation plus braked-wheel rotation [J]."""
        ke = 0.5 * self.params.aircraft.mass_kg * self.speed_mps ** 2
        return ke + sum(0.5 * self.params.wheel.inertia_kgm2 * w * w
                        for w in self.wheel_speed_radps)

    def friction_law(self, wheel: int) -> FrictionLaw:
        """The law under ``wheel`` at the aircraft's current position."""
        return self.tracks[wheel].law_at(self.position_m)

    # --- dynamics ----------------------------------------------------------------------------
    def _powers(self, omega: list[float], clamp: list[float], mu: list[float], load: float,
                drag: float, rolling: float) -> tuple[float, float, float, float, float]:
        v = self.speed_mps
        r = self.params.wheel.radius_m
        kb = self.params.ema.torque_per_force_m
        bw = self.params.wheel.axle_friction_nmps
        brake = sum(kb * p * abs(o) for p, o in zip(clamp, omega, strict=True))
        tyre = sum(m * load * (v - r * o) for m, o in zip(mu, omega, strict=True))
        axle = sum(bw * o * o for o in omega)
        return brake, tyre, axle, drag * v, rolling * v

    def step(self, current_cmd_a: list[float], dt_s: float) -> None:
        """Advance by ``dt_s`` with the motor-current commands held (zero-order hold)."""
        p = self.params
        ac, wh, ema, dist = p.aircraft, p.wheel, p.ema, p.disturbance
        v = self.speed_mps
        r, jw, bw = wh.radius_m, wh.inertia_kgm2, wh.axle_friction_nmps
        kb = ema.torque_per_force_m
        load = self.load_per_wheel_n
        drag = ac.drag_n(v)
        unbraked_load = max(ac.mass_kg * GRAVITY_MPS2 - ac.lift_n(v, self.t_s), 0.0) * (
            1.0 - ac.braked_load_fraction)
        rolling = ac.rolling_resistance * unbraked_load if v > 0.0 else 0.0
        p_before = self._powers(self.wheel_speed_radps, self.clamp_force_n, self.mu, load,
                                drag, rolling)

        vden = max(v, SLIP_SPEED_FLOOR_MPS)
        travel = self._travel_m_per_rad
        limit = self.current_limit_a
        kt, jm, bv, eta = (ema.torque_constant_nmpa, ema.rotor_inertia_kgm2,
                           ema.viscous_damping_nmps, ema.gear_efficiency)
        d1 = dist.clamp_force_rate_amplitude_nps * math.sin(
            2.0 * math.pi * dist.clamp_force_rate_frequency_hz * self.t_s)
        d2 = dist.motor_accel_amplitude_radps2 * math.sin(
            2.0 * math.pi * dist.motor_accel_frequency_hz * self.t_s)
        tau_e = ema.electrical_time_constant_s
        friction_force = 0.0
        for w in range(self.n_wheels):
            # EMA: current loop, then motor and screw (semi-implicit Euler).
            i_cmd = min(max(current_cmd_a[w], -limit), limit)
            if tau_e > 0.0:
                i = (self.motor_current_a[w] + dt_s / tau_e * i_cmd) / (1.0 + dt_s / tau_e)
            else:
                i = i_cmd
            self.motor_current_a[w] = i
            clamp = self.clamp_force_n[w]
            om = self.motor_speed_radps[w]
            om += dt_s * ((kt * i - bv * om - travel * clamp / eta) / jm + d2)
            th = self.motor_angle_rad[w] + dt_s * om
            if th < 0.0:  # retract end stop
                th = 0.0
                om = max(om, 0.0)
            self.motor_speed_radps[w] = om
            self.motor_angle_rad[w] = th
            self.disturbance_force_n[w] += dt_s * d1
            gap = travel * th - ema.pad_clearance_m
            contact = ema.disc_stiffness_npm * gap if gap > 0.0 else 0.0
            clamp = contact + self.disturbance_force_n[w] if contact > 0.0 else 0.0
            self.clamp_force_n[w] = max(clamp, 0.0)

            # Wheel: linearly implicit Euler on omega (stiff at low speed).
            omega = self.wheel_speed_radps[w]
            law = self.tracks[w].law_at(self.position_m)
            slip = (v - r * omega) / vden
            mu, dmu = law.mu_and_slope(slip, v)
            brake_torque = kb * self.clamp_force_n[w] if omega > 0.0 else 0.0
            f = (mu * load * r - brake_torque - bw * omega) / jw
            dfdomega = (-dmu * load * r * r / vden - bw) / jw
            denom = 1.0 - dt_s * dfdomega if dfdomega < 0.0 else 1.0
            omega_next = omega + dt_s * f / denom
            if omega_next < 0.0:  # the brake holds a locked wheel; it never spins it backwards
                omega_next = 0.0
            self.wheel_speed_radps[w] = omega_next
            self.wheel_angle_rad[w] += 0.5 * dt_s * (omega + omega_next)
            slip_next = (v - r * omega_next) / vden
            self.mu[w] = law.mu_and_slope(slip_next, v)[0]
            self.slip[w] = slip_next
            friction_force += self.mu[w] * load

        # Aircraft: explicit in the forces just computed, trapezoid for position.
        accel = -(friction_force + drag + rolling) / ac.mass_kg if v > 0.0 else 0.0
        v_next = max(v + dt_s * accel, 0.0)
        self.position_m += 0.5 * dt_s * (v + v_next)
        self.speed_mps = v_next
        self.accel_mps2 = accel
        self.t_s += dt_s
        self.load_per_wheel_n = self._load_n()

        p_after = self._powers(self.wheel_speed_radps, self.clamp_force_n, self.mu, load,
                               drag, rolling)
        en = self.energies
        en.brake_j += 0.5 * dt_s * (p_before[0] + p_after[0])
        en.tyre_slip_j += 0.5 * dt_s * (p_before[1] + p_after[1])
        en.axle_j += 0.5 * dt_s * (p_before[2] + p_after[2])
        en.drag_j += 0.5 * dt_s * (p_before[3] + p_after[3])
        en.rolling_j += 0.5 * dt_s * (p_before[4] + p_after[4])
