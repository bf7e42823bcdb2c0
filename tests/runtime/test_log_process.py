"""The daemon's log writer process: records round trip, a full pipe drops and counts, a dead
child degrades the log without an exception, and a killed producer's file is still finished."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from protocols.mcap_log import TOPIC_EVENT, TOPIC_LOOP, TOPIC_RUN, LogWriterConfig, read_log
from service.runtime.log_process import LogProcess


def _record(i: int) -> dict:
    return {"t_s": i * 0.002, "loop": {"index": i, "compute_us": float("nan")},
            "wheels": [{"slip": 0.1 * w} for w in range(2)]}


def test_records_round_trip_in_order_and_a_long_frame_arrives_whole(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    log = LogProcess(path, LogWriterConfig())
    assert log.write_run({"source": "test"})
    for i in range(3000):
        assert log.write_loop(_record(i))
    long_text = "x" * 20_000  # several times PIPE_BUF: may go into the pipe in parts
    assert log.write_event(1.5, 4, "test", long_text)
    health = log.close()
    assert log.returncode == 0
    assert not health.degraded and health.records_dropped == 0
    assert health.records_written == 3002
    msgs, loss = read_log(path)
    assert loss.complete
    assert [m.data["loop"]["index"] for m in msgs[TOPIC_LOOP]] == list(range(3000))
    assert msgs[TOPIC_LOOP][0].data["loop"]["compute_us"] is None  # NaN as null
    assert msgs[TOPIC_RUN][0].data == {"source": "test"}
    assert msgs[TOPIC_EVENT][0].data["text"] == long_text


def test_a_full_pipe_drops_and_counts_and_never_waits(tmp_path: Path) -> None:
    path = tmp_path / "b.mcap"
    log = LogProcess(path, LogWriterConfig())
    time.sleep(0.5)  # the child is up and reading
    os.kill(log.pid, signal.SIGSTOP)  # a child that cannot keep up
    try:
        sent = 0
        slowest_s = 0.0
        while sent < 100_000:
            t = time.perf_counter()
            ok = log.write_loop(_record(sent))
            slowest_s = max(slowest_s, time.perf_counter() - t)
            if not ok:
                break
            sent += 1
        assert 0 < sent < 100_000  # the pipe filled
        for i in range(10):
            assert not log.write_loop(_record(sent + i))
        assert log.health().records_dropped == 11
        assert slowest_s < 0.05  # a full pipe refuses at once (margin for a busy machine)
    finally:
        os.kill(log.pid, signal.SIGCONT)
    health = log.close()
    assert health.records_written == sent and health.records_dropped == 11
    msgs, loss = read_log(path)
    assert loss.complete and len(msgs[TOPIC_LOOP]) == sent


def test_a_dead_child_degrades_the_log_and_writes_fail_quietly(tmp_path: Path) -> None:
    log = LogProcess(tmp_path / "c.mcap", LogWriterConfig())
    assert log.write_loop(_record(0))
    os.kill(log.pid, signal.SIGKILL)
    deadline_s = time.monotonic() + 10.0
    while log.poll() is None and time.monotonic() < deadline_s:
        time.sleep(0.01)
    writes = [log.write_loop(_record(i)) for i in range(1, 5)]
    health = log.health()
    assert health.degraded and health.error is not None and "-9" in health.error, health
    assert not any(writes[1:])
    log.close()


PRODUCER = """
import os, sys
from pathlib import Path
from protocols.mcap_log import LogWriterConfig
from service.runtime.log_process import LogProcess
log = LogProcess(Path(sys.argv[1]), LogWriterConfig())
log.write_run({"source": "killed"})
for i in range(500):
    log.write_loop({"t_s": i * 0.002, "loop": {"index": i}})
print(log.pid, flush=True)
os.kill(os.getpid(), 9)
"""


def test_a_killed_producers_file_is_finished_with_every_record_it_wrote(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    r = subprocess.run([sys.executable, "-c", PRODUCER, str(path)], capture_output=True,
                       text=True, timeout=60, check=False)
    assert r.returncode == -signal.SIGKILL, r.stderr
    child = int(r.stdout.split()[0])
    deadline_s = time.monotonic() + 20.0
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline_s:
        time.sleep(0.02)  # the orphaned writer finishes on its own
    msgs, loss = read_log(path)
    assert loss.complete, loss
    assert [m.data["loop"]["index"] for m in msgs[TOPIC_LOOP]] == list(range(500))
