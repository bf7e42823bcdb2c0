"""One emulator-in-the-loop landing across processes: the emulator and the service as two
``uavbrake`` processes on real buses (``service.harness.processes``). Run it inside a private
network namespace (udp_multicast) or the vcan VM (socketcan); it prints one JSON object: the
emulator's result and the service's exit status and log.

    python -m tests.harness.landing_processes OUT_DIR SCENARIO CAN_INTERFACE CAN_CHANNEL \
        RATE_HZ EMULATOR_TIMEOUT_S [--set SECTION.KEY=VALUE ...] [--command-timeout-s S]

``--set`` goes to the service (after this script's own settings, so it wins: ``--set
loop.rate_hz=50`` runs the service slower than the emulator's RATE_HZ); ``--command-timeout-s``
to the emulator. With ``--set mavlink.signing_key_file=FILE`` the emulator signs with that key,
as the autopilot does.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from service.harness.in_process import LOOP_FIFO_PRIORITY
from service.harness.processes import (
    Buses,
    NotifySocket,
    ServiceProcess,
    emulator_argv,
    run_emulator,
    service_signing_key_file,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for name in ("out_dir", "scenario", "interface", "channel"):
        parser.add_argument(name)
    parser.add_argument("rate_hz", type=float)
    parser.add_argument("timeout_s", type=float)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--command-timeout-s", type=float)
    args = parser.parse_args()
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    buses = Buses.on_loopback(args.interface, args.channel)
    # As root both loops run SCHED_FIFO, as on the aircraft: a loaded CI machine then cannot
    # starve them.
    fifo = LOOP_FIFO_PRIORITY if os.geteuid() == 0 else 0
    settings = [f"loop.rate_hz={args.rate_hz}", f"loop.sched_fifo_priority={fifo}", *args.set]
    with NotifySocket(out / "notify") as notify:
        service = ServiceProcess(buses, settings, out / "logs", notify, out / "service.err")
        try:
            service.wait_ready()
            emulator = run_emulator(emulator_argv(
                buses, args.scenario, args.rate_hz, sched_fifo_priority=fifo,
                result=out / "emulator.json", command_timeout_s=args.command_timeout_s,
                signing_key_file=service_signing_key_file(settings)),
                args.timeout_s)
        finally:
            service_rc = service.stop()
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
