"""A real Dask cluster of processes on loopback for the campaign tests, and small specs."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from service.campaign.run import WALL_CLOCK_COLUMNS

BIN = Path(sys.executable).parent
START_TIMEOUT_S = 60.0
"""A loaded 2-core machine starts a scheduler and two workers in a few seconds."""
WALL_CLOCK = {*WALL_CLOCK_COLUMNS, "command", "scenario_file"}
"""Columns that depend on the machine, the moment or the output folder."""


def tiny_spec(folder: Path, landings: int, name: str = "tiny",
              compare: tuple[str, ...] = ('controller = "pid"\nslip_reference = "fixed:0.1"',)
              ) -> Path:
    """A spec of short landings (light, 25-35 m/s: about 2.5 s simulated each)."""
    cases = "\n".join(f"[[compare]]\n{c}\n" for c in compare)
    path = folder / f"{name}.toml"
    path.write_text(f"""name = "{name}"
scenario = "light"
landings = {landings}
seed = 7
{cases}
[draw]
"initial.speed_mps" = {{ uniform = [25.0, 35.0] }}
"aircraft.mass_kg" = {{ uniform = [3000.0, 4000.0] }}
headwind_mps = {{ uniform = [-3.0, 6.0] }}
runway = {{ surfaces = ["dry-asphalt", "wet-asphalt"] }}
""")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Cluster:
    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]]


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)


@contextlib.contextmanager
def loopback_cluster(workers: int, log_dir: Path) -> Iterator[Cluster]:
    """``dask scheduler`` and ``workers`` x ``dask worker --nthreads 1 --no-nanny`` as processes
    on 127.0.0.1 (no nanny: a killed worker stays dead), stopped on exit."""
    from distributed import Client

    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    log = (log_dir / "scheduler.log").open("wb")
    scheduler = subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                                  "--port", str(port), "--no-dashboard"],
                                 stdout=log, stderr=subprocess.STDOUT)
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for k in range(workers):
            wlog = (log_dir / f"worker{k}.log").open("wb")
            procs.append(subprocess.Popen(
                [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-nanny",
                 "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{k}"],
                stdout=wlog, stderr=subprocess.STDOUT))
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            try:
                with Client(address, timeout="5s") as client:
                    client.wait_for_workers(workers, timeout=START_TIMEOUT_S)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield Cluster(address, scheduler, procs)
    finally:
        for p in procs:
            _stop(p)
        _stop(scheduler)


def rows(path: Path) -> list[dict[str, object]]:
    import pyarrow.parquet as pq

    return list(pq.read_table(path).to_pylist())


def part_keys(out: Path) -> list[tuple[int, str]]:
    """Every (index, case) in the part files, duplicates kept."""
    import pyarrow.parquet as pq

    keys: list[tuple[int, str]] = []
    for part in sorted((out / "results").glob("part-*.parquet")):
        t = pq.read_table(part, columns=["index", "case"])
        keys += list(zip(t.column("index").to_pylist(), t.column("case").to_pylist(),
                         strict=True))
    return keys


def wait_for_rows(out: Path, at_least: int, timeout_s: float = 120.0) -> int:
    """Wait until the part files hold ``at_least`` rows; returns how many they hold."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            n = len(part_keys(out))
        except OSError:
            n = 0
        if n >= at_least:
            return n
        time.sleep(0.1)
    raise TimeoutError(f"{out}: fewer than {at_least} rows after {timeout_s} s")
