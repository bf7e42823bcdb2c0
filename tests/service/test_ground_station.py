"""A real ground station against `uavbrake service` (``service.harness.ground_station``):
MAVProxy fetches the parameters (by MAVLink FTP), shows them, downloads the parameter metadata
and finds it valid, sets one and reads it back, sees a
refusal explained, finds the values again after a restart and after a SIGKILL, and saves and
loads a `.parm` file, one with the names before the parameter table too."""

from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import jsonschema
import pytest

pytest.importorskip("MAVProxy.mavproxy", reason="MAVProxy is not installed: it is pinned in "
                    "requirements.lock, which ./run installs")
from service.harness.ground_station import MavProxy, ServiceProcess, parameter_count
from service.harness.in_process import free_udp_port

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


def test_mavproxy_fetches_sets_and_keeps_parameters_across_restarts(tmp_path: Path) -> None:
    count = parameter_count()
    service = ServiceProcess(tmp_path, free_udp_port(), free_udp_port())
    service.start()
    assert "0 stored param values applied" in service.up_line()
    gcs = MavProxy(service.gcs_port, tmp_path)
    try:
        # 1. The parameters, by MAVLink FTP (MAVProxy fetches at connection and on command).
        gcs.expect(rf"Received {count} parameters \(ftp\)")
        gcs.fetch(count)
        gcs.command("param show BRK_*")
        names = set()
        while len(names) < count:
            names.add(gcs.expect(r"^(BRK_\w+)\s+-?[0-9.e+-]+$").group(1))
            gcs.seen.clear()
        # The metadata a ground station shows, over the wire: valid, and the same parameters.
        served = tmp_path / "parameters.json"
        gcs.command(f"ftp get parameters.json {served}")
        size = int(gcs.expect(rf"Wrote (\d+) bytes to {re.escape(str(served))}").group(1))
        deadline = time.monotonic() + 10.0  # MAVProxy says so before it closes the file
        while served.stat().st_size < size and time.monotonic() < deadline:
            time.sleep(0.05)
        metadata = json.loads(served.read_text())
        jsonschema.validate(metadata, json.loads(
            (ROOT / "protocols" / "parameter_metadata_schema.json").read_text()))
        assert {p["name"] for p in metadata["parameters"]} == names
        # 2. A set, read back.
        gcs.command("param set BRK_K1 45")
        gcs.expect(r"AP: param BRK_K1 = 45$")
        assert gcs.shown("BRK_K1") == 45.0
        # 3. A refusal, explained.
        gcs.command("param set BRK_SLIP_MAX 7")
        gcs.expect(r"AP: BRK_SLIP_MAX = 7 refused: max 0\.6$")
        assert gcs.shown("BRK_SLIP_MAX") == 0.5
        gcs.command("param set BRK_LOOP_HZ 1000")
        gcs.expect(r"AP: param BRK_LOOP_HZ = 1000 at next start$")
        # 5a. A .parm file saved.
        saved = tmp_path / "day.parm"
        gcs.command(f"param save {saved}")
        gcs.expect(r"Saved \d+ parameters to")
        assert re.search(r"^BRK_K1\s+45", saved.read_text(), re.M)
        # 4. A restart, then a SIGKILL and a restart: the values are there, and the restart
        # parameter is in force.
        service.stop()
        service.start()
        up = service.up_line()
        assert "1000 Hz up" in up and "2 stored param values applied" in up
        gcs.fetch(count)
        assert gcs.shown("BRK_K1") == 45.0 and gcs.shown("BRK_LOOP_HZ") == 1000.0
        gcs.command("param set BRK_K2 120")
        gcs.expect(r"AP: param BRK_K2 = 120$")
        service.stop(signal.SIGKILL)
        service.start()
        assert "3 stored param values applied" in service.up_line()
        gcs.fetch(count)
        assert gcs.shown("BRK_K2") == 120.0 and gcs.shown("BRK_K1") == 45.0
        # 5b. The saved file loads: BRK_K1 and BRK_K2 go back to its values.
        gcs.command("param set BRK_K1 50")
        gcs.expect(r"AP: param BRK_K1 = 50$")
        gcs.command(f"param load {saved}")
        gcs.expect(r"AP: param BRK_K1 = 45$")
        gcs.expect(rf"Loaded {count} parameters from")
        assert gcs.shown("BRK_K1") == 45.0
        # A .parm file with the names before the table loads too (forceload: MAVProxy's load
        # skips names it did not fetch).
        legacy = tmp_path / "legacy.parm"
        legacy.write_text("K1_PER_S 41\n")
        gcs.command(f"param forceload {legacy}")
        gcs.expect(r"AP: param K1_PER_S is now BRK_K1$")
        gcs.expect(r"AP: param BRK_K1 = 41$")
        gcs.fetch(count)
        assert gcs.shown("BRK_K1") == 41.0
    finally:
        gcs.close()
        service.stop(signal.SIGKILL)
