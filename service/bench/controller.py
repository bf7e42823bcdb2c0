"""Step-time benchmark of the slip controllers, for ``uavbrake bench``.

One controller per name steps through a recorded-like input stream: a wheel braking at 60 m/s
on dry asphalt with the slip moving around its reference, the inputs a sim would hand it. The
time is wall-clock per ``step`` call (one wheel), measured with ``perf_counter_ns``.
"""

from __future__ import annotations

import math
import statistics
import time

from service.config import load_service_config
from service.core import controllers
from service.core.controllers.base import NominalModel, SlipReference, WheelInput

_CASES: tuple[tuple[str, str], ...] = (
    ("adaptive-optimal", "auto"),
    ("adaptive-optimal", "fixed:0.1"),
    ("gradient-adaptive", "auto"),
    ("bang-bang", "fixed:0.1"),
    ("pid", "fixed:0.1"),
)


def _model() -> NominalModel:
    """The service's own nominal model (configs/service.toml [model])."""
    return load_service_config().model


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
