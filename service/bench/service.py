"""``uavbrake bench --only service``: the daemon against the emulator, as separate processes.

At 500 Hz and 1 kHz, three variants each: SCHED_OTHER; SCHED_FIFO 50; SCHED_FIFO 50 beside a
CPU hog (one busy-loop process per core at normal priority, started and stopped by the bench).
Each variant is one emulator-in-the-loop landing (``ice`` for 60 s of braking; ``dry``, about
8 s, with ``--quick``), and just before it, in the same invocation, at the same rate, under the
same scheduling and load, the platform's floor: a bare CPython loop that only sleeps to an
absolute deadline and burns ``FLOOR_COMPUTE_US`` (what ``rt-floor`` measures). From the
service's own log: loop lateness, deadline misses (a loop whose work ends after its next
deadline, as the daemon and the floor count it), status-to-command latency (from the kernel's
receive stamp of a wheel's EMA status to the send of the loop's last command: the status's age
at the loop start plus the loop's ``command_us``), compute time, CPU per thread
and the log writer's share, peak RSS, time to READY=1; and the stop against the lockstep
simulator on the same scenario, rate and seed.

The two processes meet on MAVLink over UDP loopback and CAN on ``unix_dgram``, so the bench
needs neither root nor SocketCAN; the SCHED_FIFO variants need root and are reported as
skipped without it.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from protocols.mcap_log import TOPIC_EVENT, TOPIC_LOOP, read_log
from service.analysis.analyze import deadline_misses
from service.core.modes import Mode
from service.harness.processes import (
    Buses,
    NotifySocket,
    ServiceProcess,
    emulator_argv,
    run_emulator,
)
from service.runtime.realtime import collection_paused

EMULATOR_TIMEOUT_S = 900.0
EMULATOR_FIFO_PRIORITY = 40
"""As root the emulator always runs SCHED_FIFO, so the figures are the service's, not the
emulator's."""
SERVICE_FIFO_PRIORITY = 50
FLOOR_COMPUTE_US = 300.0
"""The floor loop's compute per loop [us]: the top of rt-floor's 100-300 us, about the
service's median compute at 500 Hz (263-270 us, docs/profile.md)."""
FLOOR_S = {True: 4.0, False: 10.0}
"""How long the floor loop runs, quick and full [s]."""
VARIANTS = ((0, "none"), (SERVICE_FIFO_PRIORITY, "none"), (SERVICE_FIFO_PRIORITY, "hog"))
"""(SCHED_FIFO priority, load) of the runs at each rate."""


def floor_loop(rate_hz: float, compute_us: float, fifo: int, loops: int) -> dict[str, Any]:
    """The platform's floor (``rt-floor``): sleep to an absolute deadline, burn ``compute_us``,
    ``loops`` times; a miss is a loop whose work ends after its next deadline."""
    if fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
    with collection_paused():
        period_ns = 1e9 / rate_hz
        due_ns = time.perf_counter_ns() + period_ns
        lateness_us, misses = [], 0
        for _ in range(loops):
            now_ns = time.perf_counter_ns()
            if due_ns > now_ns:
                time.sleep((due_ns - now_ns) / 1e9)
            start_ns = time.perf_counter_ns()
            lateness_us.append((start_ns - due_ns) / 1e3)
            stop_ns = start_ns + compute_us * 1e3
            while time.perf_counter_ns() < stop_ns:
                pass
            due_ns += period_ns
            if time.perf_counter_ns() > due_ns:
                misses += 1
    return {"rate_hz": rate_hz, "compute_us": compute_us, "sched_fifo_priority": fifo,
            "loops": loops, "deadline_misses_pct": 100.0 * misses / loops,
            "lateness_us": _percentiles(lateness_us)}


class CpuHog:
    """One busy-loop process per core at normal priority, for at most ``limit_s``; a context
    manager that stops them on the way out."""

    def __init__(self, limit_s: float) -> None:
        code = (f"import time\nend = time.monotonic() + {limit_s}\n"
                "while time.monotonic() < end: pass")
        self.procs = [subprocess.Popen([sys.executable, "-c", code])
                      for _ in range(os.cpu_count() or 1)]

    def __enter__(self) -> CpuHog:
        return self

    def __exit__(self, *exc: object) -> None:
        for proc in self.procs:
            proc.terminate()
        for proc in self.procs:
            proc.wait()


def _percentiles(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "p99_9": float(np.percentile(a, 99.9)), "max": float(a.max())}


def status_to_command_us(loops: list[dict[str, Any]]) -> list[float]:
    """Per EMA status, from its kernel receive stamp to the last command of the first loop that
    used it [us] (its age at that loop's start plus the loop's ``command_us``). A status that a
    later loop uses again (the loop ran on the timeout, or the EMA fell silent at the end of the
    landing) is counted once: its receive time is the same in both loops."""
    out: list[float] = []
    last_rx_s: dict[int, float] = {}
    for r in loops:
        for w, wheel in enumerate(r["wheels"]):
            age_s = wheel.get("ema_age_s")
            if age_s is None or not math.isfinite(age_s):
                continue
            rx_s = r["t_s"] - age_s
            if abs(rx_s - last_rx_s.get(w, math.nan)) < 1e-7:
                continue
            last_rx_s[w] = rx_s
            out.append(age_s * 1e6 + r["loop"]["command_us"])
    return out


def _one_run(work: Path, scenario: str, rate_hz: float, fifo: int) -> dict[str, Any]:
    """Start the service, wait for READY, land once, stop, measure."""
    buses = Buses.on_loopback("unix_dgram", str(work / "can"))
    emulator_fifo = EMULATOR_FIFO_PRIORITY if os.geteuid() == 0 else 0
    with NotifySocket(work / "notify") as notify:
        service = ServiceProcess(buses, [f"loop.rate_hz={rate_hz}",
                                         f"loop.sched_fifo_priority={fifo}"],
                                 work / "logs", notify, work / "service.err")
        try:
            ready_s = service.wait_ready()
            emulator = run_emulator(emulator_argv(
                buses, scenario, rate_hz, sched_fifo_priority=emulator_fifo),
                EMULATOR_TIMEOUT_S)
        finally:
            service.stop()
    usage = service.rusage
    if usage is None:
        raise RuntimeError(f"no resource usage: the service was reaped before stop(): "
                           f"{service.stderr()}")
    (log,) = sorted((work / "logs").glob("*.mcap"))
    msgs, loss = read_log(log)
    loops = [m.data for m in msgs[TOPIC_LOOP]]
    braking = [r for r in loops if r["aircraft"]["mode"] in (Mode.BRAKING, Mode.LOW_SPEED)]
    period_us = 1e6 / rate_hz
    lateness = [r["loop"]["lateness_us"] for r in braking]
    latency = status_to_command_us(braking)
    cpu: dict[str, float] = {}
    for e in msgs.get(TOPIC_EVENT, []):
        if e.data["source"] == "cpu":
            cpu = {k: float(v) for k, v in re.findall(r"(\S+)=([\d.]+)", e.data["text"])}
    total_cpu = usage.ru_utime + usage.ru_stime
    return {
        "scenario": scenario, "rate_hz": rate_hz, "sched_fifo_priority": fifo,
        "service_exit": service.popen.returncode, "emulator_exit": emulator.returncode,
        "emulator": json.loads(emulator.stdout) if emulator.returncode == 0 else None,
        "braking_loops": len(braking),
        "lateness_us": _percentiles(lateness),
        "deadline_misses_pct": 100.0 * deadline_misses(
            np.asarray(lateness, dtype=float),
            np.asarray([r["loop"]["compute_us"] for r in braking], dtype=float), period_us)
        / max(len(lateness), 1),
        "status_to_command_us": _percentiles(latency),
        "compute_us": _percentiles([r["loop"]["compute_us"] for r in braking]),
        "cpu_s": {"total": total_cpu, **cpu},
        "cpu_pct_of_one_core": 100.0 * total_cpu / max(loops[-1]["t_s"], 1e-9),
        "log_writer_share_pct": 100.0 * cpu.get("log_writer", 0.0) / max(total_cpu, 1e-9),
        "peak_rss_mib": usage.ru_maxrss / 1024.0,
        "start_to_ready_s": ready_s,
        "log_complete": loss.complete,
    }


def _lockstep_stop_m(scenario: str, rate_hz: float) -> float:
    """The lockstep simulator's stop on ``scenario`` at ``rate_hz``, seed 0, with the shipped
    service config's controller (the emulator's seed and the service's controller)."""
    from plant_emulator.scenario import load_scenario, with_controller_rate
    from plant_emulator.sim import simulate
    from service.config import load_service_config

    cfg = load_service_config()
    metrics = simulate(with_controller_rate(load_scenario(scenario), rate_hz),
                       cfg.controller.name, cfg.slip_reference(), 0).metrics
    return float(metrics["stopping_distance_m"])


def run(quick: bool) -> dict[str, Any]:
    scenario = "dry" if quick else "ice"
    results: list[dict[str, Any]] = []
    for rate in (500.0, 1000.0):
        lockstep_m = _lockstep_stop_m(scenario, rate)
        for fifo, load in VARIANTS:
            head: dict[str, Any] = {"rate_hz": rate, "sched_fifo_priority": fifo, "load": load}
            if fifo and os.geteuid() != 0:
                results.append({**head, "skipped": "SCHED_FIFO needs root"})
                continue
            hog_limit_s = FLOOR_S[quick] + (60.0 if quick else 300.0)
            with tempfile.TemporaryDirectory(prefix="uavbrake-bench-") as tmp, \
                    (CpuHog(hog_limit_s) if load == "hog" else contextlib.nullcontext()):
                if load == "hog":
                    time.sleep(0.5)  # the hogs are spinning before anything is measured
                floor = subprocess.run(
                    [sys.executable, "-m", "service.bench.service", "floor", str(rate),
                     str(FLOOR_COMPUTE_US), str(fifo), str(int(FLOOR_S[quick] * rate))],
                    capture_output=True, text=True, timeout=600, check=False)
                r = subprocess.run(
                    [sys.executable, "-m", "service.bench.service", "landing", tmp,
                     scenario, str(rate), str(fifo)], capture_output=True, text=True,
                    timeout=1200, check=False)
            if r.returncode != 0:
                results.append({**head, "error": r.stderr[-2000:]})
                continue
            out = json.loads(r.stdout.strip().splitlines()[-1])
            emulator = out.get("emulator") or {}
            stop_m = emulator.get("stopping_distance_m")
            results.append({**head, **out, "lockstep_stopping_distance_m": lockstep_m,
                            "stop_ratio_to_lockstep": stop_m / lockstep_m if stop_m else None,
                            "floor": json.loads(floor.stdout) if floor.returncode == 0
                            else {"error": floor.stderr[-2000:]}})
    own = resource.getrusage(resource.RUSAGE_SELF)
    return {"runs": results, "bench_process_peak_rss_mib": own.ru_maxrss / 1024.0}


if __name__ == "__main__":
    if sys.argv[1] == "floor":
        print(json.dumps(floor_loop(float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]),
                                    int(sys.argv[5]))))
    else:
        print(json.dumps(_one_run(Path(sys.argv[2]), sys.argv[3], float(sys.argv[4]),
                                  int(sys.argv[5]))))
