"""The product as deployed: emulator and service as separate processes on real buses.

- udp_multicast CAN inside a private network namespace that has only loopback (needs root:
  ``unshare -n``); nothing leaves the namespace.
- socketcan on vcan0 where the kernel has it (the ``vcan`` marker; CI runs these inside
  ``../shared/tools/vcan-vm`` at 100 Hz, as the VM is about 10x slower).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from plant_emulator.scenario import load_scenario
from plant_emulator.sim import simulate
from protocols.mcap_log import TOPIC_LOOP, read_log
from service.config import load_service_config

HERE = Path(__file__).resolve().parent
NETNS_SETUP = ("ip link set lo up && ip link set lo multicast on && "
               "ip route add 224.0.0.0/4 dev lo && ")


def _has_vcan() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def _landing(cmd_prefix: list[str], out: Path, interface: str, channel: str, rate_hz: int,
             timeout_s: float) -> dict:
    script = f"{sys.executable} {HERE / 'landing_processes.py'} {out} dry {interface} " \
             f"{channel} {rate_hz} {timeout_s - 60}"
    r = subprocess.run([*cmd_prefix, "sh", "-c", script], capture_output=True, text=True,
                       timeout=timeout_s, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result["emulator_rc"] == 0, result["emulator_stderr"] + result["service_stderr"]
    assert result["service_rc"] == 0, result["service_stderr"]
    return result


@pytest.mark.root
@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("unshare") is None
                    or shutil.which("ip") is None, reason="needs root, unshare and ip")
def test_dry_landing_across_processes_on_udp_multicast(tmp_path: Path) -> None:
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        pytest.skip(f"unshare -n not permitted here: {probe.stderr.decode().strip()}")
    result = _landing(["unshare", "-n", "sh", "-c", NETNS_SETUP + 'exec "$0" "$@"'],
                      tmp_path, "udp_multicast", "239.74.163.2", 500, 300)
    e = result["emulator"]
    cfg = load_service_config()
    lockstep = simulate(load_scenario("dry"), cfg.controller.name, cfg.slip_reference()).metrics
    assert e["stopped"]
    assert abs(e["stopping_distance_m"] / lockstep["stopping_distance_m"] - 1.0) < 0.05
    assert e["wheel_lock_time_s"] == 0.0
    assert e["commands_accepted"] > 1000
    (log,) = result["logs"]
    msgs, loss = read_log(log)
    assert loss.complete and len(msgs[TOPIC_LOOP]) > 1000


@pytest.mark.vcan
@pytest.mark.skipif(not _has_vcan(), reason="no vcan0 (no SocketCAN in this kernel)")
def test_dry_landing_on_socketcan_vcan0(tmp_path: Path) -> None:
    """Function, not timing: at 100 Hz in a slow VM the aircraft must stop without a lock."""
    result = _landing([], tmp_path, "socketcan", "vcan0", 100, 900)
    e = result["emulator"]
    assert e["stopped"], f"{e}\n{result['service_stderr']}"
    assert e["wheel_lock_time_s"] == 0.0
    assert e["commands_accepted"] > 200
    assert sum(e["command_rejects"].values()) == 0
