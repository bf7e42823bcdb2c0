"""``uavbrake bench``: the one home of every benchmark. Each section is a function
``run(quick) -> dict`` registered by name; ``--json`` prints one object keyed by that name."""

from __future__ import annotations

import importlib
import platform
import statistics
import time
from collections.abc import Callable

from protocols.errors import ConfigError
from service.core.controllers.base import SlipReference

SECTIONS: dict[str, tuple[str, str]] = {
    "plant_realtime": ("service.app.bench", "plant_realtime"),
    "controller_step": ("service.app.controller_bench", "run"),
    "protocols": ("protocols.bench", "run"),
    "analysis": ("service.app.analysis_bench", "run"),
    "service": ("service.app.service_bench", "run"),
    "soak": ("service.app.soak_bench", "run"),
    "demo": ("service.app.demo_bench", "run"),
    "surfaces": ("service.app.surfaces_bench", "run"),
    "model-error": ("service.app.surfaces_bench", "model_error"),
    "sensor-rates": ("service.app.sensor_rates_bench", "run"),
    "campaign": ("service.app.campaign_bench", "run"),
}


REALTIME_CASES = (("paper", "pid", "fixed:0.1"), ("dry", "pid", "fixed:0.1"),
                  ("dry", "adaptive-optimal", "auto"))
"""(scenario, controller, slip reference) of each ``plant_realtime`` figure."""


def plant_realtime(quick: bool) -> dict[str, object]:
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


def build_info() -> dict[str, str]:
    """Which path runs: ``"compiled"`` (mypyc C extensions, ``setup.py``) or ``"pure"`` Python,
    for the core (pipeline, controllers) and for the plant (plant, sensors, lockstep loop)."""
    import plant_emulator
    from service import core

    return {"core": "compiled" if core.compiled() else "pure",
            "plant": "compiled" if plant_emulator.compiled() else "pure"}


def run_benchmarks(quick: bool, only: list[str] | None = None,
                   progress: Callable[[str], None] | None = None,
                   surface_seed: int | None = None,
                   surface_base: str | None = None) -> dict[str, object]:
    """Each section in ``only`` (default all); ``surface_seed`` draws the ``surfaces``
    section's runways with another seed than its default, and ``surface_base`` lands them
    under another scenario than ``dry``."""
    names = only or list(SECTIONS)
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise ConfigError(f"unknown benchmark(s) {', '.join(unknown)}; known: "
                          f"{', '.join(SECTIONS)}")
    results: dict[str, object] = {"machine": {"python": platform.python_version(),
                                              "machine": platform.machine(),
                                              "quick": quick},
                               "build": build_info()}
    for name in names:
        if progress:
            progress(f"bench {name} ...")
        module, func = SECTIONS[name]
        options: dict[str, object] = {}
        if name == "surfaces":
            if surface_seed is not None:
                options["seed"] = surface_seed
            if surface_base is not None:
                options["base_scenario"] = surface_base
        results[name] = getattr(importlib.import_module(module), func)(quick, **options)
        if progress:
            progress(f"  {results[name]}")
    return results
