"""A SIGKILL of the primary mid-landing with a warm standby waiting: the emulator and two
``uavbrake service`` processes sharing a ``[loop] primary_lock_file``, on udp_multicast CAN
(``service.harness.processes``). Run it inside a private network namespace
(``run_in_namespace``); prints one JSON object.

    python -m service.harness.takeover OUT_DIR KILL_AFTER_S [STOP_S]

``KILL_AFTER_S``: wall time after the emulator starts at which the primary is killed; with
``STOP_S``, it is stopped (SIGSTOP) for that long instead, continued, and killed only at the
end: a stalled primary keeps its lock, and the standby must not take over.
``takeover_s`` reads the result: from the kill to the standby's first BRAKING loop.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from protocols.mcap_log import TOPIC_LOOP, read_log
from service.harness.processes import Buses, NotifySocket, ServiceProcess, emulator_argv

CHANNEL = "239.74.163.9"
RATE_HZ = 500.0
EMULATOR_TIMEOUT_S = 120.0


def main() -> int:
    out, kill_after_s = Path(sys.argv[1]), float(sys.argv[2])
    stop_s = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
    out.mkdir(parents=True, exist_ok=True)
    buses = Buses.on_loopback("udp_multicast", CHANNEL)
    lock = [f"loop.primary_lock_file={out / 'primary.lock'}"]
    with NotifySocket(out / "notify-a") as notify_a, NotifySocket(out / "notify-b") as notify_b:
        primary = ServiceProcess(buses, lock, out / "primary", notify_a, out / "primary.err")
        primary.wait_ready()
        standby = ServiceProcess(buses, lock, out / "standby", notify_b, out / "standby.err")
        standby.wait_ready()  # READY=1, STATUS=standby: imported, waiting on the lock
        emulator = subprocess.Popen(
            emulator_argv(buses, "dry", RATE_HZ, result=out / "emulator.json"),
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(kill_after_s)
            standby_logs_before = sorted((out / "standby").glob("*.mcap"))
            kill_s = time.time()
            if stop_s > 0.0:
                primary.popen.send_signal(signal.SIGSTOP)
                time.sleep(stop_s)
                primary.popen.send_signal(signal.SIGCONT)
            else:
                primary.stop(signal.SIGKILL, timeout_s=10.0)
            _, emulator_err = emulator.communicate(timeout=EMULATOR_TIMEOUT_S)
        finally:
            # The standby first: stopped first, a live primary would hand it the lock.
            for service in (standby, primary):
                service.stop()
            if emulator.poll() is None:
                emulator.kill()
    result = {"kill_s": kill_s, "primary_rc": primary.popen.returncode,
              "standby_rc": standby.popen.returncode, "emulator_rc": emulator.returncode,
              "emulator_stderr": emulator_err[-2000:],
              "standby_logs_before_kill": [str(p) for p in standby_logs_before],
              "primary_logs": [str(p) for p in sorted((out / "primary").glob("*.mcap"))],
              "standby_logs": [str(p) for p in sorted((out / "standby").glob("*.mcap"))],
              "standby_stderr": standby.stderr()}
    if emulator.returncode == 0:
        result["emulator"] = json.loads((out / "emulator.json").read_text())
    print(json.dumps(result))
    return 0


def takeover_s(result: dict[str, Any]) -> float:
    """From the primary's SIGKILL to the standby's first BRAKING loop record [s] (inf: the
    standby never braked)."""
    logs = result["standby_logs"]
    if not logs:
        return math.inf
    msgs, _ = read_log(logs[0])
    braking = [m.log_time_ns for m in msgs.get(TOPIC_LOOP, []) if any(
        w["mode"] == "BRAKING" for w in m.data["wheels"])]
    return braking[0] / 1e9 - result["kill_s"] if braking else math.inf


def run_in_namespace(out: Path, kill_after_s: float, stop_s: float = 0.0,
                     timeout_s: float = 300.0) -> dict[str, Any]:
    """This module in a private network namespace; its JSON result (RuntimeError with its
    stderr if it failed)."""
    from service.harness import namespaces

    r = subprocess.run(namespaces.in_private_network(
        [sys.executable, "-m", "service.harness.takeover", str(out), f"{kill_after_s:g}",
         f"{stop_s:g}"]),
        capture_output=True, text=True, timeout=timeout_s, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"takeover landing failed ({r.returncode}): {r.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    return result


if __name__ == "__main__":
    sys.exit(main())
