"""SIGKILL of the service mid-landing, restarted at once as systemd's ``Restart=always`` would
do: the emulator and the service as separate ``uavbrake`` processes on udp_multicast CAN
(``service.harness.processes``). Run it inside a private network namespace (see
test_process_faults.py); prints one JSON object.

    python -m tests.reliability.kill_restart_processes OUT_DIR KILL_AFTER_S

``KILL_AFTER_S``: wall time after the emulator starts at which the service is killed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from service.harness.processes import Buses, NotifySocket, ServiceProcess, emulator_argv

CHANNEL = "239.74.163.7"
RATE_HZ = 500.0
EMULATOR_TIMEOUT_S = 120.0


def main() -> int:
    out, kill_after_s = Path(sys.argv[1]), float(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    buses = Buses.on_loopback("udp_multicast", CHANNEL)
    with NotifySocket(out / "notify") as notify:

        def start(name: str) -> tuple[ServiceProcess, float]:
            """One service process and the wall time [s] its READY=1 arrived."""
            service = ServiceProcess(buses, [], out / name, notify, out / f"{name}.err")
            service.wait_ready()
            return service, time.time()

        first, _ = start("first")
        emulator = subprocess.Popen(
            emulator_argv(buses, "dry", RATE_HZ, result=out / "emulator.json"),
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        second = None
        try:
            time.sleep(kill_after_s)
            kill_s = time.time()
            first.stop(signal.SIGKILL, timeout_s=10.0)
            killed_s = time.time()          # the process has exited: it logged nothing later
            second, ready_s = start("second")
            _, emulator_err = emulator.communicate(timeout=EMULATOR_TIMEOUT_S)
        finally:
            for service in (first, second):
                if service is not None:
                    service.stop()
            if emulator.poll() is None:
                emulator.kill()
    result = {"kill_s": kill_s, "killed_s": killed_s, "ready_after_kill_s": ready_s - kill_s,
              "first_rc": first.popen.returncode,
              "second_rc": second.popen.returncode if second else None,
              "emulator_rc": emulator.returncode, "emulator_stderr": emulator_err[-2000:],
              "first_logs": [str(p) for p in sorted((out / "first").glob("*.mcap"))],
              "second_logs": [str(p) for p in sorted((out / "second").glob("*.mcap"))]}
    if emulator.returncode == 0:
        result["emulator"] = json.loads((out / "emulator.json").read_text())
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
