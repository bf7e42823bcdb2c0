"""The daemon against real transports on loopback: the emulator in the loop, a pymavlink
ground station, systemd's notify socket, signing keys and SIGTERM."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from protocols import mavlink_codec as mc
from protocols.errors import ConfigError
from protocols.mcap_log import TOPIC_EVENT, TOPIC_LOOP, read_log
from service.config import ServiceConfig, load_service_config, override
from service.daemon.signing import read_signing_key
from service.daemon.timing import LoopHealth
from service.harness.in_process import free_udp_port
from service.runtime.sdnotify import SdNotify
from service.runtime.transports import MavlinkLink
from tests.service.support import RunningService

ROOT = Path(__file__).resolve().parents[2]


def _gcs(cfg: ServiceConfig) -> mavutil.mavfile:
    port = cfg.mavlink.gcs_connection.rsplit(":", 1)[1]
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                      source_component=190)
    return conn


def _recv(conn: mavutil.mavfile, kind: str, timeout_s: float = 3.0,
          condition=lambda m: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and condition(m):
            return m
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # makes the service learn our address
    raise AssertionError(f"no {kind} within {timeout_s} s")


def test_ground_station_lists_sets_and_reads_back_a_parameter(
        running_service: RunningService) -> None:
    cfg = running_service.cfg
    gcs = _gcs(cfg)
    _recv(gcs, "HEARTBEAT", condition=lambda m: m.get_srcComponent() == cfg.mavlink.component_id)
    ids = running_service.service.params.ids
    gcs.mav.param_request_list_send(cfg.mavlink.system_id, cfg.mavlink.component_id)
    seen: dict[str, float] = {}
    deadline = time.monotonic() + 3.0
    while len(seen) < len(ids) and time.monotonic() < deadline:
        m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None:
            seen[m.param_id] = m.param_value
            assert m.param_count == len(ids)
    assert set(seen) == set(ids)
    pid = "BRK_K1"
    new = seen[pid] * 1.5
    gcs.mav.param_set_send(cfg.mavlink.system_id, cfg.mavlink.component_id, pid.encode(), new,
                           mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    reply = _recv(gcs, "PARAM_VALUE", condition=lambda m: m.param_id == pid)
    assert reply.param_value == pytest.approx(new, rel=1e-6)
    gcs.mav.param_request_read_send(cfg.mavlink.system_id, cfg.mavlink.component_id,
                                    pid.encode(), -1)
    assert _recv(gcs, "PARAM_VALUE", condition=lambda m: m.param_id == pid
                 ).param_value == pytest.approx(new, rel=1e-6)
    # Out of range: answered with the unchanged value, and a STATUSTEXT says why.
    gcs.mav.param_set_send(cfg.mavlink.system_id, cfg.mavlink.component_id, pid.encode(),
                           new * 1000, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    assert _recv(gcs, "PARAM_VALUE", condition=lambda m: m.param_id == pid
                 ).param_value == pytest.approx(new, rel=1e-6)
    refusal = _recv(gcs, "STATUSTEXT", condition=lambda m: m.text.startswith(pid))
    assert refusal.text == f"{pid} = {new * 1000:g} refused: max 1000"
    assert refusal.severity == mavutil.mavlink.MAV_SEVERITY_WARNING
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and not any(f"param {pid}" in ln
                                                  for ln in running_service.lines):
        time.sleep(0.05)
    gcs.close()
    running_service.stop()
    msgs, _ = read_log(running_service.service.log_paths[0])
    events = [m.data["text"] for m in msgs[TOPIC_EVENT]]
    assert any(t.startswith(f"param {pid} = ") for t in events)
    assert any(t.startswith(f"{pid} = ") and "refused" in t for t in events)
    assert running_service.service.pipeline.controllers[0].gains.k1_per_s == \
        pytest.approx(new, rel=1e-6)
    assert running_service.service.counters.param_rejects == 1


class _SlowPipeline:
    """The service's pipeline with ``delay_s`` of sleep before each step. A wrapper, not a
    patched method: the pipeline is a compiled class (mypyc), whose methods cannot be replaced
    on an instance."""

    def __init__(self, inner: Any, delay_s: float) -> None:
        self._inner = inner
        self._delay_s = delay_s

    def step(self, *args: Any, **kwargs: Any) -> Any:
        time.sleep(self._delay_s)
        return self._inner.step(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def _slow_down(rs: RunningService, delay_s: float) -> None:
    rs.service.control.pipeline = _SlowPipeline(rs.service.control.pipeline, delay_s)


def test_sd_notify_ready_then_watchdog_then_silence_when_stalled(
        service_config: ServiceConfig, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    sock_path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(2.0)
    monkeypatch.setenv("WATCHDOG_USEC", "200000")  # ping every 0.1 s
    # At 100 Hz a busy 2-core machine rarely makes a loop miss (a ping needs 10 loops without
    # one); the stall below (20 ms a step) misses every deadline.
    cfg = override(service_config, loop={"rate_hz": 100.0})
    rs = RunningService(cfg, tmp_path / "logs", notifier=SdNotify(sock_path))
    rs.start()
    try:
        assert b"READY=1" in sock.recv(256)
        pings = []
        t0 = time.monotonic()
        while len(pings) < 5:
            if b"WATCHDOG=1" in sock.recv(256):
                pings.append(time.monotonic())
        period = (pings[-1] - pings[0]) / 4
        assert 0.05 < period < 0.3, f"watchdog period {period} s"
        assert pings[-1] - t0 < 2.0
        # Stall the loop: every step now overruns its deadline.
        _slow_down(rs, 0.02)
        time.sleep(0.3)
        while True:  # drain what was sent before the stall took hold
            sock.settimeout(0.01)
            try:
                sock.recv(256)
            except TimeoutError:
                break
        sock.settimeout(0.6)
        with pytest.raises(TimeoutError):
            while True:
                if b"WATCHDOG=1" in sock.recv(256):
                    break
    finally:
        rs.stop()
        sock.close()
    assert rs.service.counters.deadline_misses > 5


def test_signing_key_file_must_be_private(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_text("ab" * 32)
    key.chmod(0o644)
    with pytest.raises(ConfigError, match="readable by group or others"):
        read_signing_key(str(key))
    key.chmod(0o600)
    assert read_signing_key(str(key)) == bytes.fromhex("ab" * 32)
    key.write_text("short")
    with pytest.raises(ConfigError, match="32 raw bytes or 64 hex"):
        read_signing_key(str(key))


def test_config_errors_are_clear_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    text = (ROOT / "configs/service.toml").read_text().replace("rate_hz = 500.0", "rate_hz = 5.0")
    bad.write_text(text)
    r = subprocess.run([sys.executable, "-m", "service.app.cli", "service", "--config", str(bad)],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2
    assert "rate_hz = 5: must lie in 50..2000" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "service.app.cli", "service", "--config",
                        str(tmp_path / "missing.toml")], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 2 and "cannot read config" in r.stderr


def test_command_validity_is_optional_and_only_what_the_frame_carries(tmp_path: Path) -> None:
    old = tmp_path / "old.toml"
    old.write_text("\n".join(line for line in (ROOT / "configs/service.toml").read_text()
                             .splitlines() if not line.startswith("command_validity_s")))
    assert load_service_config(old).can.command_validity_s == 0.0  # a file without the key
    assert load_service_config(None, ["can.command_validity_s=0.008"]
                               ).can.command_validity_s == 0.008
    for settings, message in (
            (["can.command_validity_s=0.005"], "[can] command_validity_s = 0.005: must be 0 "
                                               "(none) or one of 0.004, 0.008, 0.016"),
            (["can.command_validity_s=0.004", "loop.rate_hz=250"],
             "and at least two loop periods (8 ms)")):
        with pytest.raises(ConfigError) as info:
            load_service_config(None, settings)
        assert "service.toml [can] command_validity_s" in str(info.value)
        assert message in str(info.value)


def test_settings_override_the_file_and_are_checked_like_it() -> None:
    cfg = load_service_config(None, ["can.channel=can1", "loop.rate_hz=1000",
                                     "can.nodes=[2, 3]", 'controller.name="pid"'])
    assert (cfg.can.channel, cfg.loop.rate_hz, cfg.can.nodes) == ("can1", 1000.0, (2, 3))
    assert cfg.controller.name == "pid"
    for setting, message in (("can.chanel=x", "has no key 'chanel'; known: channel"),
                             ("loop.rate_hz=fast", "expected a float like the file's 500.0"),
                             ("loop.rate_hz=5", "rate_hz = 5: must lie in 50..2000"),
                             ("pipeline.cutoff_speed_mps=nan",
                              "[pipeline]: cutoff_speed_mps = nan must be finite and >= 0"),
                             ("pipeline.release_current_a=0.0",
                              "[pipeline]: release_current_a = 0.0 must be finite and < 0"),
                             ("pipeline.ground_speed_gain=1.5", "must be finite and in (0, 1]"),
                             ("model.wheel_radius_m=inf",
                              "[model]: wheel_radius_m = inf must be finite and > 0"),
                             ("model.wheel_radius_m=-0.3",
                              "[model]: wheel_radius_m = -0.3 must be finite and > 0"),
                             ("model.gear_efficiency=1.2",
                              "gear_efficiency = 1.2 must be finite and in (0, 1]"),
                             ("can.nodes=[0, 1.5]", "[can]: nodes = 1.5 is not an integer"),
                             ("wheels.x=1", "unknown table [wheels]"),
                             ("rate_hz", "expected SECTION.KEY=VALUE")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_service_config(None, [setting])
    r = subprocess.run([sys.executable, "-m", "service.app.cli", "service", "--set",
                        "loop.mlockall=maybe"], capture_output=True, text=True, timeout=60,
                       check=False)
    assert r.returncode == 2 and "expected a bool" in r.stderr and "Traceback" not in r.stderr


def test_sigterm_releases_and_closes_the_log(tmp_path: Path) -> None:
    port = free_udp_port()
    sock_path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(30.0)
    env = {**os.environ, "NOTIFY_SOCKET": sock_path}
    proc = subprocess.Popen([sys.executable, "-m", "service.app.cli", "service", "--set",
                             f"mavlink.connection=udpin:127.0.0.1:{port}", "--log-dir",
                             str(tmp_path / "logs")],
                            env=env, stderr=subprocess.PIPE, text=True)
    sent = threading.Event()

    def traffic() -> None:  # keeps the MAVLink receive thread busy until the service exits
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for _ in range(20_000):
                if proc.poll() is not None:
                    return
                tx.sendto(b"\x00", ("127.0.0.1", port))
                sent.set()
                time.sleep(0.0005)

    sender = threading.Thread(target=traffic, daemon=True)
    try:
        assert b"READY=1" in sock.recv(256)
        sender.start()
        assert sent.wait(5.0)
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
        sender.join(timeout=15.0)
    assert proc.returncode == 0, err
    assert "brakes released" in err
    (log,) = list((tmp_path / "logs").glob("*.mcap"))
    msgs, loss = read_log(log)
    assert loss.complete
    service_events = [m.data["text"] for m in msgs[TOPIC_EVENT]
                      if m.data["source"] == "service"]
    assert service_events[-1].startswith("uavbrake stopping: brakes released")
    assert len(msgs[TOPIC_LOOP]) > 50
    # Every thread's CPU time, read while it still ran (a receive thread that had already seen
    # the stop went missing, in 1 of 3 stops), and the log writer process's. On this virtual
    # bus the loop runs on the schedule, so can-rx reads the bus.
    (cpu,) = [m.data["text"] for m in msgs[TOPIC_EVENT] if m.data["source"] == "cpu"]
    assert set(dict(item.split("=") for item in cpu.split()[1:])) == {
        "control", "log_writer", "can-rx", "mavlink-rx-0"}, cpu


def test_log_rotates_past_max_file_bytes_and_every_file_is_complete(
        service_config: ServiceConfig, tmp_path: Path) -> None:
    from service.config import override

    cfg = override(service_config, log={"max_file_bytes": 20_000, "chunk_age_s": 0.1})
    rs = RunningService(cfg, tmp_path).start()
    deadline = time.monotonic() + 10.0
    while len(rs.service.log_paths) < 3 and time.monotonic() < deadline:
        time.sleep(0.1)
    rs.stop()
    time.sleep(0.5)  # the last rotated file is closed off the control thread
    paths = rs.service.log_paths
    assert len(paths) >= 3
    total = 0
    for path in paths:
        msgs, loss = read_log(path)
        assert loss.complete, path
        assert msgs["/uavbrake/run"], "every file starts with its run record"
        total += len(msgs[TOPIC_LOOP])
    assert total == rs.service.counters.loops


def test_a_log_that_cannot_be_opened_ends_the_receive_threads(
        service_config: ServiceConfig, tmp_path: Path) -> None:
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    rs = RunningService(service_config, not_a_dir)
    rs.service.start_io()
    with pytest.raises(OSError):
        rs.service.run(max_loops=1)
    for t in rs.service._threads:
        t.join(timeout=5.0)
        assert not t.is_alive(), t.name  # else they read links the caller is about to close
    rs.bus.shutdown()
    for link in rs.links:
        link.close()


def test_a_link_closed_under_its_receive_thread_reads_nothing() -> None:
    """At shutdown the links close after a 1 s join of the receive threads; a thread still in
    ``poll`` then must not die with a traceback (Bad file descriptor from select)."""
    link = MavlinkLink(f"udpin:127.0.0.1:{free_udp_port()}", mc.MavlinkEndpoint(1, 191))
    link.close()
    assert link.poll(0.01) == []


def test_loop_health_names_an_overrunning_second_and_its_end() -> None:
    health = LoopHealth(0.002)
    for _ in range(500):
        health.add(0.0005, False, 0)
    assert health.second() is None
    for _ in range(200):  # each loop 4 ms: it misses, and one tick is skipped before the next
        health.add(0.004, True, 1)
    text = health.second()
    assert text is not None and "400 of 400 ticks late or skipped" in text
    assert "mean compute 4.0 ms against the 2.0 ms period" in text
    for _ in range(500):
        health.add(0.0005, False, 0)
    assert health.second() == "control loop keeps its period again"
    assert health.second() is None  # an empty second (a stalled loop) says nothing new


def test_an_overrunning_loop_says_so(service_config: ServiceConfig, tmp_path: Path) -> None:
    rs = RunningService(service_config, tmp_path)
    _slow_down(rs, rs.service.period_s * 2.0)  # compute twice the period
    rs.start()
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not any(
                "control loop overrunning" in line for line in rs.lines):
            time.sleep(0.1)
    finally:
        rs.stop()
    assert any("control loop overrunning" in line for line in rs.lines), rs.lines[-5:]
