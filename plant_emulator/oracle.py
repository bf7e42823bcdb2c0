"""The ideal stop: the independent yardstick for braking efficiency.

Same aircraft, load, lift, drag (in the same wind), rolling resistance and brake onset as the
run being judged, but every braked wheel develops the peak available friction at every instant
(at the runway patch under it and the current speed) and there are no actuator limits. Efficiency =
ideal distance / actual distance, so it can never exceed 1 (up to integration error).
"""

from __future__ import annotations

from dataclasses import dataclass

from plant_emulator.params import GRAVITY_MPS2, PlantParams
from plant_emulator.plant import RunwayTrack
from service.core.metrics import STOP_SPEED_MPS


@dataclass(frozen=True, slots=True)
class IdealStop:
    distance_m: float
    """Distance from the brake onset to the stop [m]."""
    time_s: float
    """Time from the brake onset to the stop [s]."""


def ideal_stop(params: PlantParams, t0_s: float, position0_m: float, speed0_mps: float,
               dt_s: float = 0.002, max_time_s: float = 600.0) -> IdealStop:
    """Integrate the ideal deceleration with RK4 from the onset state to ``STOP_SPEED_MPS``."""
    ac = params.aircraft
    tracks = [RunwayTrack(p) for p in params.runway.patches_by_wheel]
    per_wheel = ac.braked_load_fraction / ac.braked_wheels
    headwind = params.headwind_mps

    def decel(t: float, x: float, v: float) -> float:
        v = max(v, 0.0)
        airspeed = v + headwind
        normal = max(ac.mass_kg * GRAVITY_MPS2 - ac.lift_n(airspeed, t), 0.0)
        friction = sum(tr.law_at(x).peak(v)[1] for tr in tracks) * normal * per_wheel
        rolling = ac.rolling_resistance * normal * (1.0 - ac.braked_load_fraction)
        return (friction + ac.drag_n(airspeed) + rolling) / ac.mass_kg

    t, x, v = t0_s, position0_m, speed0_mps
    if v <= STOP_SPEED_MPS:
        return IdealStop(0.0, 0.0)
    while t - t0_s < max_time_s:
        h = dt_s
        a1 = decel(t, x, v)
        a2 = decel(t + h / 2, x + h / 2 * v, v - h / 2 * a1)
        a3 = decel(t + h / 2, x + h / 2 * (v - h / 2 * a1), v - h / 2 * a2)
        a4 = decel(t + h, x + h * (v - h / 2 * a2), v - h * a3)
        v_next = v - h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        x_next = x + h * v - h * h / 6 * (a1 + a2 + a3)
        if v_next <= STOP_SPEED_MPS:
            frac = (v - STOP_SPEED_MPS) / (v - v_next)
            return IdealStop(x + frac * (x_next - x) - position0_m, t + frac * h - t0_s)
        t, x, v = t + h, x_next, v_next
    return IdealStop(float("inf"), float("inf"))
