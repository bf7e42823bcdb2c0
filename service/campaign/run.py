"""``uavbrake campaign``: Monte Carlo landing campaigns on Dask distributed.

Every (landing, ``[[compare]]`` entry) pair is one Dask task, ``run_landing``: it loads the
drawn scenario from its TOML text and runs ``plant_emulator.sim.simulate``, the function behind
``uavbrake sim --json``, whose metrics become the row. This process (the client) draws each
landing (``service.campaign.spec``), writes its scenario file to ``DIR/scenarios/``, keeps a bounded
window of tasks on the cluster and writes finished rows as Parquet part files under
``DIR/results/`` (``ResultStore``): at least once a second, each file complete (written aside,
then renamed), so a killed campaign loses only the landings in flight and at most a second of
finished rows, and ``--resume`` runs what no part holds. At the end the parts are compacted into
``DIR/results.parquet`` and the report is written (``service.campaign.report``).

A worker that dies mid-task loses nothing: the scheduler runs its task again elsewhere, and the
client takes one result per task, so no row is written twice.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import json
import logging
import os
import shlex
import signal
import socket
import sys
import threading
import time
import tomllib
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from plant_emulator.scenario import scenario_from_table
from plant_emulator.sim import simulate
from protocols.errors import ConfigError
from service.campaign.spec import CampaignSpec, Comparison, Landing, load_spec, scenario_toml
from service.config import ServiceConfig, load_service_config
from service.core import controllers
from service.core.controllers.base import SlipReference

FLUSH_INTERVAL_S = 1.0
"""Finished rows wait at most this long before a part file holds them [s]."""
FLUSH_ROWS = 500
"""A part file is written at once when this many rows wait."""
WINDOW_PER_WORKER_THREAD = 4
"""Tasks kept on the cluster per worker thread: enough that no worker waits for the client,
few enough that the scheduler holds a bounded queue whatever the campaign's size."""
KEY_COLUMNS = ("index", "case")
"""A row's identity: the landing's index and the ``[[compare]]`` entry's case."""
WALL_CLOCK_COLUMNS = ("wall_time_s", "realtime_factor", "task_wall_s", "task_cpu_s", "worker")
"""Columns that depend on the machine and the moment, not on the landing."""


@dataclass(frozen=True, slots=True)
class LandingTask:
    """What a worker needs for one row: the scenario as text, so no shared file system is
    needed, the controller and the seed."""

    index: int
    comparison: Comparison
    scenario_toml: str
    seed: int
    """Sensor-noise seed (``uavbrake sim --seed``)."""


def _cell(value: Any) -> Any:
    """A metric as a Parquet cell: scalars as they are, nested values (``plant``) as JSON."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return json.dumps(value, allow_nan=True)


@functools.cache
def _service_config() -> ServiceConfig:
    """The service configuration every landing of this worker process runs with, loaded once
    (``uavbrake sim``'s: the shipped file, or ``$UAVBRAKE_CONFIG``)."""
    return load_service_config()


def run_landing(task: LandingTask) -> dict[str, Any]:
    """One row (runs on a worker): ``index``, ``case``, every metric of ``uavbrake sim --json``
    for this scenario, controller and seed, and the task's own wall and CPU time [s]."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    table = tomllib.loads(task.scenario_toml)
    scenario = scenario_from_table(table, f"scenario {table['name']}.toml", str(table["name"]))
    c = task.comparison
    reference = SlipReference.parse(c.slip_reference) if c.slip_reference else None
    metrics = simulate(scenario, c.controller, reference, task.seed,
                       controllers.parse_gain_overrides(list(c.set)),
                       service_config=_service_config(), record_state=False).metrics
    row: dict[str, Any] = {"index": task.index, "case": c.case}
    row.update({k: _cell(v) for k, v in metrics.items()})
    row.setdefault("model_error", _cell({}))  # present in every row, so every part has it
    row["task_wall_s"] = time.perf_counter() - wall0
    row["task_cpu_s"] = time.process_time() - cpu0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


# --- results on disk ---------------------------------------------------------------------------

class ResultStore:
    """``DIR/results/part-*.parquet``, written as rows finish, and their compaction.

    Used as a context manager: a thread writes the waiting rows every ``FLUSH_INTERVAL_S``
    (so a finished row waits at most that long, however long the next landing takes), ``add``
    writes them at once when ``FLUSH_ROWS`` wait, and the exit writes the rest."""

    def __init__(self, out_dir: Path) -> None:
        self.parts_dir = out_dir / "results"
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        self.path = out_dir / "results.parquet"
        self._pending: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session = uuid.uuid4().hex[:8]
        self._written = 0
        for stale in self.parts_dir.glob("*.tmp"):  # a part being written when killed
            stale.unlink()

    def __enter__(self) -> ResultStore:
        self._thread = threading.Thread(target=self._flush_every_interval,
                                        name="campaign-parts", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.flush()

    def _flush_every_interval(self) -> None:
        while not self._stop.wait(FLUSH_INTERVAL_S):
            self.flush()

    def parts(self) -> list[Path]:
        return sorted(self.parts_dir.glob("part-*.parquet"))

    def done(self) -> set[tuple[int, str]]:
        """The (index, case) of every row already in a part file."""
        import pyarrow.parquet as pq

        keys: set[tuple[int, str]] = set()
        for part in self.parts():
            t = pq.read_table(part, columns=list(KEY_COLUMNS))
            keys.update(zip(t.column("index").to_pylist(), t.column("case").to_pylist(),
                            strict=True))
        return keys

    def add(self, row: dict[str, Any]) -> None:
        with self._lock:
            self._pending.append(row)
            if len(self._pending) >= FLUSH_ROWS:
                self._write_pending()

    def flush(self) -> None:
        """Write the waiting rows as one part file (aside, then renamed: a part is whole)."""
        with self._lock:
            self._write_pending()

    def _write_pending(self) -> None:
        if not self._pending:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        columns: dict[str, None] = {}
        for row in self._pending:
            columns.update(dict.fromkeys(row))
        table = pa.Table.from_pylist([{c: row.get(c) for c in columns}
                                      for row in self._pending])
        path = self.parts_dir / f"part-{self._session}-{self._written:05d}.parquet"
        tmp = path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self._written += 1
        self._pending.clear()

    def compact(self, order: list[str]) -> tuple[int, int]:
        """Every part's rows in ``DIR/results.parquet``, sorted by index and then by the
        ``order`` of the cases; a key in two parts (two clients on one folder) is kept once.
        Returns (rows, duplicates dropped)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        tables = [pq.read_table(p) for p in self.parts()]
        if not tables:
            raise ConfigError(f"{self.parts_dir}: no results to compact")
        table = pa.concat_tables(tables, promote_options="permissive")
        rank = {case: k for k, case in enumerate(order)}
        keys = list(zip(table.column("index").to_pylist(), table.column("case").to_pylist(),
                        strict=True))
        first: dict[tuple[int, str], int] = {}
        for k, key in enumerate(keys):
            first.setdefault(key, k)
        chosen = sorted(first.items(), key=lambda kv: (kv[0][0], rank.get(kv[0][1], len(rank))))
        table = table.take([k for _, k in chosen])
        tmp = self.path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)
        return table.num_rows, len(keys) - len(first)


# --- progress ------------------------------------------------------------------------------------

class ProgressBar:
    """``[#####.....] 120/400 landings  3.1 landings/s  ETA 1:30`` on ``stream``: redrawn in
    place on a terminal, a line every ``line_interval_s`` elsewhere (a CI log)."""

    def __init__(self, total: int, stream: TextIO, clock: Callable[[], float] = time.monotonic,
                 line_interval_s: float = 10.0) -> None:
        self.total = total
        self.stream = stream
        self._clock = clock
        self._t0 = clock()
        self._tty = stream.isatty()
        self._interval_s = 0.2 if self._tty else line_interval_s
        self._last = -1e9
        self.done = 0

    def text(self) -> str:
        elapsed = max(self._clock() - self._t0, 1e-9)
        rate = self.done / elapsed
        left = (self.total - self.done) / rate if rate > 0 else None
        eta = "--:--" if left is None else f"{int(left // 60)}:{int(left % 60):02d}"
        width = 30
        filled = round(width * self.done / self.total) if self.total else width
        return (f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} landings  "
                f"{rate:.2f} landings/s  ETA {eta}")

    def update(self, done: int) -> None:
        self.done = done
        now = self._clock()
        if now - self._last < self._interval_s and done < self.total:
            return
        self._last = now
        if self._tty:
            print(f"\r{self.text()}\033[K", end="", file=self.stream, flush=True)
        else:
            print(self.text(), file=self.stream, flush=True)

    def close(self) -> None:
        if self._tty:
            print(file=self.stream, flush=True)


# --- the engine --------------------------------------------------------------------------------

def _check_engine(workers: int | None, scheduler: str | None) -> None:
    if scheduler and workers is not None:
        raise ConfigError("--workers sizes a local cluster; with --scheduler the cluster has "
                          "the workers its `dask worker` processes give it")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be at least 1")
    if scheduler and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://",
                                               "wss://", "ucx://")):
        raise ConfigError(f"--scheduler {scheduler}: expected an address such as "
                          f"tcp://HOST:8786")


def source_fingerprint() -> str:
    """SHA-256 of this uavbrake's sources and shipped configs (every ``.py`` of ``protocols``,
    ``service`` and ``plant_emulator``, every ``.toml`` of the configs), 16 hex digits: equal on
    two machines, the same landing gives the same row on both."""
    import hashlib

    import plant_emulator
    import protocols
    import service
    from service.core.resources import config_file

    digest = hashlib.sha256()
    roots = [(Path(m.__file__).parent, "*.py") for m in (protocols, service, plant_emulator)
             if m.__file__]
    for root, pattern in [*roots, (config_file(), "*.toml")]:
        for path in sorted(root.rglob(pattern)):
            if pattern == "*.py" and "configs" in path.relative_to(root).parts:
                continue  # service/configs/ in a wheel, configs/ beside it in a checkout
            digest.update(path.relative_to(root).as_posix().encode() + b"\0")
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def check_workers(client_fingerprint: str, workers: dict[str, str]) -> None:
    """ConfigError unless every worker (address -> ``source_fingerprint()``) runs the client's
    uavbrake: a worker with other code would write rows its command does not reproduce."""
    other = {w: f for w, f in workers.items() if f != client_fingerprint}
    if other:
        listed = ", ".join(f"{w} ({f})" for w, f in sorted(other.items()))
        raise ConfigError(f"workers {listed} run another uavbrake than this client "
                          f"({client_fingerprint}): install the same one on every worker")


@contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """A ``distributed.Client``: on the cluster at ``scheduler`` (``tcp://HOST:PORT``), or on a
    ``LocalCluster`` of ``workers`` single-threaded worker processes on 127.0.0.1 (default:
    one per core), closed on exit."""
    from distributed import Client, LocalCluster

    _check_engine(workers, scheduler)
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as e:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({e})") from None
        with client, _quiet_after_interrupt():
            yield client
        return
    n = workers if workers is not None else len(os.sched_getaffinity(0))
    # Ctrl-C reaches every process of the terminal's group: the worker processes, started with
    # SIGINT ignored (inherited), leave it to this one, which stops them in order, instead of
    # each printing a traceback.
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN) \
        if threading.current_thread() is threading.main_thread() else None
    # The workers' own logs are silenced below CRITICAL: a landing that fails raises its
    # exception here (``_run_rows`` stops the campaign with it), a worker that dies raises
    # KilledWorker, and at a Ctrl-C a worker whose heartbeat met the closing scheduler logged
    # an ERROR with a traceback on the terminal (one CI run of the Ctrl-C test).
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None,
                               silence_logs=logging.CRITICAL)
    finally:
        if handler is not None:
            signal.signal(signal.SIGINT, handler)
    with cluster, Client(cluster) as client, _quiet_after_interrupt():
        yield client


@contextmanager
def _quiet_after_interrupt() -> Iterator[None]:
    """Ctrl-C: the client's event-loop thread, cut off mid-call, may log a callback's traceback
    while the cluster shuts down (tornado.application, distributed); the campaign says
    "interrupted" and keeps its rows, so those loggers are silenced by the SIGINT handler
    itself, before the KeyboardInterrupt reaches the client's call."""
    def interrupted(signum: int, frame: Any) -> None:
        for name in ("tornado.application", "tornado", "distributed", "asyncio"):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, interrupted) \
        if threading.current_thread() is threading.main_thread() else None
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


@dataclass(frozen=True, slots=True)
class CampaignResult:
    out_dir: Path
    rows: int
    """Rows in ``results.parquet``."""
    ran: int
    """Rows this call ran (the rest were already written)."""
    skipped: int
    """Rows found already written (``--resume``)."""
    duplicates: int
    """Rows found twice in the parts and kept once (0 unless two clients shared DIR)."""
    wall_s: float
    """This call's wall time for the landings, connection and compaction included [s]."""
    workers: int
    """Worker threads on the cluster when the campaign started."""
    report: Path | None


def sim_command(landing_file: Path, comparison: Comparison, seed: int) -> str:
    """The ``uavbrake sim`` command that reproduces a row."""
    return shlex.join(["uavbrake", "sim", "--scenario", str(landing_file),
                       *comparison.sim_arguments(), "--seed", str(seed), "--json"])


@contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """Hold ``DIR/campaign.lock``: one campaign at a time in a folder."""
    with (out_dir / "campaign.lock").open("w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"{out_dir}: another campaign is running in this folder") from None
        yield


def _prepare(spec: CampaignSpec, out_dir: Path, resume: bool) -> None:
    """Keep the spec beside the results; refuse to mix two specs in one folder."""
    text = spec.path.read_text()
    kept = out_dir / "spec.toml"
    if kept.exists() and kept.read_text() != text:
        raise ConfigError(f"{out_dir} holds a campaign of another spec ({kept}); give that "
                          f"spec, or another --out")
    if not resume and any((out_dir / "results").glob("part-*.parquet")):
        raise ConfigError(f"{out_dir} already holds results: --resume to complete them, or "
                          f"another --out")
    kept.write_text(text)


def write_scenario(out_dir: Path, landing: Landing, spec: CampaignSpec) -> tuple[Path, str]:
    """``DIR/scenarios/NAME-INDEX.toml`` of ``landing`` (rewritten only if it differs), and its
    text."""
    text = scenario_toml(landing.table, header=(
        f"Landing {landing.index} of campaign {spec.name} (spec {spec.path.name}, master seed "
        f"{spec.seed}),\nbase scenario {spec.scenario}, drawn: "
        + ", ".join(f"{k} = {v!r}" for k, v in landing.drawn.items())))
    path = out_dir / "scenarios" / f"{landing.name}.toml"
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path, text


def _run_rows(spec: CampaignSpec, out: Path, store: ResultStore, todo: list[tuple[int, int]],
              dask: Any, threads: int, bar: ProgressBar | None) -> int:
    """Run the rows ``todo`` ((index, case number), in order) on the client ``dask``, a bounded
    window of tasks at a time, each finished row into ``store``; returns how many ran. On an
    exception (a failed landing, Ctrl-C) the finished rows are written and the rest cancelled."""
    from distributed import as_completed

    window = max(WINDOW_PER_WORKER_THREAD * threads, 8)
    pending = iter(todo)
    landings: dict[int, tuple[Landing, Path, str]] = {}
    remaining: dict[int, int] = {}
    for index, _ in todo:
        remaining[index] = remaining.get(index, 0) + 1
    meta: dict[Any, tuple[int, int]] = {}
    session = uuid.uuid4().hex[:8]

    def submit() -> Any | None:
        item = next(pending, None)
        if item is None:
            return None
        index, k = item
        if index not in landings:
            landing = spec.landing(index)
            landings[index] = (landing, *write_scenario(out, landing, spec))
        landing, _, text = landings[index]
        future = dask.submit(run_landing, LandingTask(index, spec.compare[k], text, landing.seed),
                             key=f"landing-{session}-{index}-{k}", pure=False)
        meta[future] = item
        return future

    futures = as_completed([f for f in (submit() for _ in range(window)) if f])
    finished = 0
    try:
        for future in futures:
            index, k = meta.pop(future)
            row = future.result()
            landing, path, _ = landings[index]
            store.add({**{key: row.pop(key) for key in KEY_COLUMNS},
                       "seed": landing.seed, **landing.drawn, **row,
                       "scenario_file": str(path.relative_to(out)),
                       "command": sim_command(path.resolve(), spec.compare[k], landing.seed)})
            remaining[index] -= 1
            if remaining[index] == 0:  # every case of this landing is written
                del landings[index], remaining[index]
            finished += 1
            if bar is not None:
                bar.update(finished)
            nxt = submit()
            if nxt is not None:
                futures.add(nxt)
    finally:
        for f in meta:
            f.cancel()
    return finished


def run_campaign(spec_path: str | Path, out_dir: str | Path, workers: int | None = None,
                 scheduler: str | None = None, resume: bool = False,
                 progress: TextIO | None = sys.stderr, report: bool = True,
                 client: Any | None = None) -> CampaignResult:
    """Run (or with ``resume``, complete) the campaign of ``spec_path`` into ``out_dir``.

    ``client``: a ``distributed.Client`` to run on instead of making one (the benchmark times
    the landings without the cluster's start). Raises ConfigError on a bad spec or folder
    before any landing runs, and the first landing's exception if one fails (the rows before
    it are kept)."""
    spec = load_spec(spec_path)
    if client is None:
        _check_engine(workers, scheduler)
    out = Path(out_dir)
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    with _locked(out):
        _prepare(spec, out, resume)
        store = ResultStore(out)
        done = store.done()
        todo = [(index, k) for index in range(spec.landings)
                for k, c in enumerate(spec.compare) if (index, c.case) not in done]
        finished = threads = 0
        if todo:  # a complete campaign resumed needs no cluster
            with store, contextlib.nullcontext(client) if client is not None else \
                    dask_client(workers, scheduler) as dask:
                threads = sum(dask.nthreads().values())
                check_workers(source_fingerprint(), dask.run(source_fingerprint))
                bar = ProgressBar(len(todo), progress) if progress is not None else None
                try:
                    finished = _run_rows(spec, out, store, todo, dask, threads, bar)
                finally:
                    if bar is not None:
                        bar.close()
        rows, duplicates = store.compact([c.case for c in spec.compare])
        report_path = None
        if report:
            from service.campaign.report import write_report

            report_path = write_report(spec, store.path, out)
    return CampaignResult(out, rows, finished, len(done), duplicates,
                          time.perf_counter() - wall0, threads, report_path)
