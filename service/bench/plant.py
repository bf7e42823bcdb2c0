"""``uavbrake bench --only plant_realtime``: how fast the lockstep simulator runs a landing, and
the cost of one plant step."""

from __future__ import annotations

import statistics
import time

from service.core.controllers.base import SlipReference

REALTIME_CASES = (("paper", "pid", "fixed:0.1"), ("dry", "pid", "fixed:0.1"),
                  ("dry", "adaptive-optimal", "auto"))
"""(scenario, controller, slip reference) of each ``plant_realtime`` figure."""


def run(quick: bool) -> dict[str, object]:
    """Real-time factor of a full lockstep landing (plant at 2 kHz, controller at 500 Hz): pid
    under the scenario's name (``paper``, ``dry``), the product's controller under
    ``dry adaptive-optimal auto``. ``realtime_factor`` is simulated time over the loop's wall
    time (``simulate``'s own figure); ``cpu_realtime_factor`` over the call's CPU time."""
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate

    repeats = 1 if quick else 3
    out: dict[str, object] = {}
    for name, controller, reference in REALTIME_CASES:
        scenario = load_scenario(name)
        factors, cpu_factors = [], []
        for seed in range(repeats):
            cpu0 = time.process_time()
            m = simulate(scenario, controller, SlipReference.parse(reference), seed).metrics
            cpu_s = time.process_time() - cpu0
            factors.append(m["realtime_factor"])
            cpu_factors.append(m["realtime_factor"] * m["wall_time_s"] / cpu_s)  # plant time
        key = name if controller == "pid" else f"{name} {controller} {reference}"
        out[key] = {"realtime_factor_median": statistics.median(factors),
                    "realtime_factor_min": min(factors),
                    # On CPU time for the whole call (set-up, oracle and metrics too): what a
                    # core of its own would give, a lower bound that a busy host does not move.
                    "cpu_realtime_factor_median": statistics.median(cpu_factors),
                    "runs": repeats, "simulated_s": m["stopping_time_s"]}
    out["plant_step_us"] = _plant_step_us(load_scenario("dry"), 2000 if quick else 20000)
    return out


def _plant_step_us(scenario: object, steps: int) -> dict[str, float]:
    """Median cost of one plant step (two wheels) over blocks of 1000 steps [us]."""
    from plant_emulator.plant import Plant

    plant = Plant(scenario.plant)  # type: ignore[attr-defined]
    dt = 1.0 / plant.params.plant_rate_hz
    currents = [10.0] * plant.n_wheels
    blocks = []
    for _ in range(steps // 1000):
        t0 = time.perf_counter()
        for _ in range(1000):
            plant.step(currents, dt)
        blocks.append((time.perf_counter() - t0) * 1e3)
    return {"median_us": statistics.median(blocks), "min_us": min(blocks)}
