"""``uavbrake bench --only sensor-rates``: what the wheel-speed path costs, in lockstep.

Every shipped scenario is landed by ``adaptive-optimal`` (the scenario's slip reference, seed 0)
once per entry of ``PATHS``: the wheel speed over CAN at the control rate (EMA_STATUS_WHEEL), and
over MAVLink (WHEEL_DISTANCE) at 250, 100, 50 and 25 Hz with ``LATENCY_S`` of latency, then
at 100 and 75 Hz with none (what the controller can do); those with the wheel-speed observer
off. Then with the observer on (``[pipeline] wheel_speed_observer``) and ``JITTER_S`` of
arrival jitter: at 100 and 50 Hz with ``LATENCY_S``, and 25 Hz with twice it; and the 100 and
50 Hz rows again with an observer that knows the plant's friction law and load
(``simulate(true_tyre_law=True)``): the gap between the two is the share of the observer's
friction shapes. For each landing the service asks
for the path's rate (``[sensors] wheel_speed_rate_hz``, so its staleness bound follows it,
as the integration guide says to set it) and its arming floors are off, so that the table
shows what braking at that rate costs; ``refused`` says whether the shipped floors
(``min_wheel_speed_rate_hz``, and ``max_wheel_speed_arrival_age_s`` on the latency, half the
jitter and half a period) would have kept the brakes released. Per path: the worst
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
JITTER_S = 0.005
"""Arrival jitter of the observer rows [s]: each sample a further uniform 0..5 ms late."""


@dataclasses.dataclass(frozen=True)
class SensorPath:
    key: str
    source: str
    rate_hz: float | None
    """None: the control rate."""
    latency_s: float
    jitter_s: float = 0.0
    observer: bool = False
    true_law: bool = False
    """The observer predicts with the plant's friction law."""


PATHS: tuple[SensorPath, ...] = (
    SensorPath("can", "can", None, 0.0),
    SensorPath("mavlink 250 Hz", "mavlink", 250.0, LATENCY_S),
    SensorPath("mavlink 100 Hz", "mavlink", 100.0, LATENCY_S),
    SensorPath("mavlink 50 Hz", "mavlink", 50.0, LATENCY_S),
    SensorPath("mavlink 25 Hz", "mavlink", 25.0, LATENCY_S),
    SensorPath("mavlink 100 Hz, 0 ms", "mavlink", 100.0, 0.0),
    SensorPath("mavlink 75 Hz, 0 ms", "mavlink", 75.0, 0.0),
    SensorPath("observer 100 Hz", "mavlink", 100.0, LATENCY_S, JITTER_S, True),
    SensorPath("observer 50 Hz", "mavlink", 50.0, LATENCY_S, JITTER_S, True),
    SensorPath("observer 25 Hz, 40 ms", "mavlink", 25.0, 2 * LATENCY_S, JITTER_S, True),
    SensorPath("true law 100 Hz", "mavlink", 100.0, LATENCY_S, JITTER_S, True, True),
    SensorPath("true law 50 Hz", "mavlink", 50.0, LATENCY_S, JITTER_S, True, True),
)
"""The wheel-speed paths, in the table's order; the observer rows' latency is 20 ms (40 ms
at 25 Hz) plus 0..5 ms of jitter."""
GOAL_SCENARIOS = ("dry", "wet")
GOAL_EFFICIENCY = 0.90
"""The issue's goal: MAVLink at 50 Hz and 20 ms keeps these at this efficiency, no lock."""
QUICK_SCENARIOS = GOAL_SCENARIOS


def service_config_text(base: str, settings: dict[str, float | bool]) -> str:
    """The service TOML ``base`` with the keys of ``settings`` set (each unique in it)."""
    for key, value in settings.items():
        text = ("true" if value else "false") if isinstance(value, bool) else repr(value)
        base, n = re.subn(rf"^{key} = [^#\n]*", f"{key} = {text} ", base, flags=re.M)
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


def _land(job: tuple[str, SensorPath, str]) -> dict[str, Any]:
    """One landing: ``job`` = (scenario, path, service config path)."""
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate

    name, path, config = job
    scenario = load_scenario(name)
    keys: dict[str, Any] = {"wheel_speed_source": path.source}
    if path.source == "mavlink":
        keys.update(wheel_speed_rate_hz=path.rate_hz, wheel_speed_latency_s=path.latency_s,
                    wheel_speed_jitter_s=path.jitter_s)
    sensors = dataclasses.replace(scenario.plant.sensors, **keys)
    scenario = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant,
                                                                       sensors=sensors))
    m = simulate(scenario, "adaptive-optimal", scenario.slip_reference, seed=0,
                 service_config=Path(config), true_tyre_law=path.true_law).metrics
    return {"scenario": name, "path": path.key, "efficiency": float(m["braking_efficiency"]),
            "lock_s": float(m["wheel_lock_time_s"]), "max_slip": float(m["max_slip"]),
            "stopped": bool(m["stopped"]),
            "wheel_speed_rate_hz": m["sensor_path"]["wheel_speed_rate_hz"]}


def run(quick: bool, workers: int | None = None) -> dict[str, Any]:
    """The section's JSON: per path a summary and per scenario its landing."""
    from plant_emulator.scenario import available
    from service.config import DEFAULT_CONFIG, load_service_config

    shipped = load_service_config(DEFAULT_CONFIG).sensors
    floor_hz, max_age_s = shipped.min_wheel_speed_rate_hz, shipped.max_wheel_speed_arrival_age_s
    names = list(QUICK_SCENARIOS if quick else available())
    # Every path is set here, on the scenario's own (every shipped one: MAVLink at the control
    # rate, on time); a scenario with a path of its own would be overridden, so none is taken.
    names = [n for n in names if _default_path(n)]
    base = DEFAULT_CONFIG.read_text()
    with tempfile.TemporaryDirectory(prefix="uavbrake-sensor-rates-") as tmp:
        jobs: list[tuple[str, SensorPath, str]] = []
        for path in PATHS:
            settings: dict[str, float | bool] = {"min_wheel_speed_rate_hz": 0.0,
                                                 "max_wheel_speed_arrival_age_s": 0.0,
                                                 "wheel_speed_observer": path.observer}
            if path.rate_hz is not None:
                settings["wheel_speed_rate_hz"] = path.rate_hz
            config = Path(tmp) / f"{len(jobs)}.toml"
            config.write_text(service_config_text(base, settings))
            load_service_config(config)   # fail here, not in a worker
            jobs += [(name, path, str(config)) for name in names]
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
    can = {r["scenario"]: r["efficiency"] for r in rows if r["path"] == "can"}
    for path in PATHS:
        mine = [r for r in rows if r["path"] == path.key]
        goal = [r for r in mine if r["scenario"] in GOAL_SCENARIOS]
        rate = mine[0]["wheel_speed_rate_hz"]
        out["paths"][path.key] = {
            "source": path.source, "rate_hz": rate, "latency_s": path.latency_s,
            "jitter_s": path.jitter_s, "observer": path.observer,
            "true_law": path.true_law,
            "worst_below_can": max(can[r["scenario"]] - r["efficiency"] for r in mine),
            "refused": path.source == "mavlink" and (
                rate < floor_hz or 0.0 < max_age_s < path.latency_s + 0.5 * path.jitter_s
                + 0.5 / rate),
            "efficiency_min": min(r["efficiency"] for r in mine),
            "locks": sum(1 for r in mine if r["lock_s"] > 0.0),
            "goal_met": all(r["efficiency"] >= GOAL_EFFICIENCY and r["lock_s"] == 0.0
                            for r in goal),
            "scenarios": {r["scenario"]: {"efficiency": r["efficiency"], "lock_s": r["lock_s"],
                                          "max_slip": r["max_slip"], "stopped": r["stopped"]}
                          for r in mine}}
    return out
