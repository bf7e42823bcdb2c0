"""Benchmark of the service as a MAVLink component, with a real ground station: MAVProxy's
``param fetch`` (by MAVLink FTP), from the command to its ``Received N parameters (ftp)`` line,
and a ``param set`` from the command to the service's STATUSTEXT about it, against `uavbrake
service` in its own process on loopback (``service.harness.ground_station``). Real time, two
processes: what a user at a ground station waits."""

from __future__ import annotations

import statistics
import tempfile
from importlib.metadata import version
from pathlib import Path
from typing import Any

from service.harness.ground_station import MavProxy, ServiceProcess, parameter_count
from service.harness.in_process import free_udp_port


def _summary(samples_s: list[float]) -> dict[str, float]:
    return {"median_s": statistics.median(samples_s), "max_s": max(samples_s),
            "min_s": min(samples_s)}


def run(quick: bool) -> dict[str, Any]:
    """``fetch``: ``param fetch`` times [s] (quick: 5, else 30 fetches); ``set``: ``param set``
    to its ``AP: param ...`` line [s] (as many); with the parameter count and MAVProxy's
    version. Needs MAVProxy (requirements.lock)."""
    runs = 5 if quick else 30
    count = parameter_count()
    with tempfile.TemporaryDirectory() as tmp:
        service = ServiceProcess(Path(tmp), free_udp_port(), free_udp_port())
        service.start()
        service.up_line()
        gcs = MavProxy(service.gcs_port, Path(tmp))
        try:
            gcs.expect(rf"Received {count} parameters \(ftp\)")  # MAVProxy's own, at connect
            fetches = [gcs.fetch(count) for _ in range(runs)]
            sets = []
            for i in range(runs):
                value = 40.0 + (i % 10)
                gcs.command(f"param set BRK_K1 {value:g}")
                start_s = gcs.command_time_s
                gcs.expect(rf"AP: param BRK_K1 = {value:g}$")
                sets.append(gcs.line_time_s - start_s)
        finally:
            gcs.close()
            service.stop()
    return {"mavproxy": version("mavproxy"), "parameters": count, "runs": runs,
            "fetch": _summary(fetches), "set": _summary(sets)}
