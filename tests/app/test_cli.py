"""The command line: JSON keys, readable errors with a non-zero exit, and help that teaches."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from service.app.cli import main

REQUIRED_KEYS = {"scenario", "controller", "stopping_distance_m", "stopping_time_s",
                 "ideal_stopping_distance_m", "braking_efficiency", "slip_rms_error",
                 "max_slip", "wheel_lock_time_s", "control_energy_a2s", "peak_current_a",
                 "controller_steps", "wall_time_s", "realtime_factor", "plant"}


def test_sim_json_has_every_key(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "paper", "--controller", "pid", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert set(m) >= REQUIRED_KEYS
    plant = m["plant"]
    assert {"mass_kg", "braked_wheels", "v0_mps", "load_per_braked_wheel_n", "runway"} <= set(
        plant)
    assert plant["runway"][0][0]["coefficients"][:3] == [1.2801, 23.99, 0.52]
    assert m["ideal_stopping_distance_m"] <= m["stopping_distance_m"]


def test_sim_summary_is_readable(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "light", "--slip-reference", "fixed:0.1"]) == 0
    out = capsys.readouterr().out
    assert "braking efficiency" in out and "stopped in" in out


@pytest.mark.parametrize(("argv", "message"), [
    (["sim", "--scenario", "moon"], "unknown scenario 'moon'"),
    (["sim", "--slip-reference", "fixed:abc"], "VALUE must be a number"),
    (["sim", "--slip-reference", "auto", "--controller", "pid"], "pid has no friction"),
    (["sim", "--set", "kq=1"], "has no gain(s) kq"),
    (["sim", "--set", "ki_n_per_m"], "expected NAME=VALUE"),
    (["sim", "--set", "forgetting_per_s=nan"], "gain forgetting_per_s=nan must be finite"),
    (["sim", "--set", "k1_per_s=-40"], "gain k1_per_s=-40.0 must be finite and >= 0"),
    (["sim", "--set", "filter_time_constant_s=0"], "filter_time_constant_s=0.0 must be finite "
                                                   "and > 0"),
    (["sim", "--controller", "bang-bang", "--slip-reference", "fixed:0.1", "--set",
      "actuator_lag_s=0"], "actuator_lag_s=0.0 must be finite and > 0"),
    (["bench", "--only", "warp"], "unknown benchmark"),
    (["emulator", "--can-interface", "virtual", "--command-timeout-s", "0"],
     "--command-timeout-s 0.0: must be finite and > 0"),
    (["emulator", "--can-interface", "virtual", "--command-timeout-s", "inf"],
     "--command-timeout-s inf: must be finite and > 0"),
])
def test_errors_are_one_clear_line_and_exit_2(argv: list[str], message: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err


def test_console_script_help_teaches() -> None:
    out = subprocess.run([sys.executable, "-m", "service.app.cli", "sim", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "examples:" in out and "--slip-reference" in out and "efficiency" in out


def test_sim_log_is_read_back_complete(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from protocols.mcap_log import TOPIC_LOOP, TOPIC_RUN, read_log

    log = tmp_path / "light.mcap"
    assert main(["sim", "--scenario", "light", "--controller", "pid", "--slip-reference",
                 "fixed:0.1", "--log", str(log), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    msgs, loss = read_log(log)
    assert loss.complete and loss.damaged_records == 0
    (run,) = msgs[TOPIC_RUN]
    assert run.data["plant"]["mass_kg"] == m["plant"]["mass_kg"]
    loops = msgs[TOPIC_LOOP]
    braking = sum(w["mode"] == "BRAKING" for r in loops for w in r.data["wheels"])
    assert braking == m["controller_steps"]
    assert loops[-1].data["truth"]["speed_mps"] <= 0.5


def test_the_service_command_imports_neither_the_emulator_nor_the_analysis() -> None:
    """A service that systemd restarts after a crash brakes again once its imports are done
    (within 1 s of a SIGKILL: ``tests/reliability/test_process_faults.py``), so ``uavbrake
    service`` imports only what the aircraft runs: not the emulator, the simulator, the
    analysis, the campaigns, the benchmarks, the harness or the lockstep reports."""
    code = ("import sys\n"
            "from service.app.cli import build_parser\n"
            "build_parser().parse_args(['service'])\n"
            "from service.app.service_main import run_service\n"
            "top = ('plant_emulator', 'service.analysis', 'service.campaign', 'service.bench',"
            " 'service.harness', 'service.lockstep')\n"
            "print(' '.join(sorted(m for m in sys.modules"
            " if any(m == t or m.startswith(t + '.') for t in top))))\n")
    out = subprocess.check_output([sys.executable, "-c", code], text=True)
    assert out.split() == [], out
