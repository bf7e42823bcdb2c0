"""One log as arrays: the common input of ``uavbrake analyze`` and ``uavbrake replay``.

``load_trace(path)`` turns an MCAP log's ``/uavbrake/loop`` records into numpy arrays on the
loop clock. An intact file is decoded through its chunk index, chunks in parallel processes
straight to arrays (``read_log`` would hold every record as a dict: about 3 KB each, 6 GB for an
hour at 500 Hz); a truncated or damaged one goes through ``protocols.mcap_log.read_log``, which
recovers every complete chunk and reports the loss. The importers in ``service.analysis.log_import``
build the same ``LogTrace`` from a MAVLink ``.tlog`` or a ``candump -L`` capture.

``plant_from_summary`` rebuilds the ``PlantParams`` that ``plant_emulator.sim.plant_summary``
wrote into the run record, so the oracle and the closed-loop replay see the logged plant.
"""

from __future__ import annotations

import dataclasses
import gc
import io
import multiprocessing
import os
import struct
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import get_chunk_data_stream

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
from protocols.errors import ConfigError, ProtocolError
from protocols.mcap_log import (
    TOPIC_CAN_RAW,
    TOPIC_EVENT,
    TOPIC_LOOP,
    TOPIC_MAVLINK_RAW,
    TOPIC_RUN,
    LossReport,
)

Progress = Callable[[str, float], None]
"""``progress(stage, fraction_done)``: stage is a short phrase, fraction in 0..1."""

WHEEL_FIELDS = ("wheel_speed_radps", "motor_current_a", "clamp_force_n", "motor_speed_radps",
                "slip", "slip_reference", "current_cmd_a", "observer_wheel_speed_radps",
                "force_ceiling_n")
"""Per-wheel numbers of a loop record, each an [n, wheels] array in ``LogTrace.wheels``."""
TRUTH_WHEEL_FIELDS = ("slip", "mu", "load_n", "clamp_force_n")


@dataclass
class LoggedFrame:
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
    can_frames: list[LoggedFrame] = field(default_factory=list)
    mavlink_frames: list[LoggedFrame] = field(default_factory=list)
    loss: dict[str, Any] = field(default_factory=dict)
    """What was recovered and lost (``LossReport`` fields for MCAP; counts for imports)."""
    notes: list[str] = field(default_factory=list)
    """What this source cannot tell, for the report."""
    import_health: dict[str, Any] = field(default_factory=dict)
    """Health figures only an imported capture has (tlog parse errors, CAN command jitter)."""
    bytes_read: int = 0
    records_read: int = 0
    rollout: Any = None
    """An autopilot's log only: its ``service.analysis.autopilot.Rollout`` (GNSS fixes, height,
    landed state, and the signals they came from)."""
    brake_mode: np.ndarray | None = None
    """The brake mode in force [n] (``max`` where the record has no ``aircraft.brake``); None:
    the log never left ``max`` (or predates brake modes)."""
    brake_target: np.ndarray | None = None
    """``aircraft.brake.target`` [n]: m/s^2 for ``decel``, the demand for ``manual``, NaN."""
    brake_decel_mps2: np.ndarray | None = None
    """``aircraft.brake.decel_mps2`` [n]: the deceleration the governor measured [m/s^2]."""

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


def mode_keys(modes: np.ndarray) -> np.ndarray:
    """Each logged brake mode as the mode it is, whatever its demand (``manual:0.3`` and
    ``manual:0.5`` are one ``manual``; ``BrakeMode.same_as``)."""
    kind = np.char.partition(modes.astype(str), ":")[:, 0]
    return np.where(np.isin(kind, ("manual", "rto")), kind, modes)


def _floats(values: list[Any]) -> np.ndarray:
    """JSON numbers (None for NaN/inf) as a float array; None becomes NaN."""
    return np.array(values, dtype=float)


@dataclass(frozen=True)
class _Layout:
    """The shape of a log's loop records, from its first one."""

    n_wheels: int
    state_keys: tuple[str, ...]
    truth: bool

    @classmethod
    def of(cls, first: dict[str, Any]) -> _Layout:
        wheels = first.get("wheels") or []
        keys = tuple(wheels[0].get("controller") or {}) if wheels else ()
        return cls(len(wheels), keys, "truth" in first)


Columns = dict[str, np.ndarray]
"""Loop records as arrays: ``t_s``, ``aircraft.*``, ``loop.*`` [n]; ``wheel.*``, ``mode``,
``state.*``, ``truth.*`` [n, w] (``truth.position_m``, ``truth.speed_mps`` [n])."""


def _columns(raw: list[Any], layout: _Layout) -> tuple[Columns, int]:
    """Arrays of the loop records that follow ``layout``; returns (columns, records skipped)."""
    nw = layout.n_wheels
    records = [r for r in raw if isinstance(r, dict) and "t_s" in r
               and len(r.get("wheels") or ()) >= nw]
    n = len(records)
    aircraft = [r.get("aircraft") or {} for r in records]
    loops = [r.get("loop") or {} for r in records]
    wheels = [r["wheels"][:nw] for r in records]
    flat = [w for ws in wheels for w in ws]  # one pass per field over n*w wheel dicts
    cols: Columns = {"t_s": _floats([r["t_s"] for r in records])}
    for key in ("speed_mps", "accel_mps2", "faults"):
        cols[f"aircraft.{key}"] = _floats([a.get(key) for a in aircraft])
    brakes: list[dict[str, Any]] = [b if isinstance(b := a.get("brake"), dict) else {}
                                    for a in aircraft]
    cols["aircraft.brake.mode"] = np.array([str(b.get("mode", "max")) for b in brakes],
                                           dtype=str)
    for key in ("target", "decel_mps2"):
        cols[f"aircraft.brake.{key}"] = _floats([b.get(key) for b in brakes])
    for key in ("index", "lateness_us", "compute_us", "overruns"):
        cols[f"loop.{key}"] = _floats([lp.get(key) for lp in loops])
    for key in WHEEL_FIELDS:
        cols[f"wheel.{key}"] = _floats([w.get(key) for w in flat]).reshape(n, nw)
    cols["mode"] = np.array([str(w.get("mode", "")) for w in flat], dtype=str).reshape(n, nw)
    states = [w.get("controller") or {} for w in flat]
    for key in layout.state_keys:
        cols[f"state.{key}"] = _floats([st.get(key) for st in states]).reshape(n, nw)
    if layout.truth:
        truths = [r.get("truth") or {} for r in records]
        cols["truth.position_m"] = _floats([x.get("position_m") for x in truths])
        cols["truth.speed_mps"] = _floats([x.get("speed_mps") for x in truths])
        tw = [w for x in truths for w in ((x.get("wheels") or []) + [{}] * nw)[:nw]]
        for key in TRUTH_WHEEL_FIELDS:
            cols[f"truth.{key}"] = _floats([w.get(key) for w in tw]).reshape(n, nw)
    return cols, len(raw) - n


def _trace(cols: Columns, others: dict[str, list[Any]], loss: dict[str, Any], path: str,
           bytes_read: int, records_read: int) -> LogTrace:
    """A ``LogTrace`` from loop columns and the other topics' decoded messages."""
    runs = others.get(TOPIC_RUN, [])
    run = runs[0] if runs and isinstance(runs[0], dict) else None
    faults = cols["aircraft.faults"]
    trace = LogTrace(
        label=Path(path).stem, path=str(path), kind="mcap", run=run, t_s=cols["t_s"],
        speed_mps=cols["aircraft.speed_mps"], accel_mps2=cols["aircraft.accel_mps2"],
        wheels={k: cols[f"wheel.{k}"] for k in WHEEL_FIELDS}, mode=cols["mode"],
        state={k.removeprefix("state."): v for k, v in cols.items() if k.startswith("state.")},
        truth=({k.removeprefix("truth."): v for k, v in cols.items() if k.startswith("truth.")}
               or None),
        loop_index=cols["loop.index"], lateness_us=cols["loop.lateness_us"],
        compute_us=cols["loop.compute_us"], overruns=cols["loop.overruns"],
        aircraft_faults=faults if np.any(np.isfinite(faults)) else None,
        events=[e for e in others.get(TOPIC_EVENT, []) if isinstance(e, dict)],
        can_frames=_raw_frames(others.get(TOPIC_CAN_RAW, [])),
        mavlink_frames=_raw_frames(others.get(TOPIC_MAVLINK_RAW, [])),
        loss=loss, bytes_read=bytes_read, records_read=records_read)
    modes = cols["aircraft.brake.mode"]
    if np.any(modes != "max"):
        trace.brake_mode = modes
        trace.brake_target = cols["aircraft.brake.target"]
        trace.brake_decel_mps2 = cols["aircraft.brake.decel_mps2"]
    if run is None:
        trace.notes.append("no /uavbrake/run record: controller, rate and plant unknown")
    return trace


def _empty_layout_columns() -> Columns:
    return _columns([], _Layout(0, (), False))[0]


def trace_from_messages(messages: dict[str, list[Any]], loss: LossReport, path: str
                        ) -> LogTrace:
    """A ``LogTrace`` from ``read_log`` output (the recovering path). Loop records that do not
    follow the first one's shape are skipped and counted in ``loss['malformed_loop_records']``."""
    raw = [m.data for m in messages.get(TOPIC_LOOP, [])]
    first = next((r for r in raw if isinstance(r, dict)), None)
    cols, skipped = (_columns(raw, _Layout.of(first)) if first is not None
                     else (_empty_layout_columns(), len(raw)))
    others = {t: [m.data for m in v] for t, v in messages.items() if t != TOPIC_LOOP}
    return _trace(cols, others,
                  {**dataclasses.asdict(loss), "malformed_loop_records": skipped,
                   "messages_by_topic": {t: len(v) for t, v in sorted(messages.items())},
                   "reader": "read_log (recovering)"},
                  path, loss.bytes_total, loss.messages_recovered)


def _raw_frames(records: list[Any]) -> list[LoggedFrame]:
    out = []
    for d in records:
        try:
            out.append(LoggedFrame(float(d["t_s"]), int(d["id"]), bytes.fromhex(d["data_hex"]),
                                d["direction"] == "rx", bool(d.get("extended", False))))
        except (KeyError, TypeError, ValueError):
            continue  # off-schema raw record: nothing to count it against
    return out


# --- the fast path for intact files: chunks decoded in parallel, straight to arrays ---------

PARALLEL_MIN_BYTES = 8 << 20
"""Files smaller than this are decoded in this process (a pool costs more than it saves)."""
CHUNKS_PER_TASK = 4
"""Chunks per worker task: bounds the decoded dicts alive at once (4 chunks: about 2 s of
loops at 500 Hz)."""
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_messages(f: Any, offset: int, length: int) -> list[tuple[int, int, bytes]]:
    """(channel id, log time [ns], payload) of every message of the chunk record at
    ``offset``, its CRC checked. Raises on any damage (the caller falls back to read_log)."""
    f.seek(offset)
    body = f.read(length)
    if len(body) != length or body[0] != Opcode.CHUNK:
        raise ProtocolError(f"no chunk at offset {offset}")
    chunk = Chunk.read(ReadDataStream(io.BytesIO(body[9:])))
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size)
    out = []
    pos, end = 0, len(data)
    header = _MESSAGE_HEADER
    while pos < end:
        opcode = data[pos]
        rec_len = int.from_bytes(data[pos + 1:pos + 9], "little")
        if opcode == Opcode.MESSAGE:
            channel, _, log_time, _ = header.unpack_from(data, pos + 9)
            out.append((channel, log_time, data[pos + 9 + header.size:pos + 9 + rec_len]))
        pos += 9 + rec_len
    return out


def _decode_task(path: str, spans: list[tuple[int, int]], topics: dict[int, str],
                 layout: _Layout) -> tuple[Columns, list[tuple[str, Any]], int, int, int]:
    """One worker task: (loop columns, other messages (topic, data) in order, loop records
    skipped, messages decoded, latest log time [ns])."""
    # Decoded JSON holds no reference cycles; the collector would only re-walk a growing heap
    # of record dicts (10 % of the decode time).
    collecting = gc.isenabled()
    gc.disable()
    try:
        loops, others, count, last_ns = _decode_spans(path, spans, topics)
    finally:
        if collecting:
            gc.enable()
    cols, skipped = _columns(loops, layout)
    return cols, others, skipped, count, last_ns


def _decode_spans(path: str, spans: list[tuple[int, int]], topics: dict[int, str]
                  ) -> tuple[list[Any], list[tuple[str, Any]], int, int]:
    loops: list[Any] = []
    others: list[tuple[str, Any]] = []
    last_ns = count = 0
    with open(path, "rb") as f:
        for offset, length in spans:
            for channel, log_time, payload in _chunk_messages(f, offset, length):
                topic = topics[channel]
                data = orjson.loads(payload)
                if topic == TOPIC_LOOP:
                    loops.append(data)
                else:
                    others.append((topic, data))
                count += 1
                last_ns = max(last_ns, log_time)
    return loops, others, count, last_ns


def read_intact(path: Path, progress: Progress | None, workers: int | None
                 ) -> LogTrace | None:
    """The whole file through its summary's chunk index, or None if it has no usable summary
    (truncated: the recovering reader takes over). Raises on damage inside a chunk."""
    with path.open("rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:  # no footer, bad summary: not an intact file
            return None
    if summary is None or not summary.chunk_indexes:
        return None
    topics = {cid: ch.topic for cid, ch in summary.channels.items()}
    if any(ch.message_encoding != "json" for ch in summary.channels.values()):
        return None
    spans = sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)
    first = None
    with path.open("rb") as f:
        for off, ln in spans:
            first = next((orjson.loads(p) for cid, _, p in _chunk_messages(f, off, ln)
                          if topics[cid] == TOPIC_LOOP), None)
            if first is not None:
                break
    layout = _Layout.of(first) if isinstance(first, dict) else _Layout(0, (), False)
    tasks = [spans[i:i + CHUNKS_PER_TASK] for i in range(0, len(spans), CHUNKS_PER_TASK)]
    size = path.stat().st_size
    n_workers = workers if workers is not None else (
        min(os.cpu_count() or 1, len(tasks)) if size >= PARALLEL_MIN_BYTES else 1)
    results = []
    if n_workers > 1:
        # Not fork: a caller with threads (the demo, a log writer) could hand a child a held
        # lock. The fork server costs about as much as fork here, once per analysis.
        ctx = multiprocessing.get_context("forkserver" if sys.platform == "linux" else "spawn")
        with ProcessPoolExecutor(n_workers, mp_context=ctx) as pool:
            futures = [pool.submit(_decode_task, str(path), t, topics, layout) for t in tasks]
            for k, fut in enumerate(futures):
                results.append(fut.result())
                if progress:
                    progress("decoding chunks", (k + 1) / len(tasks))
    else:
        for k, t in enumerate(tasks):
            results.append(_decode_task(str(path), t, topics, layout))
            if progress:
                progress("decoding chunks", (k + 1) / len(tasks))
    cols = {key: np.concatenate([r[0][key] for r in results]) for key in results[0][0]}
    others: dict[str, list[Any]] = {}
    for r in results:
        for topic, data in r[1]:
            others.setdefault(topic, []).append(data)
    count = sum(r[3] for r in results)
    stats = summary.statistics
    if stats is not None and stats.message_count != count:
        return None  # messages outside the indexed chunks: only the full walk finds them
    by_topic = {t: len(v) for t, v in others.items()}
    by_topic[TOPIC_LOOP] = len(cols["t_s"]) + sum(r[2] for r in results)
    loss = {"complete": True, "truncated": False, "damaged_records": 0,
            "undecodable_messages": 0, "bytes_total": size, "bytes_unread": 0,
            "messages_recovered": count,
            "last_good_log_time_ns": max(r[4] for r in results) if count else None,
            "error": None, "malformed_loop_records": sum(r[2] for r in results),
            "messages_by_topic": dict(sorted(by_topic.items())),
            "reader": f"chunk index, {n_workers} process(es)"}
    return _trace(cols, others, loss, str(path), size, count)



def plant_from_summary(summary: dict[str, Any]) -> PlantParams:
    """The ``PlantParams`` behind ``plant_emulator.sim.plant_summary(params)`` (the run
    record's ``plant``). Raises ConfigError when a section or a field without a default is
    missing (a log written before a field with a default existed reads with that default)."""
    def build(cls: type, table: dict[str, Any], where: str) -> Any:
        names = [f.name for f in dataclasses.fields(cls)
                 if f.name in table or (f.default is dataclasses.MISSING
                                        and f.default_factory is dataclasses.MISSING)]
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
            plant_rate_hz=float(summary["plant_rate_hz"]),
            headwind_mps=float(summary.get("headwind_mps", 0.0)))  # older logs: still air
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
