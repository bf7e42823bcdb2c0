"""``uavbrake analyze``: how well the brakes did, and how healthy the log is, from the log alone.

``analyze(paths, out_dir, progress) -> report`` computes, per log, the metrics of
``uavbrake sim --json`` with the same functions (``service.core.metrics.landing_metrics``):

- on a sim or emulator log, from the plant's truth recorded beside each loop, against the ideal
  stop of the logged plant (``plant_emulator.oracle.ideal_stop``);
- on a flight log, from what the controller believed: the logged reference speed (integrated for
  distance) and the measured slip; no ideal stop, so no efficiency. ``metrics_basis`` says which.

and the log's health: loop lateness, deadline misses, overruns, records dropped or lost, CAN and
MAVLink rejects by cause (when the raw channels were logged), the mode and fault timeline. It
writes ``summary.json``, PNG plots (``service.analysis.plots``), ``report.md`` (links the PNGs)
and ``report.html`` (the same, images embedded: one self-contained file).
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import html
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.oracle import ideal_stop
from plant_emulator.surfaces import runway_optimal_slip
from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from protocols.errors import ConfigError, ProtocolError
from service.analysis.autopilot import rollout_metrics
from service.analysis.log_import import load_trace
from service.analysis.trace import LogTrace, Progress, mode_keys, plant_from_summary
from service.config import DEFAULT_CONFIG
from service.core.metrics import (
    LOCK_SLIP,
    controller_steps,
    landing_metrics,
    lock_slip,
    reference_position_m,
)
from service.core.modes import Mode
from service.core.pipeline import PipelineConfig

SUMMARY_VERSION = 1
METRIC_KEYS = ("stopped", "stopping_distance_m", "stopping_time_s", "ideal_stopping_distance_m",
               "braking_efficiency", "slip_rms_error", "max_slip", "wheel_lock_time_s",
               "control_energy_a2s", "peak_current_a", "performance_index", "controller_steps")
"""The ``uavbrake sim --json`` metrics that ``analyze`` reproduces from a log."""


def _brake_onset_index(trace: LogTrace) -> int | None:
    """The sim's onset: the first loop at or after the plant's ``brake_onset_s``. Without a
    plant: the first loop where a wheel left STANDBY for anything but FAULT (braking allowed and
    a reference speed known). None if braking never started."""
    n = len(trace.t_s)
    if n == 0:
        return None
    plant = trace.plant
    if plant and "initial" in plant:
        k = np.nonzero(trace.t_s >= float(plant["initial"]["brake_onset_s"]) - 1e-12)[0]
        return int(k[0]) if k.size else None
    if trace.mode.size == 0:
        return None
    engaged = np.any((trace.mode != Mode.STANDBY) & (trace.mode != Mode.FAULT)
                     & (trace.mode != ""), axis=1)
    k = np.nonzero(engaged)[0]
    return int(k[0]) if k.size else None


def _cutoff_speed_mps(trace: LogTrace) -> float:
    if trace.run and trace.run.get("cutoff_speed_mps") is not None:
        return float(trace.run["cutoff_speed_mps"])
    return PipelineConfig.load(DEFAULT_CONFIG).cutoff_speed_mps


def log_metrics(trace: LogTrace, brake_output: int | None = None) -> dict[str, Any]:
    """The ``uavbrake sim --json`` metrics from a log, plus ``metrics_basis`` and
    ``metrics_unavailable`` (names this source cannot give, with the reason); an autopilot's
    log: its rollout (``brake_output``: the servo output that carries the brake)."""
    unavailable: dict[str, str] = {}
    out: dict[str, Any] = {}
    if trace.rollout is not None:
        out = rollout_metrics(trace, brake_output)
        why = "an autopilot's log carries no brake data (no BRAKE_STATUS)"
        out["metrics_unavailable"].update({k: why for k in METRIC_KEYS if k not in out
                                           and k not in out["metrics_unavailable"]})
        return out
    if trace.truth is not None:
        basis = ("truth: the plant's speed, position and slip recorded beside each loop; "
                 "current is the measured (sensor) motor current")
        speed, position = trace.truth["speed_mps"], trace.truth["position_m"]
        lam: np.ndarray | None = trace.truth["slip"]
    else:
        basis = ("logged: the controller's reference speed (integrated for distance) and its "
                 "measured slip; not the aircraft's true motion")
        speed = trace.speed_mps
        position = reference_position_m(trace.t_s, trace.speed_mps)
        lam = trace.wheels.get("slip")
    current = trace.wheels.get("motor_current_a")
    if current is None:
        current = trace.wheels.get("current_cmd_a")
        if current is not None:
            basis += "; current is the commanded current (no measured current in this source)"
    onset = _brake_onset_index(trace)
    if onset is None or lam is None or current is None or not np.any(np.isfinite(speed)):
        why = ("this source carries no aircraft speed or slip" if lam is None
               or not np.any(np.isfinite(speed)) else "braking never started in this log")
        out = {"metrics_basis": basis, "metrics_unavailable": {k: why for k in METRIC_KEYS}}
        if current is not None and len(trace.t_s) > 1:
            # Without a stop to measure from, the current is judged over the whole record.
            cur = np.nan_to_num(current)
            out["control_energy_a2s"] = float(np.sum(np.sum(cur[:-1] ** 2, axis=1)
                                                     * np.diff(trace.t_s)))
            out["peak_current_a"] = float(np.max(np.abs(cur)))
            for k in ("control_energy_a2s", "peak_current_a"):
                del out["metrics_unavailable"][k]
            out["metrics_basis"] += "; current metrics over the whole record (no brake onset)"
        return out
    ideal_m = math.nan
    lock_threshold = LOCK_SLIP       # a flight: the surface, and so its optimum, is unknown
    plant = trace.plant
    if plant:
        params = plant_from_summary(plant)
        ideal_m = ideal_stop(params, float(trace.t_s[onset]),
                             float(position[onset]), float(speed[onset])).distance_m
        lock_threshold = lock_slip(runway_optimal_slip(params))
    else:
        unavailable["ideal_stopping_distance_m"] = unavailable["braking_efficiency"] = (
            "no plant in the run record (a flight): the ideal stop needs the runway friction")
    ref = trace.wheels.get("slip_reference", np.full_like(lam, np.nan))
    out.update(landing_metrics(trace.t_s, speed, position, lam, ref, current, trace.mode, onset,
                               _cutoff_speed_mps(trace), ideal_m, lock_threshold))
    out["controller_steps"] = controller_steps(trace.mode)
    if not plant:  # landing_metrics writes 0.0 for a log that did not stop; unknown is NaN
        out["braking_efficiency"] = math.nan
    if trace.kind == "tlog":
        unavailable["controller_steps"] = "telemetry rate, not the loop rate: counts samples"
    out["brake_onset_t_s"] = float(trace.t_s[onset])
    out["metrics_basis"] = basis
    out["metrics_unavailable"] = unavailable
    return out


def _percentiles(values: np.ndarray | None) -> dict[str, float] | None:
    if values is None:
        return None
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    p50, p99 = np.percentile(v, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(np.max(v))}


def deadline_misses(lateness_us: np.ndarray, compute_us: np.ndarray, period_us: float) -> int:
    """Loops whose work ended after the next deadline, as the daemon counts them: after an
    overrun skips whole periods, the remaining lateness plus the compute time exceeds one
    period. (Derived: the loop record carries lateness and compute time, not the verdict.)"""
    late = np.nan_to_num(lateness_us)
    late = np.where(late > period_us, late - np.floor(late / period_us) * period_us, late)
    return int(np.count_nonzero(late + np.nan_to_num(compute_us) > period_us))


def mode_timeline(trace: LogTrace) -> list[dict[str, Any]]:
    """Every per-wheel mode change in the loop records: ``{t_s, wheel, from, to}``."""
    out = []
    for w in range(trace.n_wheels):
        m = trace.mode[:, w]
        for k in np.nonzero(m[1:] != m[:-1])[0] + 1:
            out.append({"t_s": float(trace.t_s[k]), "wheel": w, "from": str(m[k - 1]),
                        "to": str(m[k])})
    return sorted(out, key=lambda e: (e["t_s"], e["wheel"]))


def brake_mode_timeline(trace: LogTrace) -> list[dict[str, Any]]:
    """Every change of the brake mode in force: ``{t_s, from, to}`` (none in a log that stayed
    in ``max``)."""
    m = trace.brake_mode
    if m is None or not m.size:
        return []
    key = mode_keys(m)
    return [{"t_s": float(trace.t_s[k]), "from": str(m[k - 1]), "to": str(m[k])}
            for k in np.nonzero(key[1:] != key[:-1])[0] + 1]



def fault_timeline(trace: LogTrace) -> list[dict[str, Any]]:
    """Changes of the aircraft fault bitmask (``UAVBRAKE_FAULT`` names), and every event of
    severity WARNING or worse (MAV_SEVERITY <= 4)."""
    out: list[dict[str, Any]] = []
    f = trace.aircraft_faults
    if f is not None and f.size:
        bits = np.nan_to_num(f).astype(int)
        changes = np.concatenate(([0] if bits[0] else [], np.nonzero(bits[1:] != bits[:-1])[0] + 1))
        for k in changes.astype(int):
            names = [b.name for b in mc.BrakeFault if bits[k] & int(b)]
            out.append({"t_s": float(trace.t_s[k]), "faults": names or ["none"],
                        "source": "loop"})
    for e in trace.events:
        if int(e.get("severity", 6)) <= 4:
            out.append({"t_s": float(e.get("t_s", math.nan)), "faults": [str(e.get("text"))],
                        "source": str(e.get("source", "event"))})
    return sorted(out, key=lambda e: e["t_s"])


def can_rejects(trace: LogTrace) -> dict[str, int] | None:
    """Received CAN frames re-validated as the daemon does (STATUS and HEARTBEAT of the logged
    wheels; age not re-checked: the log keeps one time per frame), by cause. None if no raw CAN
    was logged."""
    rx = [f for f in trace.can_frames if f.is_rx]
    if not rx:
        return None
    validator = cc.FrameValidator(range(max(trace.n_wheels, 1)),
                                  {cc.FrameKind.STATUS, cc.FrameKind.HEARTBEAT}, max_age_s=1e9)
    for f in rx:
        validator.accept(f.frame_id, f.data, f.t_s, f.t_s, is_extended_id=f.is_extended_id)
    return validator.counts()


def mavlink_rejects(trace: LogTrace) -> dict[str, int] | None:
    """Received MAVLink bytes re-parsed by an unsigned ``MavlinkEndpoint``, counters by cause
    (signed links count their messages as accepted: the key is not in the log). None if no raw
    MAVLink was logged."""
    rx = [f for f in trace.mavlink_frames if f.is_rx]
    if not rx:
        return None
    endpoint = mc.MavlinkEndpoint(255, 0)
    for f in rx:
        endpoint.feed(f.data)
    return dataclasses.asdict(endpoint.counters)


def log_health(trace: LogTrace) -> dict[str, Any]:
    """Loop timing, records dropped or lost, rejects by cause, and the timelines."""
    out: dict[str, Any] = {"source": trace.source, "kind": trace.kind,
                           "loop_records": len(trace.t_s),
                           "duration_s": float(trace.t_s[-1] - trace.t_s[0]) if len(trace.t_s)
                           else 0.0, "loss": trace.loss}
    idx = trace.loop_index
    if idx is not None and idx.size > 1:
        steps = np.diff(np.nan_to_num(idx))
        out["missing_loop_records"] = int(np.sum(np.where(steps > 1, steps - 1, 0)))
        out["loop_index_gaps"] = int(np.count_nonzero(steps > 1))
    simulated = trace.source == "sim"
    if simulated:
        out["timing"] = "simulated time: the lockstep simulator measures no loop timing"
    elif trace.lateness_us is not None:
        rate = float(trace.run["rate_hz"]) if trace.run and trace.run.get("rate_hz") else None
        out["lateness_us"] = _percentiles(trace.lateness_us)
        out["compute_us"] = _percentiles(trace.compute_us)
        out["overruns"] = (int(np.nanmax(trace.overruns)) if trace.overruns is not None
                           and np.any(np.isfinite(trace.overruns)) else None)
        out["deadline_misses"] = (deadline_misses(trace.lateness_us, trace.compute_us,
                                                  1e6 / rate)
                                  if rate and trace.compute_us is not None else None)
    out["can_rejects"] = can_rejects(trace)
    out["mavlink_rejects"] = mavlink_rejects(trace)
    if out["can_rejects"] is None:
        out["can_rejects_note"] = "not logged (/uavbrake/can_raw empty)"
    if out["mavlink_rejects"] is None:
        out["mavlink_rejects_note"] = "not logged (/uavbrake/mavlink_raw empty)"
    out.update(trace.import_health)
    out["mode_timeline"] = mode_timeline(trace)
    out["brake_mode_timeline"] = brake_mode_timeline(trace)
    out["fault_timeline"] = fault_timeline(trace)
    out["events"] = trace.events
    return out


def summarize(trace: LogTrace, brake_output: int | None = None) -> dict[str, Any]:
    """One log's entry of ``summary.json``: identity, metrics, health, notes."""
    run = trace.run or {}
    return {"label": trace.label, "path": trace.path, "source": trace.source,
            "scenario": run.get("scenario"), "controller": run.get("controller"),
            "slip_reference": run.get("slip_reference"), "gains": run.get("gains"),
            "rate_hz": run.get("rate_hz"), "seed": run.get("seed"),
            "metrics": log_metrics(trace, brake_output), "health": log_health(trace),
            "notes": trace.notes,
            "controller_state_keys": sorted(trace.state)}


def json_safe(value: Any) -> Any:
    """NaN and inf as None, numpy scalars as Python numbers: strict JSON."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# --- the report --------------------------------------------------------------------------------

TABLE_ROWS = (
    ("source", lambda s: s["source"]), ("scenario", lambda s: s["scenario"]),
    ("controller", lambda s: s["controller"]), ("slip reference", lambda s: s["slip_reference"]),
    ("stopped", lambda s: s["metrics"].get("stopped")),
    ("touchdown speed [m/s]", lambda s: s["metrics"].get("touchdown_speed_mps")),
    ("rollout [m] (GNSS)", lambda s: s["metrics"].get("rollout_distance_m")),
    ("rollout time [s]", lambda s: s["metrics"].get("rollout_time_s")),
    ("brake after touchdown [s]", lambda s: s["metrics"].get("brake_delay_s")),
    ("stop distance [m]", lambda s: s["metrics"].get("stopping_distance_m")),
    ("stop time [s]", lambda s: s["metrics"].get("stopping_time_s")),
    ("ideal stop [m]", lambda s: s["metrics"].get("ideal_stopping_distance_m")),
    ("braking efficiency", lambda s: s["metrics"].get("braking_efficiency")),
    ("slip RMS error", lambda s: s["metrics"].get("slip_rms_error")),
    ("max slip", lambda s: s["metrics"].get("max_slip")),
    ("wheel-lock time [s]", lambda s: s["metrics"].get("wheel_lock_time_s")),
    ("control energy [A^2 s]", lambda s: s["metrics"].get("control_energy_a2s")),
    ("peak current [A]", lambda s: s["metrics"].get("peak_current_a")),
    ("performance index", lambda s: s["metrics"].get("performance_index")),
    ("loop records", lambda s: s["health"]["loop_records"]),
    ("missing loop records", lambda s: s["health"].get("missing_loop_records")),
    ("lateness p50/p99/max [us]", lambda s: _triple(s["health"].get("lateness_us"))),
    ("compute p50/p99/max [us]", lambda s: _triple(s["health"].get("compute_us"))),
    ("deadline misses", lambda s: s["health"].get("deadline_misses")),
    ("overruns", lambda s: s["health"].get("overruns")),
    ("log complete", lambda s: s["health"]["loss"].get("complete")),
    ("log truncated", lambda s: s["health"]["loss"].get("truncated")),
    ("damaged records", lambda s: s["health"]["loss"].get("damaged_records")),
    ("bytes unread", lambda s: s["health"]["loss"].get("bytes_unread")),
)


def _triple(p: dict[str, float] | None) -> str | None:
    return None if p is None else f"{p['p50']:.0f} / {p['p99']:.0f} / {p['max']:.0f}"


def _cell(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return "n/a" if not math.isfinite(value) else f"{value:.4g}"
    return str(value)


def comparison_rows(summaries: list[dict[str, Any]]) -> list[list[str]]:
    """The side-by-side table: a header row of labels, then one row per quantity."""
    rows = [["", *[s["label"] for s in summaries]]]
    for name, get in TABLE_ROWS:
        rows.append([name, *[_cell(get(s)) for s in summaries]])
    return rows


def _loss_text(s: dict[str, Any]) -> str:
    loss = s["health"]["loss"]
    if loss.get("complete", True) and not loss.get("truncated"):
        return "complete: every record read."
    parts = [f"recovered {loss.get('messages_recovered', 0)} messages"]
    if loss.get("truncated"):
        parts.append("the file ends before its footer (a crash or a full disk)")
    if loss.get("damaged_records"):
        parts.append(f"{loss['damaged_records']} damaged record(s) skipped")
    if loss.get("bad_data"):
        parts.append(f"{loss['bad_data']} damaged MAVLink frame(s) skipped")
    if loss.get("bytes_skipped"):
        parts.append(f"{loss['bytes_skipped']} damaged byte(s) skipped")
    if loss.get("implausible_fixes"):
        parts.append(f"{loss['implausible_fixes']} implausible GNSS fix(es) left out (no "
                     "checksum in this format: a damaged value)")
    if loss.get("bytes_unread"):
        parts.append(f"{loss['bytes_unread']} of {loss.get('bytes_total')} bytes after the last "
                     f"good record unread (the open chunk: at most chunk_age_s of loops)")
    if loss.get("last_good_log_time_ns") is not None:
        parts.append(f"last recovered record at log time {loss['last_good_log_time_ns'] / 1e9:.3f}"
                     " s")
    missing = s["health"].get("missing_loop_records")
    if missing:
        parts.append(f"{missing} loop record(s) missing inside the recovered span")
    if loss.get("error"):
        parts.append(f"first problem: {loss['error']}")
    return "; ".join(parts) + "."


def _timeline_lines(s: dict[str, Any], limit: int = 40) -> list[str]:
    items = [(e["t_s"], f"wheel {e['wheel']}: {e['from']} -> {e['to']}")
             for e in s["health"]["mode_timeline"]]
    items += [(e["t_s"], f"fault ({e['source']}): {', '.join(e['faults'])}")
              for e in s["health"]["fault_timeline"]]
    items += [(e["t_s"], f"brake mode: {e['from']} -> {e['to']}")
              for e in s["health"].get("brake_mode_timeline", [])]
    items.sort(key=lambda x: x[0])
    lines = [f"{t:9.3f} s  {text}" for t, text in items[:limit]]
    if len(items) > limit:
        lines.append(f"... {len(items) - limit} more in summary.json")
    return lines or ["(no mode change or fault)"]


def _markdown(summaries: list[dict[str, Any]], plots: list[tuple[str, str, str]],
              images: dict[str, str] | None) -> str:
    """The report; ``images`` maps a PNG file name to a data URI (None: link the files)."""
    rows = comparison_rows(summaries)
    md = ["# uavbrake landing analysis", "",
          "| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    md += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    for s in summaries:
        md += ["", f"## {s['label']}", "", f"`{s['path']}`", "",
               f"- metrics from {s['metrics']['metrics_basis']}",
               f"- log: {_loss_text(s)}"]
        for name, why in s["metrics"].get("metrics_unavailable", {}).items():
            md.append(f"- `{name}` unavailable: {why}")
        h = s["health"]
        md.append(f"- timing: {h['timing']}" if "timing" in h else
                  f"- deadline misses {_cell(h.get('deadline_misses'))}, overruns "
                  f"{_cell(h.get('overruns'))}")
        for bus in ("can", "mavlink"):
            rejects = h[f"{bus}_rejects"]
            md.append(f"- {'CAN' if bus == 'can' else 'MAVLink'} rejects: "
                      f"{rejects if rejects is not None else h[f'{bus}_rejects_note']}")
        md += [f"- {note}" for note in s["notes"]]
        md += ["", "Mode and fault timeline:", "", "```", *_timeline_lines(s), "```"]
    md += ["", "## Plots", ""]
    for title, filename, caption in plots:
        src = images[filename] if images else filename
        md += [f"### {title}", "", f"![{title}]({src})", "", caption, ""]
    return "\n".join(md) + "\n"


def _html(markdown_text: str, summaries: list[dict[str, Any]],
          plots: list[tuple[str, str, str]], images: dict[str, str]) -> str:
    """A self-contained HTML page: the comparison table, per-log notes and embedded PNGs."""
    rows = comparison_rows(summaries)
    esc = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>uavbrake analysis"
             "</title><style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
             "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;"
             "text-align:right}td:first-child{text-align:left}img{max-width:100%}"
             "pre{background:#f6f6f6;padding:6px}</style></head><body>",
             "<h1>uavbrake landing analysis</h1><table>",
             "<tr>" + "".join(f"<th>{esc(c)}</th>" for c in rows[0]) + "</tr>"]
    parts += ["<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows[1:]]
    parts.append("</table>")
    # The per-log sections are the markdown's, as preformatted text: no markdown renderer needed.
    sections = markdown_text.split("\n## ")[1:]
    for sec in sections:
        if sec.startswith("Plots"):
            break
        head, _, body = sec.partition("\n")
        parts.append(f"<h2>{esc(head)}</h2><pre>{esc(body.strip())}</pre>")
    parts.append("<h2>Plots</h2>")
    for title, filename, caption in plots:
        parts.append(f"<h3>{esc(title)}</h3><img alt='{esc(title)}' src='{images[filename]}'>"
                     f"<p>{esc(caption)}</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def analyze(paths: Sequence[str | Path], out_dir: str | Path | None,
            progress: Progress | None = None, plots: bool = True,
            brake_output: int | None = None) -> dict[str, Any]:
    """Analyse one or more logs; with ``out_dir``, write ``summary.json``, the PNG plots,
    ``report.md`` and ``report.html`` there. ``brake_output``: the servo output that carries
    the brake in an autopilot's log. Returns the summary: ``{version, logs: [...],
    files: {...}, timing: {read_s, analyse_s, plot_s, bytes, records}}``.

    Raises ProtocolError (unreadable file) or ConfigError (bad run record)."""
    if not paths:
        raise ConfigError("analyze needs at least one log")
    t0 = time.perf_counter()
    traces = []
    for k, path in enumerate(paths):
        def stage(name: str, fraction: float, head: str = f"log {k + 1}/{len(paths)} "
                  f"{Path(path).name}") -> None:
            if progress:
                progress(f"{head}: {name}", fraction)
        traces.append(load_trace(path, stage))
    t_read = time.perf_counter()
    labels = [t.label for t in traces]
    for k, t in enumerate(traces):
        if labels.count(t.label) > 1:
            t.label = f"{t.label}#{k + 1}"
    summaries = []
    for t in traces:
        if progress:
            progress(f"metrics {t.label}", 0.0)
        summaries.append(json_safe(summarize(t, brake_output)))
    t_analyse = time.perf_counter()
    report: dict[str, Any] = {"version": SUMMARY_VERSION, "logs": summaries, "files": {}}
    plot_list: list[tuple[str, str, str]] = []
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if plots:
            from service.analysis.plots import write_plots
            plot_list = write_plots(traces, out, progress)
        images = {f: "data:image/png;base64," + base64.b64encode((out / f).read_bytes()).decode()
                  for _, f, _ in plot_list}
        md = _markdown(summaries, plot_list, None)
        (out / "report.md").write_text(md)
        (out / "report.html").write_text(_html(md, summaries, plot_list, images))
        report["files"] = {"summary": str(out / "summary.json"),
                           "report_md": str(out / "report.md"),
                           "report_html": str(out / "report.html"),
                           "plots": [str(out / f) for _, f, _ in plot_list]}
    t_end = time.perf_counter()
    report["timing"] = {"read_s": t_read - t0, "analyse_s": t_analyse - t_read,
                        "plot_s": t_end - t_analyse, "bytes": sum(t.bytes_read for t in traces),
                        "records": sum(t.records_read for t in traces)}
    if out_dir is not None:
        (Path(out_dir) / "summary.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


# --- command line --------------------------------------------------------------------------------

def _progress_printer(enabled: bool) -> Progress | None:
    if not enabled:
        return None
    last = [0.0]

    def show(stage: str, fraction: float) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.2 or fraction >= 1.0:
            last[0] = now
            print(f"\r  {stage} {100 * fraction:3.0f} %\033[K", end="", file=sys.stderr,
                  flush=True)
    return show


def cmd_analyze(args: argparse.Namespace) -> int:
    """``uavbrake analyze`` (its arguments: ``service/app/cli.py``)."""
    show = not args.quiet and sys.stderr.isatty()
    try:
        report = analyze(args.logs, args.out, _progress_printer(show), plots=not args.no_plots,
                         brake_output=args.brake_output)
    except ProtocolError as e:
        raise ConfigError(str(e)) from None
    if show:
        print("\r\033[K", end="", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    for row in comparison_rows(report["logs"]):
        print(f"{row[0]:28s}" + "".join(f"{c:>22s}" for c in row[1:]))
    for s in report["logs"]:
        print(f"{s['label']}: log {_loss_text(s)}")
        if s["source"] in ("autopilot-tlog", "dataflash", "ulog") and \
                "touchdown_t_s" not in s["metrics"]:
            print(f"{s['label']}: {s['metrics']['metrics_basis']}")   # no landing, and why
    if report["files"]:
        print(f"report: {report['files']['report_html']}")
    timing = report["timing"]
    print(f"{timing['records']} records, {timing['bytes'] / 1e6:.1f} MB in "
          f"{timing['read_s'] + timing['analyse_s']:.2f} s (+{timing['plot_s']:.2f} s plots)")
    return 0
