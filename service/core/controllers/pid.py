"""``pid``: a cascaded, speed-scheduled slip PI over a clamp-force loop, tuned fairly.

Outer loop: slip error -> clamp-force demand (PI). The slip's sensitivity to clamp force is
R*K_b/(v*J_w) (eq. (4)'s K1), which grows as the aircraft slows, so the gains are scheduled
with speed: they are written per m/s and multiplied by v, keeping the loop gain constant.
Inner loop: clamp-force demand -> motor current, with the static torque balance
K_T*i = L0*P/(2*pi*N_g*eta) as feed-forward, a proportional term and motor-speed damping.
Anti-windup: the integrator stops while the force demand is saturated in the direction of error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from protocols.errors import ConfigError
from service.core.controllers.base import (
    NominalModel,
    SlipReference,
    WheelCommand,
    WheelInput,
    slip,
)


@dataclass(frozen=True, slots=True)
class PidGains:
    kp_n_per_mps: float
    """Proportional clamp force per unit slip error, per m/s of speed [N s/m]."""
    ki_n_per_m: float
    """Integral clamp-force rate per unit slip error, per m/s of speed [N/m]."""
    force_kp_apn: float
    """Inner loop: current per newton of clamp-force error [A/N]."""
    motor_damping_as: float
    """Inner loop: current per rad/s of motor speed [A s/rad]."""


class PidController:
    # A module-level class named here: mypyc compiles no class nested in a class.
    Gains: ClassVar[type[PidGains]] = PidGains

    def __init__(self, model: NominalModel, slip_reference: SlipReference,
                 gains: PidGains) -> None:
        if slip_reference.mode != "fixed":
            raise ConfigError("pid has no friction estimate: use --slip-reference fixed:VALUE")
        self.model = model
        self.slip_reference = slip_reference.value
        self.gains = gains
        self.integral_n = 0.0
        self.force_demand_n = 0.0

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        m, g = self.model, self.gains
        v = inp.aircraft_speed_mps
        error = self.slip_reference - slip(v, inp.wheel_speed_radps, m.wheel_radius_m)
        stall = m.stall_clamp_force_n
        top = min(stall, inp.force_ceiling_n)   # the brake mode's ceiling, as the EMA's stall
        demand = g.kp_n_per_mps * v * error + self.integral_n
        saturated_high = demand >= top and error > 0.0
        saturated_low = demand <= 0.0 and error < 0.0
        if not (saturated_high or saturated_low):
            self.integral_n += g.ki_n_per_m * v * error * dt_s
        demand = min(max(g.kp_n_per_mps * v * error + self.integral_n, 0.0), top)
        self.force_demand_n = demand
        current = (demand / stall * m.current_limit_a
                   + g.force_kp_apn * (demand - inp.clamp_force_n)
                   - g.motor_damping_as * inp.motor_speed_radps)
        limit = m.current_limit_a
        return WheelCommand(min(max(current, -limit), limit), self.slip_reference,
                            at_ceiling=demand >= top and top < stall)

    def state(self) -> dict[str, float]:
        return {"integral_n": self.integral_n, "force_demand_n": self.force_demand_n}

    def resume(self, slip: float, gap_s: float) -> None:
        self.restart()

    def restart(self) -> None:
        self.integral_n = self.force_demand_n = 0.0  # the force it held is gone
