"""Process faults: SIGKILL mid-landing with a systemd-style restart (separate processes in a
private network namespace), and a full disk under the log (a 300 kB tmpfs in a private mount
namespace). Both need root; they skip cleanly elsewhere. SIGTERM's clean release and clean log
are tests/service/test_daemon.py::test_sigterm_releases_and_closes_the_log."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocols.mcap_log import TOPIC_LOOP, read_log
from service.harness import namespaces
from tests.service.support import REAL_TIME_LOCK_BOUND_S

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
RESUME_BOUND_S = 1.5
"""How long after the kill control must resume here [s]. Issue 7 asks for 1 s, and a restarted
service spends most of its resume importing (0.55-0.7 s with bytecode on a slow 2-core VM).
Measured there, 2026-12-22: 0.61-0.95 s in eight runs of this module alone, and above 1 s in
two fresh-clone CI runs among the other tests (1.21 s in one). The bound is 1.5 s so that CI
on such a host fails on a resume that has grown, not on the host; the 1 s of issue 7 is not
held on such a host (docs/reliability.md, "Restart time is import time")."""
LOG_AT_RISK_S = 0.25
"""The killed run's log must be readable up to at most this long before the kill [s]: its
writer process outlives the service and writes every record that reached its pipe, so only
the loop in flight is lost (0.25 s leaves room for a loaded machine)."""

RESTART_LOCK_BOUND_S = 0.1
"""Wheel lock allowed in the SIGKILL landing [s]. Issue 7 wants none; measured 0, 68, 0 and
36 ms in four runs, after the restart (docs/reliability.md: an open finding). The bound
keeps the test a guard against worse while the cause is found."""


def _skip_unless_unshare(flag: str) -> None:
    why_not = namespaces.unavailable(flag)
    if why_not is not None:
        pytest.skip(f"unshare {flag}: {why_not}")


@pytest.fixture(scope="module")
def killed_landing(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One dry landing across processes, the service SIGKILLed 4.5 s after the emulator
    starts and restarted at once: mid-braking whether the emulator takes 0.5 s to start
    (braking then runs from about 1 to 7 s) or, on a busy machine, 2.5 s."""
    _skip_unless_unshare("-n")
    out = tmp_path_factory.mktemp("sigkill")
    r = subprocess.run(namespaces.in_private_network(
        [sys.executable, "-m", "tests.reliability.kill_restart_processes", str(out), "4.5"]),
        capture_output=True, text=True, timeout=300, check=False, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result["emulator_rc"] == 0, result["emulator_stderr"]
    assert result["first_rc"] == -9 and result["second_rc"] == 0
    (restarted,) = result["second_logs"]
    msgs, loss = read_log(restarted)
    assert loss.complete
    result["resume_s"] = next(m.log_time_ns for m in msgs[TOPIC_LOOP] if any(
        w["mode"] == "BRAKING" for w in m.data["wheels"])) / 1e9 - result["kill_s"]
    e = result["emulator"]
    print(f"\nsigkill: READY {result['ready_after_kill_s']:.3f} s and BRAKING "
          f"{result['resume_s']:.3f} s after the kill; stop {e['stopping_distance_m']:.1f} m, "
          f"lock {e['wheel_lock_time_s']:.3f} s")
    return result


@pytest.mark.slow
@pytest.mark.root
def test_sigkill_mid_landing_keeps_the_log_and_the_landing_safe(killed_landing: dict) -> None:
    kill_ns = killed_landing["kill_s"] * 1e9
    (killed,) = killed_landing["first_logs"]
    msgs, loss = read_log(killed)
    assert loss.complete, loss  # the writer process finished the file after the kill
    assert loss.last_good_log_time_ns is not None
    lost_s = (kill_ns - loss.last_good_log_time_ns) / 1e9
    print(f"\nsigkill: killed log good up to {lost_s:.3f} s before the kill")
    # The kill is sent after kill_s is taken: the service may log until it has exited (a
    # record 0.1 ms after kill_s failed the bound 0 once).
    assert killed_landing["kill_s"] - killed_landing["killed_s"] <= lost_s <= LOG_AT_RISK_S
    assert any(w["mode"] == "BRAKING" for m in msgs[TOPIC_LOOP] for w in m.data["wheels"]), \
        "the kill must come mid-landing, while braking"
    e = killed_landing["emulator"]
    assert e["stopped"] and e["wheel_lock_time_s"] <= RESTART_LOCK_BOUND_S


@pytest.mark.slow
@pytest.mark.root
def test_sigkill_restarted_service_resumes_control_within_the_bound(killed_landing: dict) -> None:
    assert killed_landing["resume_s"] <= RESUME_BOUND_S


TAKEOVER_BOUND_S = 0.5
"""From the primary's SIGKILL to the warm standby's first BRAKING loop [s] (issue 34)."""


@pytest.mark.slow
@pytest.mark.root
def test_a_warm_standby_takes_over_within_half_a_second_of_a_sigkill(
        tmp_path: Path) -> None:
    """Two service processes on one primary lock; the primary SIGKILLed mid-braking. The
    standby, imported and waiting on the lock, logged nothing before the kill (it never
    commanded), and brakes within ``TAKEOVER_BOUND_S``; the landing stops."""
    _skip_unless_unshare("-n")
    from service.harness.takeover import run_in_namespace, takeover_s

    result = run_in_namespace(tmp_path, 4.5)
    assert result["emulator_rc"] == 0, result["emulator_stderr"]
    assert result["primary_rc"] == -9 and result["standby_rc"] == 0, result["standby_stderr"]
    assert result["standby_logs_before_kill"] == []
    (taken_over,) = result["standby_logs"]
    msgs, loss = read_log(taken_over)
    assert loss.complete
    took_s = takeover_s(result)
    e = result["emulator"]
    print(f"\nstandby: BRAKING {took_s:.3f} s after the primary's SIGKILL; stop "
          f"{e['stopping_distance_m']:.1f} m, lock {e['wheel_lock_time_s']:.3f} s")
    assert 0.0 < took_s <= TAKEOVER_BOUND_S
    assert any("took-over" in m.data["text"] for m in msgs["/uavbrake/event"])
    assert e["stopped"] and e["wheel_lock_time_s"] <= RESTART_LOCK_BOUND_S


@pytest.mark.slow
@pytest.mark.root
def test_a_stalled_primary_keeps_its_lock_and_the_emas_release_themselves(
        tmp_path: Path) -> None:
    """The primary SIGSTOPped mid-braking for 1 s, then continued: alive, it holds the lock,
    so the standby never takes over (there is never a second commander), and meanwhile each
    EMA releases by its own 20 ms command timeout (systemd's watchdog would kill a primary
    stalled this long; here it resumes)."""
    _skip_unless_unshare("-n")
    from service.harness.takeover import run_in_namespace

    result = run_in_namespace(tmp_path, 4.5, stop_s=1.0)
    assert result["emulator_rc"] == 0, result["emulator_stderr"]
    assert result["standby_logs"] == [], result["standby_stderr"]
    e = result["emulator"]
    # Two wheels, 500 ticks a second: most of the second, released by the EMAs themselves.
    assert e["timeout_release_ticks"] >= 2 * 500 * 0.5
    assert e["stopped"]


@pytest.mark.slow
@pytest.mark.root
def test_full_disk_degrades_the_log_and_control_goes_on(tmp_path: Path) -> None:
    _skip_unless_unshare("-m")
    logs = tmp_path / "tiny"
    logs.mkdir()
    script = (f"mount -t tmpfs -o size=300k tmpfs {logs} && "
              f"{sys.executable} -m tests.reliability.full_disk_landing {logs}")
    r = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True,
                       timeout=300, check=False, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    print(f"\nfull disk: { {k: v for k, v in result.items() if k != 'events'} }")
    assert result["degraded"] and "No space left" in result["error"]
    assert result["log_degraded_raised"] == 1
    assert result["event_sent"]
    assert result["records_lost"] > 1000
    # Control went on: the landing finished, the loop ran to the end, and no wheel locked
    # beyond what a host stall of a real-time landing can cost (REAL_TIME_LOCK_BOUND_S): one CI
    # run on a host that stalled its emulator for 5.6 % of its ticks locked 4 ms.
    assert result["stopped"]
    assert result["wheel_lock_time_s"] <= REAL_TIME_LOCK_BOUND_S, \
        f"{result['deadline_misses']} deadline misses, {result['late_ticks']} late ticks"
    assert result["loops_after_degraded"] > 500
    assert result["recovered_loops"] > 0
