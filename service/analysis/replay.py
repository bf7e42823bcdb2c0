"""``uavbrake replay``: a controller change checked against logged landings before it flies.

**Open loop** (``replay_open_loop``): the logged measurements of every loop in which a wheel was
BRAKING (reference speed, acceleration, wheel speed, motor current, clamp force, motor speed)
go through a fresh controller per wheel, stepped with the producer's ``dt_s``; its current
commands are compared with the logged ones (RMS and max difference per wheel). The pipeline
steps a controller only in BRAKING and not in the loops where locked-wheel protection released
the wheel (logged as BRAKING with a null slip reference), so neither does the replay.

**Closed loop** (``replay_closed_loop``): the landing re-simulated from the run record's plant
(aircraft, initial conditions, runway, sensor seed) with the chosen controller, through
``plant_emulator.sim.simulate``; the outcome is compared metric by metric with the log's own.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.scenario import Scenario, load_scenario
from plant_emulator.sim import nominal_model, simulate
from protocols.errors import ConfigError, ProtocolError
from service.analysis.analyze import METRIC_KEYS, json_safe, log_metrics
from service.analysis.log_import import load_trace
from service.analysis.trace import LogTrace, control_period_s, plant_from_summary
from service.core import controllers
from service.core.controllers.base import NominalModel, SlipReference, WheelInput
from service.core.modes import Mode

REPRODUCTION_TOLERANCE_A = 1e-9
"""Largest command difference [A] that counts as reproducing the log. The replay should be
bit-exact: JSON keeps every finite float exactly (Python writes the shortest repr that reads
back to the same double), the controller is deterministic and stepped on the same loops with the
same ``dt_s``; the margin only absorbs a producer that rounds its log values."""


def _model(trace: LogTrace) -> NominalModel:
    """What the producing controller knew: the logged plant's nominal model (sim, emulator),
    else the service config's ``[model]`` (a flight: the daemon's own)."""
    if trace.plant:
        return nominal_model(plant_from_summary(trace.plant))
    from service.config import load_service_config
    return load_service_config().model


def _gains(trace: LogTrace, controller: str, overrides: Mapping[str, Any] | None
           ) -> dict[str, Any]:
    """The logged gains when replaying the logged controller, then ``overrides``."""
    run = trace.run or {}
    base = dict(run.get("gains") or {}) if run.get("controller") == controller else {}
    return {**base, **(overrides or {})}


def _slip_reference(trace: LogTrace, text: str | None) -> SlipReference:
    if text is None:
        text = (trace.run or {}).get("slip_reference")
        if text is None:
            raise ConfigError(f"{trace.path}: no logged slip reference; pass --slip-reference")
    return SlipReference.parse(str(text))


def replay_open_loop(trace: LogTrace, controller: str,
                     overrides: Mapping[str, Any] | None = None,
                     slip_reference: str | None = None) -> dict[str, Any]:
    """Replay the logged measurements through ``controller``; returns per-wheel comparison
    ``{steps, lock_release_loops, nonfinite_input_loops, rms_difference_a,
    max_abs_difference_a, t_at_max_s}`` and ``replayed_current_a`` ([n, w], NaN where not
    stepped). Raises ConfigError for an unusable log or controller."""
    if trace.kind != "mcap":
        raise ConfigError(f"{trace.path}: replay needs an MCAP loop log (a {trace.kind} "
                          "carries no per-loop measurements)")
    needed = ("wheel_speed_radps", "motor_current_a", "clamp_force_n", "motor_speed_radps",
              "current_cmd_a", "slip_reference")
    if len(trace.t_s) == 0 or any(k not in trace.wheels for k in needed):
        raise ConfigError(f"{trace.path}: no loop records to replay")
    dt_s = control_period_s(trace)
    model = _model(trace)
    ref = _slip_reference(trace, slip_reference)
    gains = _gains(trace, controller, overrides)
    ctrls = [controllers.create(controller, model, ref, gains) for _ in range(trace.n_wheels)]
    wh = trace.wheels
    replayed = np.full((len(trace.t_s), trace.n_wheels), np.nan)
    per_wheel = []
    for w, ctrl in enumerate(ctrls):
        lock_releases = nonfinite = 0
        braking = np.nonzero(trace.mode[:, w] == Mode.BRAKING)[0]
        for k in braking:
            if math.isnan(wh["slip_reference"][k, w]):
                lock_releases += 1  # the pipeline released the wheel without stepping it
                continue
            # The wheel speed the controller saw: the pipeline scales the measured one by the
            # wheel's calibrated rolling radius, which the logged slip (eq. 2 on the scaled
            # speed) carries: omega = v (1 - slip) / R_nom.
            omega = wh["wheel_speed_radps"][k, w]
            if "slip" in wh and math.isfinite(wh["slip"][k, w]) and trace.speed_mps[k] > 0.0:
                omega = trace.speed_mps[k] * (1.0 - wh["slip"][k, w]) / model.wheel_radius_m
            values = (trace.speed_mps[k], trace.accel_mps2[k], omega,
                      wh["motor_current_a"][k, w], wh["clamp_force_n"][k, w],
                      wh["motor_speed_radps"][k, w])
            if not all(math.isfinite(x) for x in values):
                nonfinite += 1  # a null in the log: the loop cannot be fed again
                continue
            cmd = ctrl.step(WheelInput(*(float(x) for x in values)), dt_s)
            replayed[k, w] = cmd.current_a
        diff = replayed[:, w] - wh["current_cmd_a"][:, w]
        ok = np.isfinite(diff)
        steps = int(np.count_nonzero(ok))
        entry: dict[str, Any] = {"wheel": w, "steps": steps, "lock_release_loops": lock_releases,
                                 "nonfinite_input_loops": nonfinite}
        if steps:
            j = int(np.argmax(np.where(ok, np.abs(diff), -1.0)))
            entry.update(rms_difference_a=float(np.sqrt(np.mean(diff[ok] ** 2))),
                         max_abs_difference_a=float(abs(diff[j])), t_at_max_s=float(trace.t_s[j]))
        per_wheel.append(entry)
    reproduced = all(e.get("max_abs_difference_a", 0.0) <= REPRODUCTION_TOLERANCE_A
                     for e in per_wheel)
    missing = 0
    if trace.loop_index is not None and trace.loop_index.size > 1:
        steps_ = np.diff(np.nan_to_num(trace.loop_index))
        missing = int(np.sum(np.where(steps_ > 1, steps_ - 1, 0)))
    param_events = [e for e in trace.events if e.get("source") == "param"]
    return {"controller": controller, "logged_controller": (trace.run or {}).get("controller"),
            "gains": gains, "slip_reference": str(ref), "dt_s": dt_s, "wheels": per_wheel,
            "reproduces_log": reproduced, "tolerance_a": REPRODUCTION_TOLERANCE_A,
            "missing_loop_records": missing, "in_flight_gain_changes": len(param_events),
            "caveats": ([f"{missing} loop records missing: the controller state diverges "
                         "from the log after each gap"] if missing else [])
            + ([f"{len(param_events)} gain change(s) in flight; the replay keeps the "
                "starting gains"] if param_events else []),
            "replayed_current_a": replayed}


def replay_closed_loop(trace: LogTrace, controller: str,
                       overrides: Mapping[str, Any] | None = None,
                       slip_reference: str | None = None,
                       scenario: str | None = None) -> dict[str, Any]:
    """Re-simulate the logged landing with ``controller``: the run record's plant, or
    ``scenario`` (a name or .toml) for a log without one. Returns ``{logged, replayed,
    difference}`` over ``METRIC_KEYS``."""
    run = trace.run or {}
    if scenario is not None:
        plant = load_scenario(scenario).plant
    elif trace.plant:
        plant = plant_from_summary(trace.plant)
    else:
        raise ConfigError(f"{trace.path}: no plant in the run record (a flight log); pass "
                          "--scenario NAME to re-simulate on a scenario's plant and runway")
    if not run.get("rate_hz"):
        raise ConfigError(f"{trace.path}: no run record with rate_hz")
    ref = _slip_reference(trace, slip_reference)
    duration_s = float(trace.t_s[-1]) if len(trace.t_s) else 0.0
    sc = Scenario(name=str(run.get("scenario") or trace.label),
                  description=f"closed-loop replay of {trace.path}", plant=plant,
                  controller_rate_hz=float(run["rate_hz"]), slip_reference=ref,
                  max_time_s=max(120.0, 2.0 * duration_s))
    gains = _gains(trace, controller, overrides)
    result = simulate(sc, controller, ref, int(run.get("seed") or 0), gains)
    logged = log_metrics(trace)
    replayed = {k: result.metrics[k] for k in METRIC_KEYS}
    difference = {k: replayed[k] - logged[k] for k in METRIC_KEYS
                  if isinstance(logged.get(k), float) and isinstance(replayed[k], float)}
    return {"controller": controller, "gains": gains, "slip_reference": str(ref),
            "seed": int(run.get("seed") or 0),
            "plant_from": scenario or "run record",
            "logged": {k: logged.get(k) for k in METRIC_KEYS}, "replayed": replayed,
            "difference": difference}


def _plot_open_loop(trace: LogTrace, result: dict[str, Any], out_dir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5), dpi=90)
    try:
        for w in range(trace.n_wheels):
            ax.plot(trace.t_s, trace.wheels["current_cmd_a"][:, w], color=f"C{w}", lw=1.0,
                    label=f"wheel {w} logged ({result['logged_controller']})")
            ax.plot(trace.t_s, result["replayed_current_a"][:, w], color=f"C{w}", ls="--",
                    lw=1.0, label=f"wheel {w} replayed ({result['controller']})")
        ax.set_xlabel("time since run start [s]")
        ax.set_ylabel("current command [A]")
        ax.set_title(f"Open-loop replay of {trace.label}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / "replay_current.png"
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


def cmd_replay(args: argparse.Namespace) -> int:
    """``uavbrake replay`` (its arguments: ``service/app/cli.py``)."""

    try:
        trace = load_trace(args.log)
    except ProtocolError as e:
        raise ConfigError(str(e)) from None
    controller = args.controller or (trace.run or {}).get("controller")
    if controller is None:
        raise ConfigError(f"{args.log}: no logged controller; pass --controller NAME")
    overrides = controllers.parse_gain_overrides(args.set)
    result: dict[str, Any] = {"log": args.log,
                              "open_loop": replay_open_loop(trace, controller, overrides,
                                                            args.slip_reference)}
    if args.closed_loop:
        result["closed_loop"] = replay_closed_loop(trace, controller, overrides,
                                                   args.slip_reference, args.scenario)
    replayed = result["open_loop"].pop("replayed_current_a")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        plot = _plot_open_loop(trace, {**result["open_loop"], "replayed_current_a": replayed},
                               out)
        result["files"] = {"replay": str(out / "replay.json"), "plot": str(plot)}
        (out / "replay.json").write_text(json.dumps(json_safe(result), indent=2) + "\n")
    if args.json:
        print(json.dumps(json_safe(result), indent=2))
        return 0
    ol = result["open_loop"]
    print(f"open loop: {ol['controller']} on {args.log} (logged: {ol['logged_controller']}), "
          f"dt {ol['dt_s'] * 1e3:.3g} ms")
    for w in ol["wheels"]:
        if w["steps"]:
            print(f"  wheel {w['wheel']}: {w['steps']} steps, command difference RMS "
                  f"{w['rms_difference_a']:.4g} A, max {w['max_abs_difference_a']:.4g} A at "
                  f"{w['t_at_max_s']:.3f} s ({w['lock_release_loops']} lock-release loops)")
        else:
            print(f"  wheel {w['wheel']}: never BRAKING, nothing to compare")
    print(f"  reproduces the log (<= {ol['tolerance_a']:g} A): {ol['reproduces_log']}")
    for c in ol["caveats"]:
        print(f"  caveat: {c}")
    if "closed_loop" in result:
        cl = result["closed_loop"]
        print(f"closed loop: {cl['controller']} re-simulated on the plant from {cl['plant_from']}")
        for k in METRIC_KEYS:
            print(f"  {k:28s} logged {cl['logged'][k]!s:>22.22s}  replayed "
                  f"{cl['replayed'][k]!s:>22.22s}")
    return 0
