"""``uavbrake bench``: the one home of every benchmark. Each section is a function
``run(quick) -> dict`` registered by name; ``--json`` prints one object keyed by that name."""

from __future__ import annotations

import importlib
import platform
from collections.abc import Callable

from protocols.errors import ConfigError

SECTIONS: dict[str, tuple[str, str]] = {
    "plant_realtime": ("service.bench.plant", "run"),
    "controller_step": ("service.bench.controller", "run"),
    "protocols": ("protocols.bench", "run"),
    "analysis": ("service.bench.analysis", "run"),
    "service": ("service.bench.service", "run"),
    "soak": ("service.bench.soak", "run"),
    "demo": ("service.bench.demo", "run"),
    "surfaces": ("service.bench.surfaces", "run"),
    "model-error": ("service.bench.surfaces", "model_error"),
    "sensor-rates": ("service.bench.sensor_rates", "run"),
    "campaign": ("service.bench.campaign", "run"),
    "ground-station": ("service.bench.ground_station", "run"),
    "timesync": ("service.bench.timesync", "run"),
    "stall": ("service.bench.stall", "run"),
    "modes": ("service.bench.modes", "run"),
    "restart": ("service.bench.restart", "run"),
}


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
                   surface_base: str | None = None,
                   surface_family: str | None = None,
                   stall_ms: float | None = None) -> dict[str, object]:
    """Each section in ``only`` (default all); ``surface_seed`` draws the ``surfaces``
    section's runways with another seed than its default, and ``surface_base`` lands them
    under another scenario than ``dry``, and ``surface_family`` draws them from another family
    than Burckhardt's (or ``all``); ``stall_ms`` stalls the service once in each
    ``demo`` run."""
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
            if surface_family is not None:
                options["family"] = surface_family
        if name == "demo" and stall_ms is not None:
            options["stall_ms"] = stall_ms
        section = importlib.import_module(module)
        results[name] = getattr(section, func)(quick, **options)
        if progress:
            # A section with a ``summary(result)`` prints that table; the others their dict.
            summary = getattr(section, "summary", None) if func == "run" else None
            for line in summary(results[name]) if summary else [f"  {results[name]}"]:
                progress(line)
    return results
