"""``uavbrake bench --only sensor-rates``: what the wheel-speed path costs, in lockstep.

Every shipped scenario is landed by ``adaptive-optimal`` (the scenario's slip reference, seed 0)
once per entry of ``PATHS``: the wheel speed over CAN at the control rate (EMA_STATUS_WHEEL), and
over MAVLink (WHEEL_DISTANCE) at 250, 100, 50 and 25 Hz with ``LATENCY_S`` of latency, then
at 100 and 75 Hz with none (what the controller can do). For each landing the service asks
for the path's rate (``[sensors] wheel_speed_rate_hz``, so its staleness bound follows it,
as the integration guide says to set it) and its arming floor is off, so that the table shows
what braking at that rate costs; ``refused`` says whether the shipped floor
(``min_wheel_speed_rate_hz``) would have kept the brakes released. Per path: the worst
efficiency, the landings with a lock, and whether ``dry`` and ``wet`` keep ``GOAL_EFFICIENCY``
without a lock. ``--quick`` lands ``dry`` and ``wet`` only. Landings spread over a process pool.
"""

from __future__ import annotations

import dataclasses
import os
import re
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

LATENCY_S = 0.02
"""Latency of the MAVLink wheel speed in the rate rows [s] (the issue's 20 ms)."""
PATHS: tuple[tuple[str, str, float | None, float], ...] = (
    ("can", "can", None, 0.0),
    ("mavlink 250 Hz", "mavlink", 250.0, LATENCY_S),
    ("mavlink 100 Hz", "mavlink", 100.0, LATENCY_S),
    ("mavlink 50 Hz", "mavlink", 50.0, LATENCY_S),
    ("mavlink 25 Hz", "mavlink", 25.0, LATENCY_S),
    ("mavlink 100 Hz, 0 ms", "mavlink", 100.0, 0.0),
    ("mavlink 75 Hz, 0 ms", "mavlink", 75.0, 0.0),
)
"""(key, wheel_speed_source, rate [Hz] (None: the control rate), latency [s])."""
GOAL_SCENARIOS = ("dry", "wet")
GOAL_EFFICIENCY = 0.90
"""The issue's goal: MAVLink at 50 Hz and 20 ms keeps these at this efficiency, no lock."""
QUICK_SCENARIOS = GOAL_SCENARIOS


def service_config_text(base: str, settings: dict[str, float]) -> str:
    """The service TOML ``base`` with the ``[sensors]`` keys of ``settings`` set."""
    for key, value in settings.items():
        base, n = re.subn(rf"^{key} = [^#\n]*", f"{key} = {value!r} ", base, flags=re.M)
        if n != 1:
            raise ValueError(f"the service config has no single {key!r}")
    return base


def _default_path(name: str) -> bool:
    """Whether scenario ``name`` has the default sensor path (no ``[sensors]`` path keys)."""
    from plant_emulator.params import SensorParams
    from plant_emulator.scenario import load_scenario

    sensors = load_scenario(name).plant.sensors
    defaults = {f.name: f.default for f in dataclasses.fields(SensorParams)
                if f.default is not dataclasses.MISSING}
    return all(getattr(sensors, k) == v for k, v in defaults.items())


def _land(job: tuple[str, str, str, float | None, float, str]) -> dict[str, Any]:
    """One landing: ``job`` = (scenario, key, source, rate, latency, service config path)."""
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate

    name, key, source, rate_hz, latency_s, config = job
    scenario = load_scenario(name)
    keys: dict[str, Any] = {"wheel_speed_source": source}
    if source == "mavlink":
        keys.update(wheel_speed_rate_hz=rate_hz, wheel_speed_latency_s=latency_s)
    sensors = dataclasses.replace(scenario.plant.sensors, **keys)
    scenario = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant,
                                                                       sensors=sensors))
    m = simulate(scenario, "adaptive-optimal", scenario.slip_reference, seed=0,
                 service_config=Path(config)).metrics
    return {"scenario": name, "path": key, "efficiency": float(m["braking_efficiency"]),
            "lock_s": float(m["wheel_lock_time_s"]), "max_slip": float(m["max_slip"]),
            "stopped": bool(m["stopped"]),
            "wheel_speed_rate_hz": m["sensor_path"]["wheel_speed_rate_hz"]}


def run(quick: bool, workers: int | None = None) -> dict[str, Any]:
    """The section's JSON: per path a summary and per scenario its landing."""
    from plant_emulator.scenario import available
    from service.config import DEFAULT_CONFIG, load_service_config

    floor_hz = load_service_config(DEFAULT_CONFIG).sensors.min_wheel_speed_rate_hz
    names = list(QUICK_SCENARIOS if quick else available())
    # Every path is set here, on the scenario's own (every shipped one: MAVLink at the control
    # rate, on time); a scenario with a path of its own would be overridden, so none is taken.
    names = [n for n in names if _default_path(n)]
    base = DEFAULT_CONFIG.read_text()
    with tempfile.TemporaryDirectory(prefix="uavbrake-sensor-rates-") as tmp:
        jobs: list[tuple[str, str, str, float | None, float, str]] = []
        for key, source, rate_hz, latency_s in PATHS:
            settings = {"min_wheel_speed_rate_hz": 0.0}
            if rate_hz is not None:
                settings["wheel_speed_rate_hz"] = rate_hz
            config = Path(tmp) / f"{len(jobs)}.toml"
            config.write_text(service_config_text(base, settings))
            load_service_config(config)   # fail here, not in a worker
            jobs += [(name, key, source, rate_hz, latency_s, str(config)) for name in names]
        rows: list[dict[str, Any]] = []
        with ProcessPoolExecutor(max_workers=workers or min(2, os.cpu_count() or 1)) as pool:
            for row in pool.map(_land, jobs, chunksize=1):
                rows.append(row)
                print(f"sensor-rates: {len(rows)}/{len(jobs)} {row['scenario']} {row['path']}: "
                      f"{row['efficiency']:.4f}"
                      + (f" lock {row['lock_s']:.3f} s" if row["lock_s"] > 0 else ""),
                      file=sys.stderr, flush=True)
    out: dict[str, Any] = {"controller": "adaptive-optimal", "latency_s": LATENCY_S,
                           "min_wheel_speed_rate_hz": floor_hz, "paths": {}}
    for key, source, _, latency_s in PATHS:
        mine = [r for r in rows if r["path"] == key]
        goal = [r for r in mine if r["scenario"] in GOAL_SCENARIOS]
        rate = mine[0]["wheel_speed_rate_hz"]
        out["paths"][key] = {
            "source": source, "rate_hz": rate, "latency_s": latency_s,
            "refused": source == "mavlink" and rate < floor_hz,
            "efficiency_min": min(r["efficiency"] for r in mine),
            "locks": sum(1 for r in mine if r["lock_s"] > 0.0),
            "goal_met": all(r["efficiency"] >= GOAL_EFFICIENCY and r["lock_s"] == 0.0
                            for r in goal),
            "scenarios": {r["scenario"]: {"efficiency": r["efficiency"], "lock_s": r["lock_s"],
                                          "max_slip": r["max_slip"], "stopped": r["stopped"]}
                          for r in mine}}
    return out


def markdown(result: dict[str, Any]) -> str:
    """The table of docs/results.md: efficiency (lock time) per scenario and path."""
    paths = list(result["paths"])
    scenarios = list(result["paths"][paths[0]]["scenarios"])
    lines = ["| scenario | " + " | ".join(paths) + " |",
             "|---|" + "---|" * len(paths)]
    for name in scenarios:
        cells = []
        for p in paths:
            r = result["paths"][p]["scenarios"][name]
            cells.append(f"{r['efficiency']:.3f}" + (f" ({r['lock_s']:.2f} s)"
                                                     if r["lock_s"] > 0 else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| **locks** | " + " | ".join(str(result["paths"][p]["locks"])
                                                for p in paths) + " |")
    lines.append("| **refused to arm** | " + " | ".join(
        "yes" if result["paths"][p]["refused"] else "no" for p in paths) + " |")
    return "\n".join(lines)
