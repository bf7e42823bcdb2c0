"""One emulator-in-the-loop landing across processes: the emulator and the service as two
``uavbrake`` processes on real buses. Run it inside a private network namespace (udp_multicast)
or the vcan VM (socketcan); it prints one JSON object: the emulator's result and the service's
exit status and log.

    python tests/service/landing_processes.py OUT_DIR SCENARIO CAN_INTERFACE CAN_CHANNEL RATE_HZ \
        EMULATOR_TIMEOUT_S [SECTION.KEY=VALUE ...]

Settings after the timeout are passed to the service as ``--set``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> int:
    out_dir, scenario, interface, channel, rate, timeout = sys.argv[1:7]
    timeout_s = float(timeout)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # As root both loops run SCHED_FIFO, as on the aircraft: a loaded CI machine then cannot
    # starve them.
    fifo = 40 if os.geteuid() == 0 else 0
    settings = [f"mavlink.connection=udpin:127.0.0.1:{port}", f"can.interface={interface}",
                f"can.channel={channel}", f"loop.rate_hz={float(rate)}",
                f"loop.sched_fifo_priority={fifo}", *sys.argv[7:]]
    notify = out / "notify"
    ready = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ready.bind(str(notify))
    ready.settimeout(120.0)
    exe = [sys.executable, "-m", "service.cli"]
    with (out / "service.err").open("w") as service_err:
        service = subprocess.Popen(
            [*exe, "service", "--config", str(ROOT / "configs/service.toml"),
             *(a for item in settings for a in ("--set", item)), "--log-dir", str(out / "logs")],
            env={**os.environ, "NOTIFY_SOCKET": str(notify)}, stderr=service_err, cwd=ROOT)
    try:
        while b"READY=1" not in ready.recv(256):
            pass
        try:
            emulator = subprocess.run(
                [*exe, "emulator", "--scenario", scenario, "--mavlink",
                 f"udpout:127.0.0.1:{port}", "--can-interface", interface, "--can-channel",
                 channel, "--rate-hz", rate, "--sched-fifo-priority", str(fifo),
                 "--result", str(out / "emulator.json")],
                capture_output=True, text=True, timeout=timeout_s, cwd=ROOT, check=False)
        except subprocess.TimeoutExpired as e:
            stderr = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
            emulator = subprocess.CompletedProcess(e.cmd, -9, "", f"TIMEOUT\n{stderr}")
    finally:
        service.send_signal(signal.SIGTERM)
        try:
            service_rc = service.wait(timeout=20)
        except subprocess.TimeoutExpired:
            service.kill()
            service_rc = -9
        ready.close()
    result = {"emulator_rc": emulator.returncode, "emulator_stderr": emulator.stderr[-2000:],
              "service_rc": service_rc,
              "service_stderr": (out / "service.err").read_text()[-4000:],
              "logs": [str(p) for p in sorted((out / "logs").glob("*.mcap"))]}
    if emulator.returncode == 0:
        result["emulator"] = json.loads((out / "emulator.json").read_text())
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
