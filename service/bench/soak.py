"""``uavbrake bench --only soak``: landings back to back against one long-running service, as
separate processes on the transports of ``uavbrake demo``.

One ``uavbrake service`` process runs through the whole soak, as a deployed daemon does; each
landing is a new ``uavbrake emulator`` process, as a new aircraft touching down (``pre_roll_s``
in the air first, so the service sees the aircraft airborne between two landings and re-arms
its pipeline). MAVLink on UDP loopback, CAN on ``unix_dgram`` (``service.harness.processes``),
so the soak needs neither root nor SocketCAN. The service runs the shipped config at the product's
500 Hz. As root, the service runs SCHED_FIFO ``SERVICE_FIFO_PRIORITY`` and each emulator
``EMULATOR_FIFO_PRIORITY``, as in ``uavbrake bench --only service``; with the hog (the full run
and ``--quick``), one busy-loop process per core at normal priority (``CpuHog``) runs for the
whole soak.

Full run: ``LANDINGS`` landings, the even ones on ``dry``, the odd ones cycling through
``OTHER_SCENARIOS``; landing k has seed k. ``--quick``: ``QUICK_LANDINGS``. Each landing is
compared with the lockstep simulator on the same scenario and seed (run once per pair, before
the soak). Reported per landing: scenario, seed, stop, ratio to the lockstep stop, wheel lock,
the service's loops and deadline misses during the landing (from its log, counted as the daemon
counts them), and the service's resident set after it (``/proc/PID/status`` VmRSS). Over the
soak:

- ``rss_growth_mb_5_to_50``: the service's RSS after landing 50 minus after landing 5 [MB]
  (None with fewer than 50 landings), bound ``MAX_RSS_GROWTH_MB``;
- ``max_wheel_lock_time_s``: the longest lock of any landing, bound 0;
- ``logs_complete``: every log file reads back complete (``read_log``), the loop records are
  one per loop (indices 0, 1, 2, ... with no gap, as many as the service's final ``loops``
  counter), and every landing has its loops in it.

``criteria`` says which of the three hold, ``passed`` whether all that were judged do; a soak
that did not pass keeps its files (``kept``).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.scenario import load_scenario, with_controller_rate
from protocols.mcap_log import TOPIC_EVENT, TOPIC_LOOP, read_log
from service.analysis.analyze import deadline_misses
from service.bench.service import EMULATOR_FIFO_PRIORITY, SERVICE_FIFO_PRIORITY, CpuHog
from service.config import load_service_config
from service.harness.processes import (
    Buses,
    NotifySocket,
    ServiceProcess,
    emulator_argv,
    run_emulator,
)

LANDINGS = 50
"""Landings in a full run."""
QUICK_LANDINGS = 3
"""Landings with ``--quick`` (and in the test suite's short soak)."""
RATE_HZ = 500.0
"""Service and emulator rate [Hz]: the product's (the shipped ``[loop] rate_hz``)."""
OTHER_SCENARIOS = ("wet", "light", "wet-to-dry", "mu-split", "touchdown", "heavy")
"""The odd landings' scenarios, in turn; the even ones land on ``dry``."""
RSS_FROM_LANDING = 5
"""RSS growth is counted from after this landing (1-based): the first landings warm up every
scenario's code path."""
MAX_RSS_GROWTH_MB = 5.0
"""Allowed growth of the service's RSS from landing 5 to landing 50 [MB, 1e6 bytes]."""
LOG_FILE_BYTES: int | None = None
"""The service's ``[log] max_file_bytes`` [bytes]; None: the shipped config's (200 MB, about
40 minutes at 500 Hz, so a full soak writes one file)."""
EMULATOR_TIMEOUT_S = 300.0
"""Longest a landing may take before its emulator is killed [s] (the scenarios stop in 5-9 s
of braking; their ``max_time_s`` is 120 s)."""
MAX_WALL_S = {True: 600.0, False: 2400.0}
"""No landing starts after this much of the soak [s], quick and full; also the hog's limit."""


def scenario_of(k: int) -> str:
    """The scenario of landing ``k`` (0-based): ``dry`` for even k, else ``OTHER_SCENARIOS``
    in turn."""
    return "dry" if k % 2 == 0 else OTHER_SCENARIOS[(k // 2) % len(OTHER_SCENARIOS)]


def service_rss_mb(pid: int) -> float | None:
    """Resident set size of process ``pid`` now [MB] (``/proc/PID/status`` VmRSS); None if it
    has exited (a zombie has no VmRSS)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024 / 1e6
    except FileNotFoundError:
        pass
    return None


def lockstep_stop_m(scenario: str, seed: int) -> float:
    """The lockstep simulator's stop on ``scenario`` with ``seed`` at ``RATE_HZ``, with the
    shipped service config's controller and slip reference (the service's) [m]."""
    from plant_emulator.sim import simulate

    cfg = load_service_config()
    metrics = simulate(with_controller_rate(load_scenario(scenario), RATE_HZ),
                       cfg.controller.name, cfg.slip_reference(), seed).metrics
    return float(metrics["stopping_distance_m"])


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _minutes(seconds: float) -> str:
    return f"{int(seconds // 60)}m{int(seconds % 60):02d}s"


def _progress_line(k: int, landings: int, d: dict[str, Any], elapsed_s: float) -> str:
    """What ``soak`` says after landing ``k`` (0-based) of ``landings``, ``elapsed_s`` in."""
    eta_s = elapsed_s / (k + 1) * (landings - k - 1)
    outcome = (f"{d['stopping_distance_m']:.1f} m (x{d['stop_ratio_to_lockstep']:.3f} of "
               f"lockstep), lock {d['wheel_lock_time_s']:.3f} s" if d["emulator"]
               else f"emulator failed ({d['emulator_exit']})")
    rss = d["service_rss_mb"]
    service = f"service RSS {rss:.1f} MB" if rss is not None else "the service has exited"
    return (f"soak: landing {k + 1} of {landings} ({d['scenario']}, seed {d['seed']}): "
            f"{outcome}, {service}; elapsed {_minutes(elapsed_s)}, ETA {_minutes(eta_s)}")


def soak(landings: int, hog: bool, work: Path, wall_s: float = MAX_WALL_S[False],
         progress: Callable[[str], None] = _stderr) -> dict[str, Any]:
    """``landings`` landings back to back against one service process (with the CPU hog if
    ``hog``), files in ``work``; no landing starts after ``wall_s``. The report (module
    docstring); ``progress(line)`` after each landing."""
    root = os.geteuid() == 0
    service_fifo = SERVICE_FIFO_PRIORITY if root else 0
    emulator_fifo = EMULATOR_FIFO_PRIORITY if root else 0
    plan = [(scenario_of(k), k) for k in range(landings)]
    lockstep = {pair: lockstep_stop_m(*pair) for pair in dict.fromkeys(plan)}
    buses = Buses.on_loopback("unix_dgram", str(work / "can"))
    log_dir = work / "logs"
    out: list[dict[str, Any]] = []
    windows: list[tuple[int, int]] = []
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        cpus = 0
        if hog:
            cpus = len(stack.enter_context(CpuHog(wall_s + EMULATOR_TIMEOUT_S + 60.0)).procs)
            time.sleep(0.5)  # the hogs are spinning before anything is measured
        notify = stack.enter_context(NotifySocket(work / "notify"))
        settings = [f"loop.rate_hz={RATE_HZ:g}", f"loop.sched_fifo_priority={service_fifo}"]
        if LOG_FILE_BYTES is not None:
            settings.append(f"log.max_file_bytes={LOG_FILE_BYTES}")
        service = ServiceProcess(buses, settings, log_dir, notify, work / "service.stderr")
        try:
            service.wait_ready()
            for k, (scenario, seed) in enumerate(plan):
                if time.monotonic() - t0 > wall_s or service.popen.poll() is not None:
                    break
                start_ns = time.monotonic_ns()
                emulator = run_emulator([*emulator_argv(
                    buses, scenario, RATE_HZ, sched_fifo_priority=emulator_fifo),
                    "--seed", str(seed), "--quiet"], EMULATOR_TIMEOUT_S)
                windows.append((start_ns, time.monotonic_ns()))
                rss_mb = service_rss_mb(service.popen.pid)
                out.append(_landing(scenario, seed, emulator.returncode, emulator.stdout,
                                    emulator.stderr, lockstep[(scenario, seed)], rss_mb,
                                    (windows[-1][1] - start_ns) / 1e9))
                progress(_progress_line(k, landings, out[-1], time.monotonic() - t0))
                if rss_mb is None:  # the service has exited: say so below
                    break
        finally:
            # A service that exited by itself is reaped here (ServiceProcess.stop would signal
            # it, and Popen.send_signal reaps it first, out of stop's sight).
            service_exit = service.popen.poll()
            if service_exit is None:
                service_exit = service.stop()
            service_stderr = service.stderr() if service_exit != 0 else None
    log = _read_logs(sorted(log_dir.glob("*.mcap")), windows, RATE_HZ)
    for d, complete, loops, misses in zip(out, log.pop("per_landing_complete"),
                                          log.pop("per_landing_loops"),
                                          log.pop("per_landing_misses"), strict=True):
        d.update(log_complete=complete, loops=loops, deadline_misses=misses,
                 deadline_misses_pct=100.0 * misses / loops if loops else None)
    rss = [d["service_rss_mb"] for d in out]
    growth = rss[LANDINGS - 1] - rss[RSS_FROM_LANDING - 1] \
        if len(rss) >= LANDINGS and None not in rss else None
    locks = [d["wheel_lock_time_s"] for d in out if d["emulator"]]
    ratios = [d["stop_ratio_to_lockstep"] for d in out if d["emulator"]]
    misses_pct = [d["deadline_misses_pct"] for d in out if d["deadline_misses_pct"] is not None]
    all_landed = len(out) == landings and all(d["emulator"] for d in out) \
        and service_exit == 0
    criteria = {
        "no_lock": all_landed and max(locks, default=0.0) == 0.0,
        "logs_complete": all_landed and log["complete"] and all(d["log_complete"] for d in out),
        "rss_growth_below_5_mb": None if growth is None else growth < MAX_RSS_GROWTH_MB,
    }
    return {
        "landings": len(out), "landings_planned": landings, "wall_s": time.monotonic() - t0,
        "rate_hz": RATE_HZ,
        "load": (f"CpuHog: {cpus} busy-loop processes at normal priority, one per core"
                 if hog else "none"),
        "sched_fifo_priority": {"service": service_fifo, "emulator": emulator_fifo},
        "transports": "MAVLink udp 127.0.0.1, CAN unix_dgram",
        "service_exit": service_exit,
        "service_stderr": service_stderr,
        "rss_growth_mb_5_to_50": growth,
        "max_wheel_lock_time_s": max(locks, default=None),
        "logs_complete": criteria["logs_complete"],
        "all_stopped": all_landed and all(d["stopped"] for d in out),
        "worst_stop_ratio": max(ratios, key=lambda r: abs(r - 1.0), default=None),
        "max_deadline_misses_pct": max(misses_pct, default=None),
        "log": log,
        "criteria": criteria,
        "passed": all(v for v in criteria.values() if v is not None),
        "bounds": {"max_wheel_lock_time_s": 0.0, "max_rss_growth_mb": MAX_RSS_GROWTH_MB,
                   "rss_from_landing": RSS_FROM_LANDING, "rss_to_landing": LANDINGS},
        "per_landing": out,
    }


def _landing(scenario: str, seed: int, exit_status: int, stdout: str, stderr: str,
             lockstep_m: float, rss_mb: float | None, wall_s: float) -> dict[str, Any]:
    """One landing's figures from its emulator's output (the log's come later)."""
    emulator = json.loads(stdout) if exit_status == 0 else None
    head = {"scenario": scenario, "seed": seed, "emulator_exit": exit_status,
            "emulator": emulator is not None, "lockstep_stopping_distance_m": lockstep_m,
            "service_rss_mb": rss_mb, "wall_s": wall_s}
    if emulator is None:
        return {**head, "stopped": False, "stopping_distance_m": None,
                "stop_ratio_to_lockstep": None, "wheel_lock_time_s": None,
                "error": stderr[-2000:]}
    return {**head, "stopped": emulator["stopped"],
            "stopping_distance_m": emulator["stopping_distance_m"],
            "stop_ratio_to_lockstep": emulator["stopping_distance_m"] / lockstep_m,
            "wheel_lock_time_s": emulator["wheel_lock_time_s"],
            "stopping_time_s": emulator["stopping_time_s"],
            "emulator_ticks": emulator["ticks"], "emulator_late_ticks": emulator["late_ticks"]}


def _read_logs(paths: list[Path], windows: list[tuple[int, int]], rate_hz: float
               ) -> dict[str, Any]:
    """The service's log files, one at a time: whether each reads back complete, whether the
    loop records are one per loop (indices 0..N-1, N the final ``loops`` counter), and per
    landing window (monotonic ns, as the records' ``start_ns``): whether its records are
    there without a gap, how many loops ran and how many missed their deadline."""
    index, start_ns, lateness_us, compute_us = [], [], [], []
    files_complete, counted_loops = [], None
    for path in paths:
        msgs, loss = read_log(path)
        files_complete.append(loss.complete)
        for m in msgs.get(TOPIC_LOOP, []):
            loop = m.data["loop"]
            index.append(loop["index"])
            start_ns.append(loop["start_ns"])
            lateness_us.append(loop["lateness_us"])
            compute_us.append(loop["compute_us"])
        for e in msgs.get(TOPIC_EVENT, []):
            if e.data["source"] == "counters":
                found = re.search(r"\bloops=(\d+)", e.data["text"])
                counted_loops = int(found.group(1)) if found else None
        del msgs
    idx = np.asarray(index, dtype=np.int64)
    t_ns = np.asarray(start_ns, dtype=np.int64)
    late = np.asarray(lateness_us, dtype=float)
    compute = np.asarray(compute_us, dtype=float)
    one_per_loop = bool(idx.size and counted_loops == idx.size
                        and np.array_equal(idx, np.arange(idx.size)))
    period_us = 1e6 / rate_hz
    per_complete, per_loops, per_misses = [], [], []
    for begin_ns, end_ns in windows:
        sel = (t_ns >= begin_ns) & (t_ns <= end_ns)
        i = idx[sel]
        per_complete.append(bool(i.size and all(files_complete)
                                 and np.all(np.diff(i) == 1)))
        per_loops.append(int(i.size))
        per_misses.append(deadline_misses(late[sel], compute[sel], period_us))
    return {"files": len(paths), "files_complete": sum(files_complete),
            "loop_records": int(idx.size), "service_loops": counted_loops,
            "one_record_per_loop": one_per_loop,
            "complete": bool(paths) and all(files_complete) and one_per_loop,
            "per_landing_complete": per_complete, "per_landing_loops": per_loops,
            "per_landing_misses": per_misses}


def run(quick: bool) -> dict[str, Any]:
    """The ``uavbrake bench`` section: ``LANDINGS`` (``QUICK_LANDINGS``) landings with the hog;
    progress on stderr. A soak that did not pass keeps its directory (the service's log and
    stderr), named under ``kept``; one that passed leaves nothing."""
    # A short directory: the unix_dgram bus's socket paths must fit in 107 bytes.
    work = Path(tempfile.mkdtemp(prefix="uavbrake-soak-"))
    result: dict[str, Any] = {}
    try:
        result = soak(QUICK_LANDINGS if quick else LANDINGS, hog=True, work=work,
                      wall_s=MAX_WALL_S[quick])
    finally:
        if result.get("passed"):
            shutil.rmtree(work, ignore_errors=True)
        else:
            _stderr(f"soak: not passed; its files are kept in {work}")
    return {**result, "kept": None if result.get("passed") else str(work)}
