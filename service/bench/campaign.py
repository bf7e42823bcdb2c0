"""``uavbrake bench --only campaign``: a campaign's throughput.

- ``per_core``: ``run_landing`` (the campaign's task) in this process, on the dry landing with
  adaptive-optimal: landings per CPU-second, and the real-time factor per core (simulated time
  over the task's CPU time), beside the lockstep loop's own figure (``wall_time_s``), the
  wall-clock split of the task (loop, ideal stop, the rest) and the loop's cost per tick
  against the same landings' with pid (whose step is free: the difference is the controller's);
- ``scaling``: the same landings as a campaign on a LocalCluster of 1 and of 2 workers, timed
  from the first submission to the compacted results (the cluster's start left out), and the
  campaign's overhead per landing with one worker: wall time per landing minus the task's own;
  and, with the same clusters, tasks that do nothing (the engine's ceiling, tasks per second);
- ``fleet_sample``: the task's mean CPU time over the first landings of
  ``configs/campaigns/fleet.toml`` (both controllers), and the client's time per landing (the
  draw, the scenario file), for the estimate in docs/campaign.md.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from plant_emulator.oracle import ideal_stop
from plant_emulator.scenario import load_scenario
from service.campaign.run import (
    LandingTask,
    dask_client,
    run_campaign,
    run_landing,
    write_scenario,
)
from service.campaign.spec import Comparison, load_spec, scenario_toml

DRY_SPEC = """name = "bench-dry"
description = "the dry landing, sensor noise drawn per landing"
scenario = "dry"
landings = {landings}
seed = 1

[[compare]]
controller = "adaptive-optimal"
slip_reference = "auto"
"""


def _dry_spec(folder: Path, landings: int) -> Path:
    path = folder / f"dry-{landings}.toml"
    path.write_text(DRY_SPEC.format(landings=landings))
    return path


def _per_core(spec_path: Path) -> dict[str, Any]:
    spec = load_spec(spec_path)
    landings = spec.landings
    comparison = spec.compare[0]
    run_landing(LandingTask(0, comparison, scenario_toml(spec.landing(0).table), 0))  # warm
    cpu, wall, loop, simulated = [], [], [], []
    for index in range(landings):
        landing = spec.landing(index)
        row = run_landing(LandingTask(index, comparison, scenario_toml(landing.table),
                                      landing.seed))
        cpu.append(row["task_cpu_s"])
        wall.append(row["task_wall_s"])
        loop.append(row["wall_time_s"])
        simulated.append(row["realtime_factor"] * row["wall_time_s"])
    # The same landings with pid, whose step is ~0.1 us: the loop without the controller's cost.
    pid = Comparison("pid", "fixed:0.1")
    pid_loop_per_tick = []
    scenario = load_scenario("dry")
    for index in range(landings):
        landing = spec.landing(index)
        row = run_landing(LandingTask(index, pid, scenario_toml(landing.table), landing.seed))
        ticks = row["realtime_factor"] * row["wall_time_s"] * scenario.controller_rate_hz
        pid_loop_per_tick.append(row["wall_time_s"] / ticks)
    ticks = statistics.median(simulated) * scenario.controller_rate_hz
    t0 = time.perf_counter()
    for _ in range(3):
        ideal_stop(scenario.plant, scenario.plant.initial.brake_onset_s, 30.0,
                   scenario.plant.initial.speed_mps)
    oracle_s = (time.perf_counter() - t0) / 3
    return {
        "landings": landings,
        "simulated_s_per_landing": statistics.median(simulated),
        "task_cpu_s_median": statistics.median(cpu),
        "task_wall_s_median": statistics.median(wall),
        "landings_per_core_s": 1.0 / statistics.median(cpu),
        "realtime_factor_per_core": statistics.median(simulated) / statistics.median(cpu),
        "loop_s_median": statistics.median(loop),
        "loop_realtime_factor": statistics.median(simulated) / statistics.median(loop),
        # Wall-clock split of the task: the lockstep loop, the ideal stop, and the rest (set-up,
        # the trace's arrays, the metrics); on a busy host each is inflated alike.
        "loop_us_per_tick": statistics.median(loop) / ticks * 1e6,
        "pid_loop_us_per_tick": statistics.median(pid_loop_per_tick) * 1e6,
        "ideal_stop_s": oracle_s,
        "rest_of_task_s": statistics.median(wall) - statistics.median(loop) - oracle_s,
    }


def _noop(k: int) -> int:
    return k


def _campaign(spec_path: Path, workers: int, noop_tasks: int) -> dict[str, Any]:
    with dask_client(workers, None) as client, \
            tempfile.TemporaryDirectory(prefix="uavbrake-bench-") as out:
        client.run(lambda: __import__("service.campaign.run"))  # imports done on each worker
        result = run_campaign(spec_path, Path(out), progress=None, report=False,
                              client=client)
        import pyarrow.parquet as pq

        t = pq.read_table(Path(out) / "results.parquet").to_pydict()
        # The engine's own ceiling: tasks that do nothing, all submitted at once.
        t0 = time.perf_counter()
        client.gather(client.map(_noop, range(noop_tasks), pure=False))
        noop_s = time.perf_counter() - t0
    task_wall = statistics.mean(t["task_wall_s"])
    return {"workers": workers, "landings": result.rows, "wall_s": result.wall_s,
            "landings_per_s": result.rows / result.wall_s,
            "task_wall_s_mean": task_wall,
            "overhead_s_per_landing": result.wall_s * workers / result.rows - task_wall,
            "noop_tasks": noop_tasks, "noop_tasks_per_s": noop_tasks / noop_s}


def _fleet_sample(landings: int) -> dict[str, Any]:
    spec = load_spec("fleet")
    cpu: dict[str, list[float]] = {c.case: [] for c in spec.compare}
    simulated = []
    for index in range(landings):
        landing = spec.landing(index)
        text = scenario_toml(landing.table)
        for c in spec.compare:
            row = run_landing(LandingTask(index, c, text, landing.seed))
            cpu[c.case].append(row["task_cpu_s"])
            simulated.append(row["realtime_factor"] * row["wall_time_s"])
    per_row = statistics.mean(v for values in cpu.values() for v in values)
    with tempfile.TemporaryDirectory(prefix="uavbrake-bench-") as out:
        (Path(out) / "scenarios").mkdir()
        t0 = time.perf_counter()
        for index in range(100):
            spec.landing(index)
        draw_s = (time.perf_counter() - t0) / 100
        t0 = time.perf_counter()
        for index in range(100):
            write_scenario(Path(out), spec.landing(index), spec)
        client_s = (time.perf_counter() - t0) / 100
    return {"landings": landings, "rows": landings * len(spec.compare),
            "task_cpu_s_mean_by_case": {k: statistics.mean(v) for k, v in cpu.items()},
            "task_cpu_s_mean": per_row, "simulated_s_mean": statistics.mean(simulated),
            # What the client does per landing: the draw, then the scenario file written.
            "client_draw_s": draw_s, "client_draw_and_file_s": client_s,
            "fleet_core_hours": per_row * spec.landings * len(spec.compare) / 3600.0}


def run(quick: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="uavbrake-bench-") as folder:
        per_core = _per_core(_dry_spec(Path(folder), 4 if quick else 20))
        spec_path = _dry_spec(Path(folder), 12 if quick else 60)
        scaling = [_campaign(spec_path, n, 200 if quick else 2000) for n in (1, 2)]
    return {"per_core": per_core, "scaling": scaling,
            "speedup_2_workers": scaling[1]["landings_per_s"] / scaling[0]["landings_per_s"],
            "fleet_sample": _fleet_sample(3 if quick else 30)}
