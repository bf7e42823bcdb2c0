"""One log as arrays: the common input of ``uavbrake analyze`` and ``uavbrake replay``.

``load_trace(path)`` reads an MCAP log (``protocols.mcap_log.read_log``, which recovers every
complete chunk of a damaged file) and turns its ``/uavbrake/loop`` records into numpy arrays on
the loop clock. The importers in ``service.log_import`` build the same ``LogTrace`` from a MAVLink
``.tlog`` or a ``candump -L`` capture, with fewer signals.

``plant_from_summary`` rebuilds the ``PlantParams`` that ``plant_emulator.sim.plant_summary``
wrote into the run record, so the oracle and the closed-loop replay see the logged plant.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.params import (
    AircraftParams,
    DisturbanceParams,
    EmaParams,
    FrictionPatch,
    InitialConditions,
    PlantParams,
    Runway,
    SensorParams,
    WheelParams,
)
from protocols.errors import ProtocolError
from protocols.mcap_log import (
    TOPIC_CAN_RAW,
    TOPIC_EVENT,
    TOPIC_LOOP,
    TOPIC_MAVLINK_RAW,
    TOPIC_RUN,
    LossReport,
    read_log,
)
from service.controllers.base import ConfigError

Progress = Callable[[str, float], None]
"""``progress(stage, fraction_done)``: stage is a short phrase, fraction in 0..1."""

WHEEL_FIELDS = ("wheel_speed_radps", "motor_current_a", "clamp_force_n", "motor_speed_radps",
                "slip", "slip_reference", "current_cmd_a")
"""Per-wheel numbers of a loop record, each an [n, wheels] array in ``LogTrace.wheels``."""
TRUTH_WHEEL_FIELDS = ("slip", "mu", "load_n", "clamp_force_n")


@dataclass
class RawFrame:
    """A CAN or MAVLink frame from the log's raw channels (or a capture)."""

    t_s: float
    """Time [s] on the log's clock."""
    frame_id: int
    """CAN arbitration id, or MAVLink message id (-1: unparsed)."""
    data: bytes
    is_rx: bool
    is_extended_id: bool = False


@dataclass
class LogTrace:
    """One log's signals. Arrays are sampled at the loop records ([n]) or per wheel ([n, w]);
    NaN marks a value the log does not have at that sample (JSON null, or not carried)."""

    label: str
    """Short name for tables and legends (the file's stem)."""
    path: str
    kind: str
    """``mcap``, ``tlog`` or ``candump``."""
    run: dict[str, Any] | None
    """The ``/uavbrake/run`` record (None when the log has none)."""
    t_s: np.ndarray
    """Sample time [s] since the run start."""
    speed_mps: np.ndarray
    """Logged aircraft reference speed [m/s] (the controller's estimate, not truth)."""
    accel_mps2: np.ndarray
    """Logged longitudinal acceleration [m/s^2]."""
    wheels: dict[str, np.ndarray]
    """``WHEEL_FIELDS`` name -> [n, w] (only the fields the source carries)."""
    mode: np.ndarray
    """Per-wheel pipeline mode [n, w] (strings: STANDBY, SPIN_UP, BRAKING, LOW_SPEED, FAULT);
    empty strings where unknown."""
    state: dict[str, np.ndarray] = field(default_factory=dict)
    """Controller state key -> [n, w] (``integral_n``, ``theta_hat_0``, ``critic_w_0``, ...)."""
    truth: dict[str, np.ndarray] | None = None
    """Sim/emulator only: ``position_m``, ``speed_mps`` [n] and ``TRUTH_WHEEL_FIELDS`` [n, w]."""
    loop_index: np.ndarray | None = None
    """``loop.index`` [n] (gaps: records dropped by the writer or lost with a chunk)."""
    lateness_us: np.ndarray | None = None
    compute_us: np.ndarray | None = None
    overruns: np.ndarray | None = None
    """Cumulative overrun counter [n] (loops whose ticks were skipped)."""
    aircraft_faults: np.ndarray | None = None
    """``UAVBRAKE_FAULT`` bitmask per sample [n] (daemon logs and tlogs)."""
    events: list[dict[str, Any]] = field(default_factory=list)
    """``{t_s, severity, source, text}`` in log order."""
    can_frames: list[RawFrame] = field(default_factory=list)
    mavlink_frames: list[RawFrame] = field(default_factory=list)
    loss: dict[str, Any] = field(default_factory=dict)
    """What was recovered and lost (``LossReport`` fields for MCAP; counts for imports)."""
    notes: list[str] = field(default_factory=list)
    """What this source cannot tell, for the report."""
    import_health: dict[str, Any] = field(default_factory=dict)
    """Health figures only an imported capture has (tlog parse errors, CAN command jitter)."""
    bytes_read: int = 0
    records_read: int = 0

    @property
    def n_wheels(self) -> int:
        return int(self.mode.shape[1]) if self.mode.ndim == 2 else 0

    @property
    def source(self) -> str:
        """``sim``, ``emulator``, ``service`` (from the run record), else the file kind."""
        return str(self.run.get("source")) if self.run else self.kind

    @property
    def plant(self) -> dict[str, Any] | None:
        return self.run.get("plant") if self.run else None


def _floats(values: list[Any]) -> np.ndarray:
    """JSON numbers (None for NaN/inf) as a float array; None becomes NaN."""
    return np.array(values, dtype=float)


def _wheel_array(records: list[dict[str, Any]], n_wheels: int, key: str) -> np.ndarray:
    return _floats([[w.get(key) for w in r["wheels"][:n_wheels]] for r in records])


def trace_from_messages(messages: dict[str, list[Any]], loss: LossReport, path: str,
                        progress: Progress | None = None) -> LogTrace:
    """Arrays from ``read_log`` output. Loop records shorter than the first (a record that does
    not follow the schema) are skipped and counted in ``loss['malformed_loop_records']``."""
    runs = messages.get(TOPIC_RUN, [])
    run = runs[0].data if runs and isinstance(runs[0].data, dict) else None
    raw = [m.data for m in messages.get(TOPIC_LOOP, [])]
    n_wheels = len(raw[0].get("wheels", [])) if raw else 0
    records = [r for r in raw if isinstance(r, dict) and len(r.get("wheels", ())) >= n_wheels
               and "t_s" in r]
    if progress:
        progress("decoding loop records", 0.0)
    aircraft = [r.get("aircraft", {}) for r in records]
    wheel_recs = [r["wheels"][:n_wheels] for r in records]
    wheels = {}
    for k, key in enumerate(WHEEL_FIELDS):
        wheels[key] = _floats([[w.get(key) for w in ws] for ws in wheel_recs]).reshape(
            len(records), n_wheels)
        if progress:
            progress("decoding loop records", (k + 1) / (len(WHEEL_FIELDS) + 4))
    mode = np.array([[str(w.get("mode", "")) for w in ws] for ws in wheel_recs],
                    dtype=object).reshape(len(records), n_wheels).astype(str)
    state_keys = list(wheel_recs[0][0].get("controller", {})) if records and n_wheels else []
    state = {key: _floats([[w.get("controller", {}).get(key) for w in ws] for ws in wheel_recs])
             for key in state_keys}
    truth = None
    if records and "truth" in records[0]:
        tr = [r.get("truth") or {} for r in records]
        truth = {"position_m": _floats([x.get("position_m") for x in tr]),
                 "speed_mps": _floats([x.get("speed_mps") for x in tr])}
        for key in TRUTH_WHEEL_FIELDS:
            truth[key] = _floats([[w.get(key) for w in (x.get("wheels") or [{}] * n_wheels)]
                                  for x in tr]).reshape(len(records), n_wheels)
    loops = [r.get("loop", {}) for r in records]
    faults = [a.get("faults") for a in aircraft]
    trace = LogTrace(
        label=Path(path).stem, path=str(path), kind="mcap", run=run,
        t_s=_floats([r["t_s"] for r in records]),
        speed_mps=_floats([a.get("speed_mps") for a in aircraft]),
        accel_mps2=_floats([a.get("accel_mps2") for a in aircraft]),
        wheels=wheels, mode=mode, state=state, truth=truth,
        loop_index=_floats([lp.get("index") for lp in loops]),
        lateness_us=_floats([lp.get("lateness_us") for lp in loops]),
        compute_us=_floats([lp.get("compute_us") for lp in loops]),
        overruns=_floats([lp.get("overruns") for lp in loops]),
        aircraft_faults=(_floats(faults) if any(f is not None for f in faults) else None),
        events=[m.data for m in messages.get(TOPIC_EVENT, []) if isinstance(m.data, dict)],
        can_frames=_raw_frames(messages.get(TOPIC_CAN_RAW, [])),
        mavlink_frames=_raw_frames(messages.get(TOPIC_MAVLINK_RAW, [])),
        loss={**dataclasses.asdict(loss), "malformed_loop_records": len(raw) - len(records),
              "messages_by_topic": {t: len(v) for t, v in sorted(messages.items())}},
        bytes_read=loss.bytes_total, records_read=loss.messages_recovered)
    if run is None:
        trace.notes.append("no /uavbrake/run record: controller, rate and plant unknown")
    if progress:
        progress("decoding loop records", 1.0)
    return trace


def _raw_frames(messages: list[Any]) -> list[RawFrame]:
    out = []
    for m in messages:
        d = m.data
        try:
            out.append(RawFrame(float(d["t_s"]), int(d["id"]), bytes.fromhex(d["data_hex"]),
                                d["direction"] == "rx", bool(d.get("extended", False))))
        except (KeyError, TypeError, ValueError):
            continue  # off-schema raw record: nothing to count it against
    return out


def load_trace(path: str | Path, progress: Progress | None = None) -> LogTrace:
    """Any supported log by its suffix: ``.mcap``, ``.tlog`` (MAVLink), ``.log`` (candump -L).

    Raises ProtocolError for a file that is none of these or cannot be read."""
    p = Path(path)
    if not p.is_file():
        raise ProtocolError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".tlog":
        from service.log_import import load_tlog
        return load_tlog(p, progress)
    if suffix == ".log":
        from service.log_import import load_candump
        return load_candump(p, progress)
    if progress:
        progress("reading and decompressing", 0.0)
    messages, loss = read_log(p)
    return trace_from_messages(messages, loss, str(p), progress)


def plant_from_summary(summary: dict[str, Any]) -> PlantParams:
    """The ``PlantParams`` behind ``plant_emulator.sim.plant_summary(params)`` (the run
    record's ``plant``). Raises ConfigError when a section or field is missing."""
    def build(cls: type, table: dict[str, Any], where: str) -> Any:
        names = [f.name for f in dataclasses.fields(cls)]
        try:
            return cls(**{n: table[n] for n in names})
        except (KeyError, TypeError) as e:
            raise ConfigError(f"run record plant.{where}: missing or bad {e}") from None

    try:
        runway = Runway(tuple(
            tuple(FrictionPatch(float(p["start_m"]), str(p["surface"]), str(p["model"]),
                                tuple(float(c) for c in p["coefficients"])) for p in patches)
            for patches in summary["runway"]))
        return PlantParams(
            aircraft=build(AircraftParams, summary["aircraft"], "aircraft"),
            wheel=build(WheelParams, summary["wheel"], "wheel"),
            ema=build(EmaParams, summary["ema"], "ema"),
            sensors=build(SensorParams, summary["sensors"], "sensors"),
            runway=runway,
            initial=build(InitialConditions, summary["initial"], "initial"),
            disturbance=build(DisturbanceParams, summary["disturbance"], "disturbance"),
            plant_rate_hz=float(summary["plant_rate_hz"]))
    except (KeyError, TypeError) as e:
        raise ConfigError(f"run record plant: missing or bad {e}") from None


def control_period_s(trace: LogTrace) -> float:
    """The controller's ``dt_s`` [s] exactly as the producer computed it: the simulator holds
    ``round(plant_rate/rate)`` plant steps of ``1/plant_rate``; the daemon uses ``1/rate``."""
    if trace.run is None or not trace.run.get("rate_hz"):
        raise ConfigError(f"{trace.path}: no run record with rate_hz: control period unknown")
    rate_hz = float(trace.run["rate_hz"])
    plant = trace.plant
    if plant and plant.get("plant_rate_hz"):
        plant_rate = float(plant["plant_rate_hz"])
        return round(plant_rate / rate_hz) * (1.0 / plant_rate)
    return 1.0 / rate_hz


def finite_or_none(value: float) -> float | None:
    """JSON-safe number: NaN and inf become None."""
    return value if math.isfinite(value) else None
