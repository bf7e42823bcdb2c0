"""``uavbrake service`` as systemd runs it with ``StandardError=journal``: each status line on
stderr carries the ``<priority>`` journald reads, its MAV_SEVERITY (NOTICE stays 5)."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from service.harness.runner import free_udp_port


def test_status_lines_on_the_journal_stream_carry_their_priority(tmp_path: Path) -> None:
    notify = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(notify))
    sock.settimeout(30.0)
    err_path = tmp_path / "service.err"
    with err_path.open("w") as err:
        st = os.fstat(err.fileno())
        env = {**os.environ, "NOTIFY_SOCKET": str(notify),
               "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.app.cli", "service", "--set",
             f"mavlink.connection=udpin:127.0.0.1:{free_udp_port()}", "--log-dir",
             str(tmp_path / "logs")], env=env, stderr=err)
        try:
            assert b"READY=1" in sock.recv(256)
            time.sleep(0.5)  # some loops
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=15) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
            sock.close()
    lines = err_path.read_text().splitlines()
    assert lines, "nothing on stderr"
    assert all(re.match(r"<[0-7]>", line) for line in lines), lines
    assert re.fullmatch(r"<6>\[ *\d+\.\d{3}\] uavbrake \S+ 500 Hz up, on the schedule",
                        lines[0]), lines
    assert any(re.fullmatch(r"<5>\[ *\d+\.\d{3}\] uavbrake stopping: brakes released", line)
               for line in lines), lines
    assert re.fullmatch(r"<6>uavbrake service: [1-9]\d* loops, \d+ deadline misses, \d+ overruns; "
                        r"log .*\.mcap", lines[-1]), lines
    # No ground speed, wheel speed or EMA: the wheels fault at once, as warnings.
    assert any(line.startswith("<4>") and "-> FAULT" in line for line in lines), lines
