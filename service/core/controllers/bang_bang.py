"""``bang-bang``: the classic threshold anti-skid, MathWorks ``sldemo_absbrake`` style.

The Simulink demo switches the brake-pressure *rate* between +rate and -rate on the sign of the
slip error and passes it through a first-order actuator lag. Here the switched quantity is the
clamp-force set point (rate-limited ramp up or down on ``sign(lambda_d - lambda)``), and a
force servo turns it into motor current, because the EMA is commanded in current. It needs no
friction model, so ``auto`` slip reference is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from protocols.errors import ConfigError
from service.core.controllers.base import NominalModel, SlipReference, WheelCommand, WheelInput


@dataclass(frozen=True, slots=True)
class BangBangGains:
    force_rate_nps: float
    """Clamp-force set-point ramp rate, up and down [N/s] (the demo's pressure rate)."""
    actuator_lag_s: float
    """First-order lag of the set point, the demo's hydraulic lag [s]."""
    force_kp_apn: float
    """Force servo proportional gain [A/N]."""
    motor_damping_asprad: float
    """Force servo motor-speed damping [A s/rad]."""


class BangBangController:
    POSITIVE_GAINS: ClassVar[frozenset[str]] = frozenset({"actuator_lag_s"})
    """The set point's lag divides by its time constant."""
    # A module-level class named here: mypyc compiles no class nested in a class.
    Gains: ClassVar[type[BangBangGains]] = BangBangGains

    def __init__(self, model: NominalModel, slip_reference: SlipReference,
                 gains: BangBangGains) -> None:
        if slip_reference.mode != "fixed":
            raise ConfigError("bang-bang has no friction estimate: use --slip-reference "
                              "fixed:VALUE")
        self._m = model
        self.gains = gains
        self._lam_d = slip_reference.value
        self._ramp_n = 0.0
        self._setpoint_n = 0.0
        self._stall_n = model.stall_clamp_force_n
        self._hold_a_per_n = model.current_limit_a / model.stall_clamp_force_n
        self._direction = 0.0

    def step(self, inp: WheelInput, dt_s: float) -> WheelCommand:
        m, g = self._m, self.gains
        lam = (inp.aircraft_speed_mps - m.wheel_radius_m * inp.wheel_speed_radps) \
            / inp.aircraft_speed_mps
        self._direction = 1.0 if lam < self._lam_d else -1.0       # bang-bang on slip error
        top = min(self._stall_n, inp.force_ceiling_n)  # the brake mode's ceiling, as the stall
        self._ramp_n = min(top, max(
            0.0, self._ramp_n + self._direction * g.force_rate_nps * dt_s))
        self._setpoint_n += (1.0 - math.exp(-dt_s / g.actuator_lag_s)) * (
            self._ramp_n - self._setpoint_n)
        # Static torque balance K_T i = a P / eta as feed-forward, plus P on force, D on speed.
        u = (self._hold_a_per_n * self._setpoint_n
             + g.force_kp_apn * (self._setpoint_n - inp.clamp_force_n)
             - g.motor_damping_asprad * inp.motor_speed_radps)
        limit = m.current_limit_a
        u = min(limit, max(-limit, u))
        return WheelCommand(current_a=u, slip_reference=self._lam_d,
                            at_ceiling=self._ramp_n >= top and top < self._stall_n)

    def state(self) -> dict[str, float]:
        return {"force_setpoint_n": self._setpoint_n, "force_ramp_n": self._ramp_n,
                "direction": self._direction}

    def resume(self, slip: float, gap_s: float) -> None:
        self.restart()

    def restart(self) -> None:
        self._ramp_n = self._setpoint_n = 0.0  # ramp up again from the pads open
