"""`uavbrake analyze` and `uavbrake replay` end to end: help that teaches, JSON, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from service.app.cli import build_parser, main
from tests.analysis.support import GOLDEN_LOG, GOLDEN_SIM_JSON


@pytest.mark.parametrize("command", ["analyze", "replay"])
def test_help_has_examples_json_and_out(command: str, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    with pytest.raises(SystemExit) as done:
        build_parser().parse_args([command, "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "examples:" in text and f"uavbrake {command} " in text
    assert "--json" in text and "--out DIR" in text


def test_analyze_json_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(GOLDEN_LOG), "--json", "--out", str(tmp_path)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["logs"][0]["metrics"]["stopped"] is True
    assert (tmp_path / "report.html").is_file() and (tmp_path / "summary.json").is_file()


def test_analyze_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(GOLDEN_LOG), "--quiet"]) == 0
    out = capsys.readouterr().out
    stop_m = json.loads(GOLDEN_SIM_JSON.read_text())["stopping_distance_m"]
    assert "stop distance [m]" in out and f"{stop_m:.2f}" in out and "complete" in out


def test_replay_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(GOLDEN_LOG), "--controller", "pid", "--set", "ki_n_per_m=20000",
                 "--json", "--out", str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["open_loop"]["reproduces_log"] is False
    assert result["open_loop"]["gains"]["ki_n_per_m"] == 20000.0
    assert (tmp_path / "replay_current.png").is_file()


@pytest.mark.parametrize(("argv", "message"), [
    (["analyze", "/nonexistent/x.mcap"], "no such file"),
    (["replay", str(GOLDEN_LOG), "--set", "ki_n_per_m"], "expected NAME=VALUE"),
    (["replay", str(GOLDEN_LOG), "--set", "bogus=1"], "has no gain"),
])
def test_errors_are_one_clear_line(argv: list[str], message: str,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0 and err.startswith("uavbrake ")


def test_not_an_mcap_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log at all")
    assert main(["analyze", str(bad)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
