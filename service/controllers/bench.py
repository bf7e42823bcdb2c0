"""Step-time benchmark of the slip controllers, for ``uavbrake bench``.

One controller per name steps through a recorded-like input stream: a wheel braking at 60 m/s
on dry asphalt with the slip moving around its reference, the inputs a sim would hand it. The
time is wall-clock per ``step`` call (one wheel), measured with ``perf_counter_ns``.
"""

from __future__ import annotations

import math
import statistics
import time

from service import controllers
from service.controllers.base import NominalModel, SlipReference, WheelInput

_CASES: tuple[tuple[str, str], ...] = (
    ("adaptive-optimal", "auto"),
    ("adaptive-optimal", "fixed:0.1"),
    ("gradient-adaptive", "auto"),
    ("bang-bang", "fixed:0.1"),
    ("pid", "fixed:0.1"),
)


def _model() -> NominalModel:
    travel = 0.008 / (2.0 * math.pi * 5.0)
    return NominalModel(
        mass_kg=5000.0, braked_wheels=2, wheel_radius_m=0.3, wheel_inertia_kgm2=0.95,
        axle_friction_nmps=0.01, torque_per_force_m=0.17, torque_constant_nmpa=0.4,
        rotor_inertia_kgm2=6.38e-4, viscous_damping_nmps=0.02,
        screw_travel_per_motor_rad_m=travel, gear_efficiency=0.9, disc_stiffness_npm=5.0e6,
        current_limit_a=40.0, stall_clamp_force_n=0.4 * 40.0 * 0.9 / travel)


def _inputs(n: int, dt_s: float) -> list[WheelInput]:
    out = []
    for k in range(n):
        t = k * dt_s
        v = 60.0 - 9.0 * (t % 4.0)      # stays in 24-60 m/s: the slip loop, never the hold
        lam = 0.12 + 0.03 * math.sin(2.0 * math.pi * 3.0 * t)
        out.append(WheelInput(aircraft_speed_mps=v, aircraft_accel_mps2=-9.0,
                              wheel_speed_radps=v * (1.0 - lam) / 0.3, motor_current_a=20.0,
                              clamp_force_n=30000.0 + 3000.0 * math.sin(5.0 * t),
                              motor_speed_radps=20.0 * math.cos(5.0 * t)))
    return out


def run(quick: bool) -> dict[str, dict[str, float]]:
    """Median and p99 of one ``step`` [us per wheel] for each controller case."""
    n = 2000 if quick else 20000
    dt_s = 0.002
    stream = _inputs(n, dt_s)
    model = _model()
    result: dict[str, dict[str, float]] = {}
    for name, ref in _CASES:
        ctrl = controllers.create(name, model, SlipReference.parse(ref))
        samples = []
        clock = time.perf_counter_ns
        for inp in stream:
            t0 = clock()
            ctrl.step(inp, dt_s)
            samples.append(clock() - t0)
        samples.sort()
        result[f"{name} {ref}"] = {
            "median_us": statistics.median(samples) / 1000.0,
            "p99_us": samples[min(len(samples) - 1, int(0.99 * len(samples)))] / 1000.0,
            "steps": float(len(samples)),
        }
    return result


if __name__ == "__main__":
    for key, row in run(quick=False).items():
        print(f"{key:30s} median {row['median_us']:6.1f} us  p99 {row['p99_us']:6.1f} us")
