"""MAVLink signing on the service's links in real time: a ground station with the key lists and
sets parameters, one without gets none and is named as a signing mismatch on the gcs link
(reported only); the emulator's command line carries the service's key; and the main job,
signed, lands as the unsigned one does."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from protocols import mavlink_codec as mc
from protocols.generated import uavbrake as dialect
from protocols.mcap_log import TOPIC_EVENT, read_log
from service.config import ServiceConfig, override
from service.harness.processes import Buses, emulator_argv, service_signing_key_file
from service.harness.runner import run_demo
from tests.service.support import (
    REAL_TIME_LOCK_BOUND_S,
    RunningService,
    demo_late_and_ticks,
    land_in_real_time,
)

MISMATCH = mc.BrakeFault.MAVLINK_SIGNING_MISMATCH
UNSIGNED_TIMEOUT_S = 10.0
"""How long the unsigned ground station asks and listens at most [s]: until its link is named
(after 1 s) and it has read the fault bit; a loaded machine can take a few seconds longer."""


def _key_file(tmp_path: Path) -> Path:
    key = tmp_path / "signing.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    return key


def _ground_station(cfg: ServiceConfig, key: bytes | None) -> Any:
    port = cfg.mavlink.gcs_connection.rsplit(":", 1)[1]
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                      source_component=190)
    # A MAVLink 2 ground station that knows the dialect (mavutil's default is MAVLink 1's
    # "all", which has no BRAKE_STATUS and cannot sign).
    conn.mav = dialect.MAVLink(conn, srcSystem=255, srcComponent=190)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def test_a_signed_ground_station_lists_and_sets_parameters_and_an_unsigned_one_gets_none(
        service_config: ServiceConfig, tmp_path: Path) -> None:
    key_path = _key_file(tmp_path)
    cfg = override(service_config, mavlink={"signing_key_file": str(key_path)})
    sys_id, comp_id = cfg.mavlink.system_id, cfg.mavlink.component_id
    rs = RunningService(cfg, tmp_path / "logs").start()
    try:
        ids = rs.service.params.ids
        pid = ids[0]
        before = rs.service.params.gains
        unsigned = _ground_station(cfg, None)
        params: list[Any] = []
        status_faults: list[int] = []
        deadline = time.monotonic() + UNSIGNED_TIMEOUT_S

        def named() -> bool:
            return any(f"fault {MISMATCH.name} (gcs link" in ln for ln in rs.lines)

        while time.monotonic() < deadline and not (
                named() and status_faults and status_faults[-1] & MISMATCH):
            unsigned.mav.heartbeat_send(6, 8, 0, 0, 0)
            unsigned.mav.param_request_list_send(sys_id, comp_id)
            unsigned.mav.param_set_send(sys_id, comp_id, pid.encode(), 1.0,
                                        mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            m = unsigned.recv_match(type=["PARAM_VALUE", "BRAKE_STATUS"], blocking=True,
                                    timeout=0.05)
            if m is not None and m.get_type() == "PARAM_VALUE":
                params.append(m)
            elif m is not None:
                status_faults.append(m.faults)
        unsigned.close()
        assert params == []
        assert rs.service.params.gains == before and rs.service.counters.param_rejects == 0
        # Our messages are signed, not encrypted: it reads BRAKE_STATUS, with the fault bit.
        assert status_faults and status_faults[-1] & MISMATCH
        raised = [ln for ln in rs.lines if f"fault {MISMATCH.name} (gcs link" in ln]
        assert len(raised) == 1 and "reported only: braking is unaffected" in raised[0]
        assert not rs.service.inputs.arm_refused  # a ground station never keeps it from braking

        signed = _ground_station(cfg, key_path.read_bytes())
        seen: dict[str, float] = {}
        deadline = time.monotonic() + 5.0
        signed.mav.param_request_list_send(sys_id, comp_id)
        while len(seen) < len(ids) and time.monotonic() < deadline:
            m = signed.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None:
                seen[m.param_id] = m.param_value
        assert set(seen) == set(ids)
        new = seen[pid] * 1.5
        reply = None
        # As the parameter protocol has a ground station do: PARAM_SET again when no
        # PARAM_VALUE answers it (a datagram can be lost; one run in the full suite got none).
        for _attempt in range(3):
            signed.mav.param_set_send(sys_id, comp_id, pid.encode(), new,
                                      mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            deadline = time.monotonic() + 2.0
            while reply is None and time.monotonic() < deadline:
                m = signed.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                if m is not None and m.param_id == pid and m.param_value != seen[pid]:
                    reply = m
            if reply is not None:
                break
        assert reply is not None and reply.param_value == pytest.approx(new, rel=1e-6)
        assert signed.mav.signing.goodsig_count > len(ids)  # it checked our signatures
        signed.close()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not any(
                f"fault {MISMATCH.name} cleared (gcs link" in ln for ln in rs.lines):
            time.sleep(0.05)
        assert any(f"fault {MISMATCH.name} cleared (gcs link" in ln for ln in rs.lines)
    finally:
        rs.stop()
    (_ap, gcs) = (link.endpoint.counters for link in rs.links)
    assert gcs.unsigned_rejected > 0 and gcs.signed_accepted > 0


def test_the_emulator_command_line_signs_with_the_service_key(tmp_path: Path) -> None:
    key = _key_file(tmp_path)
    settings = [f"mavlink.signing_key_file={key}"]
    assert service_signing_key_file(settings) == str(key)
    assert service_signing_key_file([]) == ""
    buses = Buses(14550, "unix_dgram", str(tmp_path / "can"))
    argv = emulator_argv(buses, "dry", 500.0, signing_key_file=service_signing_key_file(settings))
    assert argv[argv.index("--signing-key-file") + 1] == str(key)
    assert "--signing-key-file" not in emulator_argv(buses, "dry", 500.0)


@pytest.mark.slow
def test_the_main_job_signed_lands_as_the_unsigned_one(tmp_path: Path) -> None:
    """``uavbrake demo --set mavlink.signing_key_file=KEY`` against ``uavbrake demo``: the
    service a process of its own, the emulator (the autopilot) signing with the same key. In
    real time on a shared machine each landing is within a few tenths of a percent of the
    lockstep one (docs/results.md), so 3 % between the two holds; a host stall can cost a
    short lock (``REAL_TIME_LOCK_BOUND_S``). Each landing is judged only once its emulator ran
    the plant in real time (``land_in_real_time``): one CI run's signed landing, whose emulator
    made up 292 of its 4046 ticks late, stopped 4.2 % beyond an unsigned one with 115 (that
    stall was a garbage collection of this process, now paused: ``collection_paused``)."""
    key = _key_file(tmp_path)
    quiet: Any = lambda _line: None  # noqa: E731
    unsigned = land_in_real_time(
        lambda attempt: run_demo("dry", None, 0, tmp_path / f"unsigned-{attempt}", None,
                                 progress=quiet), demo_late_and_ticks)
    signed = land_in_real_time(
        lambda attempt: run_demo("dry", None, 0, tmp_path / f"signed-{attempt}", None,
                                 progress=quiet, settings=[f"mavlink.signing_key_file={key}"]),
        demo_late_and_ticks)
    u, s = unsigned.emulator, signed.emulator
    print(f"\nsigned demo: {s.stopping_distance_m:.1f} m, unsigned {u.stopping_distance_m:.1f} "
          f"m, lockstep {signed.lockstep['stopping_distance_m']:.1f} m")
    assert signed.service["exit_status"] == 0 and unsigned.service["exit_status"] == 0
    assert s.stopped and u.stopped
    # The stop's distance, not its time: near the stop a host stall of the emulator's process
    # (44 late ticks in one CI run) moved the stopping time by 9.6 % and the distance by 1.3 %.
    assert abs(s.stopping_distance_m / u.stopping_distance_m - 1.0) < 0.03
    assert s.wheel_lock_time_s <= REAL_TIME_LOCK_BOUND_S
    stderr = (signed.out_dir / "service.stderr").read_text()
    assert MISMATCH.name not in stderr and "BRAKING" in stderr
    msgs, _ = read_log(signed.log_paths[0])
    (autopilot,) = [m.data["text"] for m in msgs[TOPIC_EVENT]
                    if m.data["source"] == f"mavlink udpin:127.0.0.1:{signed_port(signed)}"]
    counts = dict(item.split("=") for item in autopilot.split())
    assert int(counts["signed_accepted"]) == int(counts["accepted"]) > 1000
    assert int(counts["unsigned_rejected"]) == int(counts["bad_signature"]) == 0


def signed_port(demo: Any) -> str:
    """The port of the service's autopilot link in a demo's log (the ``mavlink ...`` event)."""
    msgs, _ = read_log(demo.log_paths[0])
    sources = [m.data["source"] for m in msgs[TOPIC_EVENT]
               if m.data["source"].startswith("mavlink udpin:") and
               m.data["source"] != f"mavlink {demo.gcs_connection}"]
    assert len(sources) == 1, sources
    return str(sources[0].rsplit(":", 1)[1])
