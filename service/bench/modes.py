"""Benchmark of the brake modes (docs/service.md#brake-modes), each landing judged on the plant's
truth: ``decel`` targets on every library scenario (mean deceleration, RMS error from 1 s after
the onset to the stop, lock), targets a surface cannot give against ``max``, ``manual``'s
clamp force against the demanded one, ``manual:1``'s locks, the fastest change of clamp
force over 10 ms while a change of mode ramps it, rejected take-offs above and below the
minimum speed against ``max`` from the same instant, and ``stop-at`` points beyond and short of
the oracle's stop (GNSS position noise at its default). Lockstep; without ``--quick`` also one
emulator-in-the-loop landing in real time against its lockstep twin."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.scenario import available, load_scenario, rejected_take_off
from plant_emulator.sim import SimResult, nominal_model, simulate
from service.config import load_service_config
from service.core.brake_modes import parse_timeline

DECEL_TARGETS = ("decel:low", "decel:3", "decel:high")
BEYOND = (("dry", "decel:12"), ("wet", "decel:9"), ("snow", "decel:medium"),
          ("ice", "decel:low"), ("dry-ice-patch", "decel:12"))
"""(scenario, a target its surface cannot give everywhere)."""
MANUAL_DEMAND = 0.3
TRANSITIONS = ("max,decel:3@3", "decel:3,max@3", "decel:medium,manual:0.2@3",
               "manual:0.2,decel:high@3", "manual:1,decel:low@3")
TRANSITION_AT_S = 3.0
WINDOW_S = 0.01
"""The force-rate window [s]."""
REAL_TIME = ("wet", "decel:medium,max@4")
STOP_AT_SCENARIOS = ("dry", "wet", "wet-to-dry")
STOP_AT_BEYOND = (1.1, 2.0, 0.5)
"""Stop points, as multiples of the oracle's stop beyond the onset (0.5: short of it)."""
RTO_CASES = ((40.0, 1.0), (40.0, 0.3), (20.0, 0.3))
"""(the reject's speed [m/s], its demand): above the shipped minimum speed (30 m/s), and
below it."""


def land(scenario: str, modes: str) -> SimResult:
    return simulate(load_scenario(scenario), brake_modes=parse_timeline(modes),
                    record_state=False)


def worst_mode_rate_n_per_s(r: SimResult, after_s: float) -> float:
    """The fastest change of clamp force over any ``WINDOW_S`` window from ``after_s`` after
    the brake onset, among the windows in which the mode commanded the wheel throughout (a
    finite ceiling and not the anti-skid's command: its own releases and re-applications
    aside) [N/s]; 0 without such a window."""
    t, force = r.trace["t_s"], r.trace["clamp_force_n"]
    ceiling, antiskid = r.trace["force_ceiling_n"], r.trace["antiskid"].astype(bool)
    onset_s = float(t[np.argmax(r.trace["mode"][:, 0] != "STANDBY")])
    n = max(1, round(WINDOW_S / float(t[1] - t[0])))
    worst = 0.0
    for w in range(force.shape[1]):
        rate = np.abs(force[n:, w] - force[:-n, w]) / (t[n:] - t[:-n])
        commanded = np.isfinite(ceiling[:, w]) & ~antiskid[:, w]
        across = np.lib.stride_tricks.sliding_window_view(commanded, n + 1).all(axis=1)
        chosen = across & (t[n:] > onset_s + after_s)
        if np.any(chosen):
            worst = max(worst, float(np.max(rate[chosen])))
    return worst


def manual_force_error(r: SimResult, scenario: str, demand: float) -> float:
    """The largest clamp-force error in steady ``manual`` braking (BRAKING from 1 s after its
    start), as a share of the demanded force [-]."""
    t, force = r.trace["t_s"], r.trace["clamp_force_n"]
    target = demand * nominal_model(load_scenario(scenario).plant).stall_clamp_force_n
    braking = r.trace["mode"][:, 0] == "BRAKING"
    steady = braking & (t > float(t[np.argmax(braking)]) + 1.0)
    return float(np.max(np.abs(force[steady] - target)) / target)


def _row(r: SimResult) -> dict[str, Any]:
    m = r.metrics
    return {"mean_deceleration_mps2": m["mean_deceleration_mps2"],
            "deceleration_rms_error_mps2": m["deceleration_rms_error_mps2"],
            "wheel_lock_time_s": m["wheel_lock_time_s"],
            "braking_efficiency": m["braking_efficiency"],
            "stopping_distance_m": m["stopping_distance_m"]}


def _decel(scenarios: list[str]) -> Iterator[dict[str, Any]]:
    for scenario in scenarios:
        for mode in DECEL_TARGETS:
            yield {"scenario": scenario, "brake_mode": mode, **_row(land(scenario, mode))}


def run(quick: bool) -> dict[str, Any]:
    scenarios = ["dry", "wet"] if quick else available()
    beyond = []
    for scenario, mode in BEYOND[:2] if quick else BEYOND:
        maximum = land(scenario, "max").metrics["braking_efficiency"]
        row = _row(land(scenario, mode))
        beyond.append({"scenario": scenario, "brake_mode": mode, **row,
                       "max_efficiency": maximum,
                       "efficiency_below_max": maximum - row["braking_efficiency"]})
    manual = [{"scenario": s, "demand": MANUAL_DEMAND,
               "force_error_max": manual_force_error(land(s, f"manual:{MANUAL_DEMAND}"), s,
                                                     MANUAL_DEMAND)} for s in ("dry", "wet")]
    full = [{"scenario": s, "wheel_lock_time_s":
             land(s, "manual:1").metrics["wheel_lock_time_s"]}
            for s in (["dry"] if quick else ["dry", "ice", "wet-to-dry", "mu-split"])]
    transitions = []
    for scenario in ("dry", "wet"):
        for modes in TRANSITIONS[:2] if quick else TRANSITIONS:
            r = land(scenario, modes)
            transitions.append({"scenario": scenario, "brake_mode": modes,
                                "worst_force_rate_n_per_s":
                                    worst_mode_rate_n_per_s(r, TRANSITION_AT_S),
                                "wheel_lock_time_s": r.metrics["wheel_lock_time_s"]})
    rto = []
    for scenario in ("dry", "wet"):
        for speed_mps, demand in RTO_CASES:
            case = rejected_take_off(load_scenario(scenario), speed_mps, demand)
            got = simulate(case, record_state=False).metrics
            m = simulate(case, brake_modes=parse_timeline("max"), record_state=False).metrics
            rto.append({"scenario": scenario, "speed_mps": speed_mps, "demand": demand,
                        "stopping_distance_m": got["stopping_distance_m"],
                        "max_stopping_distance_m": m["stopping_distance_m"],
                        "distance_vs_max": got["stopping_distance_m"]
                        / m["stopping_distance_m"] - 1.0,
                        "wheel_lock_time_s": got["wheel_lock_time_s"]})
    stop_at = []
    for scenario in STOP_AT_SCENARIOS[:1] if quick else STOP_AT_SCENARIOS:
        s = load_scenario(scenario)
        reference = simulate(s, record_state=False).metrics
        onset_m = reference["stop_position_m"] - reference["stopping_distance_m"]
        for factor in STOP_AT_BEYOND:
            target_m = onset_m + factor * reference["ideal_stopping_distance_m"]
            got = simulate(s, brake_modes=parse_timeline(f"stop-at:{target_m:.1f}"),
                           record_state=False).metrics
            stop_at.append({"scenario": scenario, "target_m": target_m,
                            "beyond_the_oracle": factor,
                            "stop_position_m": got["stop_position_m"],
                            "error_m": got["stop_position_m"] - target_m,
                            "max_stop_position_m": reference["stop_position_m"],
                            "wheel_lock_time_s": got["wheel_lock_time_s"]})
    out: dict[str, Any] = {
        "side": "lockstep", "rate_limit_n_per_s": load_service_config().modes.force_rate_n_per_s,
        "decel": list(_decel(scenarios)), "beyond_the_surface": beyond,
        "manual_force": manual, "manual_full_demand": full, "transitions": transitions,
        "rto": rto, "stop_at": stop_at}
    if not quick:
        out["real_time"] = real_time(*REAL_TIME)
    return out


def real_time(scenario_name: str, modes: str) -> dict[str, Any]:
    """One emulator-in-the-loop landing in real time (threads, one process) with the modes the
    emulator's BRAKE_COMMAND asks for, against its lockstep twin."""
    from service.harness.in_process import run_landing

    cfg = load_service_config()
    scenario = load_scenario(scenario_name)
    timeline = parse_timeline(modes)
    with tempfile.TemporaryDirectory() as tmp:
        e = run_landing(scenario, cfg, Path(tmp), brake_modes=timeline).emulator
    twin = simulate(scenario, cfg.controller.name, cfg.slip_reference(), service_config=cfg,
                    brake_modes=timeline).metrics
    return {"side": "real time (threads)", "scenario": scenario_name, "brake_mode": modes,
            "stopping_distance_m": e.stopping_distance_m,
            "lockstep_stopping_distance_m": twin["stopping_distance_m"],
            "distance_vs_lockstep": e.stopping_distance_m / twin["stopping_distance_m"] - 1.0,
            "wheel_lock_time_s": e.wheel_lock_time_s,
            "lockstep_wheel_lock_time_s": twin["wheel_lock_time_s"]}


def summary(result: dict[str, Any]) -> list[str]:
    """The tables as text."""
    lines = [f"  brake modes ({result['side']}; rate limit "
             f"{result['rate_limit_n_per_s'] / 1000:g} kN/s)",
             "  decel                  scenario        mean m/s^2  RMS m/s^2  lock s"]
    for r in result["decel"]:
        lines.append(f"  {r['brake_mode']:<22} {r['scenario']:<15} "
                     f"{_fmt(r['mean_deceleration_mps2'])}  "
                     f"{_fmt(r['deceleration_rms_error_mps2'])}  {r['wheel_lock_time_s']:.3f}")
    lines.append("  beyond the surface     scenario        efficiency  max    lock s")
    for r in result["beyond_the_surface"]:
        lines.append(f"  {r['brake_mode']:<22} {r['scenario']:<15} "
                     f"{r['braking_efficiency']:.4f}      {r['max_efficiency']:.4f} "
                     f"{r['wheel_lock_time_s']:.3f}")
    for r in result["manual_force"]:
        lines.append(f"  manual:{r['demand']:g} on {r['scenario']}: clamp force within "
                     f"{r['force_error_max'] * 100:.2f} % of the demanded")
    for r in result["manual_full_demand"]:
        lines.append(f"  manual:1 on {r['scenario']}: lock {r['wheel_lock_time_s']:.3f} s")
    for r in result["transitions"]:
        lines.append(f"  {r['brake_mode']:<28} {r['scenario']:<5} fastest "
                     f"{r['worst_force_rate_n_per_s'] / 1000:.1f} kN/s over 10 ms, lock "
                     f"{r['wheel_lock_time_s']:.3f} s")
    for r in result["rto"]:
        lines.append(f"  rto:{r['demand']:g} at {r['speed_mps']:g} m/s on {r['scenario']}: "
                     f"{r['stopping_distance_m']:.1f} m against max's "
                     f"{r['max_stopping_distance_m']:.1f} m "
                     f"({r['distance_vs_max'] * 100:+.1f} %), lock "
                     f"{r['wheel_lock_time_s']:.3f} s")
    for r in result["stop_at"]:
        lines.append(f"  stop-at {r['target_m']:.1f} m ({r['beyond_the_oracle']:g} x the "
                     f"oracle) on {r['scenario']}: stopped at {r['stop_position_m']:.1f} m "
                     f"({r['error_m']:+.1f} m; max stops at {r['max_stop_position_m']:.1f} m), "
                     f"lock {r['wheel_lock_time_s']:.3f} s")
    rt = result.get("real_time")
    if rt:
        lines.append(f"  real time: {rt['brake_mode']} on {rt['scenario']}: "
                     f"{rt['stopping_distance_m']:.1f} m vs lockstep "
                     f"{rt['lockstep_stopping_distance_m']:.1f} m "
                     f"({rt['distance_vs_lockstep'] * 100:+.2f} %), lock "
                     f"{rt['wheel_lock_time_s']:.3f} s")
    return lines


def _fmt(value: float | None) -> str:
    return "    -     " if value is None else f"{value:10.3f}"
