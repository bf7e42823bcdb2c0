"""Campaigns on real Dask clusters: a LocalCluster, and `dask scheduler` + `dask worker`
processes on loopback; rows reproduced by their stored command; a killed worker; a killed
campaign resumed."""

from __future__ import annotations

import contextlib
import io
import json
import math
import shlex
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest

from service.app.cli import main
from service.campaign.run import run_campaign
from tests.campaign.support import (
    BIN,
    WALL_CLOCK,
    loopback_cluster,
    part_keys,
    rows,
    tiny_spec,
    wait_for_rows,
)

REPRODUCED_REL = 1e-9


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    """``configs/campaigns/quick.toml`` on a LocalCluster of 2 workers."""
    out = tmp_path_factory.mktemp("quick")
    result = run_campaign("quick", out, workers=2, progress=None)
    return out, result


@pytest.mark.slow
def test_quick_on_a_local_cluster_of_two_writes_every_row_and_the_report(
        quick: tuple[Path, Any]) -> None:
    out, result = quick
    table = rows(out / "results.parquet")
    keys = [(r["index"], r["case"]) for r in table]
    cases = ["adaptive-optimal auto", "pid fixed:0.1"]
    assert keys == [(i, c) for i in range(40) for c in cases]   # all, once, in order
    assert result.rows == 80 and result.ran == 80 and result.workers == 2
    assert len(part_keys(out)) == 80
    assert len({r["worker"] for r in table}) == 2                 # both workers ran landings
    for r in table:
        assert r["controller"] in ("adaptive-optimal", "pid") and r["stopped"]
        assert 0.5 < r["braking_efficiency"] <= 1.0
        assert (out / str(r["scenario_file"])).is_file()
        assert r["runway.surface"] in ("dry-asphalt", "wet-asphalt", "dry-concrete")
        assert 52.0 <= r["initial.speed_mps"] <= 68.0
        assert json.loads(str(r["plant"]))["headwind_mps"] == r["headwind_mps"]
    # Same draw and seed for both controllers of a landing.
    by_index = {(r["index"], r["case"]): r for r in table}
    assert all(by_index[(i, cases[0])]["seed"] == by_index[(i, cases[1])]["seed"] and
               by_index[(i, cases[0])]["aircraft.mass_kg"] ==
               by_index[(i, cases[1])]["aircraft.mass_kg"] for i in range(40))
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    assert "| adaptive-optimal auto | 40 | 40 |" in md
    assert html.count("data:image/png;base64,") == 3
    worst = min((r for r in table if r["case"] == cases[1]),
                key=lambda r: r["braking_efficiency"])
    assert str(worst["command"]) in md            # the worst landing with its command
    for name in ("stopping_distance_m.png", "braking_efficiency.png",
                 "efficiency_vs_parameters.png"):
        assert (out / "plots" / name).stat().st_size > 10_000


def _metrics_of(command: str) -> dict[str, Any]:
    argv = shlex.split(command)
    assert argv[:2] == ["uavbrake", "sim"]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv[1:]) == 0
    return dict(json.loads(out.getvalue()))


def _assert_same_metrics(row: dict[str, Any], metrics: dict[str, Any]) -> None:
    compared = 0
    for key, value in metrics.items():
        if key in WALL_CLOCK:
            continue
        stored = row[key]
        if isinstance(value, float):
            assert math.isclose(stored, value, rel_tol=REPRODUCED_REL, abs_tol=1e-12), key
        elif isinstance(value, dict):
            assert json.loads(stored) == value, key
        else:
            assert stored == value, key
        compared += 1
    assert compared >= 15


def test_a_finished_row_reaches_a_part_within_the_flush_interval(tmp_path: Path) -> None:
    """However long the next landing takes: the row is on disk, whole, within a second."""
    import time

    from service.campaign.run import FLUSH_INTERVAL_S, ResultStore

    with ResultStore(tmp_path) as store:
        store.add({"index": 0, "case": "a", "x": 1.5})
        deadline = time.monotonic() + 3 * FLUSH_INTERVAL_S
        while not store.parts() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert part_keys(tmp_path) == [(0, "a")]
        store.add({"index": 1, "case": "a", "x": 2.5})
    assert sorted(part_keys(tmp_path)) == [(0, "a"), (1, "a")]   # the exit writes the rest
    assert store.compact(["a"]) == (2, 0)


def test_a_worker_with_other_code_is_refused() -> None:
    from protocols.errors import ConfigError
    from service.campaign.run import check_workers, source_fingerprint

    mine = source_fingerprint()
    assert len(mine) == 16 and mine == source_fingerprint()
    check_workers(mine, {"tcp://127.0.0.1:1": mine, "tcp://127.0.0.1:2": mine})
    with pytest.raises(ConfigError, match=r"workers tcp://127.0.0.1:2 \(0123\) run another"):
        check_workers(mine, {"tcp://127.0.0.1:1": mine, "tcp://127.0.0.1:2": "0123"})


def test_a_small_campaign_on_one_local_worker(tmp_path: Path) -> None:
    """The quick tier's campaign: 3 landings, 2 cases, a LocalCluster of one worker."""
    spec = tiny_spec(tmp_path, 3, compare=(
        'controller = "pid"\nslip_reference = "fixed:0.1"',
        'controller = "bang-bang"\nslip_reference = "fixed:0.1"\nlabel = "bb"'))
    out = tmp_path / "out"
    stderr = io.StringIO()
    result = run_campaign(spec, out, workers=1, progress=stderr)
    assert result.rows == result.ran == 6 and result.workers == 1
    assert [(r["index"], r["case"]) for r in rows(out / "results.parquet")] == [
        (i, c) for i in range(3) for c in ("pid fixed:0.1", "bb")]
    assert "6/6 landings" in stderr.getvalue() and "landings/s" in stderr.getvalue()
    assert "| bb | 3 | 3 |" in (out / "report.md").read_text()
    # resumed when complete: nothing runs, no cluster starts, the same results
    again = run_campaign(spec, out, resume=True, progress=None)
    assert (again.ran, again.skipped, again.rows, again.workers) == (0, 6, 6, 0)


@pytest.mark.slow
def test_a_row_rerun_with_its_stored_command_gives_the_same_metrics(
        quick: tuple[Path, Any]) -> None:
    out, _ = quick
    table = rows(out / "results.parquet")
    worst = min(table, key=lambda r: r["braking_efficiency"])
    for row in (worst, table[1], table[-1]):
        _assert_same_metrics(row, _metrics_of(str(row["command"])))
    # and the command as a shell runs it, through the installed console script
    argv = shlex.split(str(table[0]["command"]))
    run = subprocess.run([str(BIN / "uavbrake"), *argv[1:], "--quiet"], capture_output=True,
                         text=True, timeout=120, check=True)
    _assert_same_metrics(table[0], json.loads(run.stdout))


def _comparable(table: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in table]


@pytest.mark.slow
def test_loopback_scheduler_and_workers_give_the_local_results(tmp_path: Path) -> None:
    spec = tiny_spec(tmp_path, 12, compare=(
        'controller = "pid"\nslip_reference = "fixed:0.1"',
        'controller = "adaptive-optimal"\nslip_reference = "auto"'))
    local = run_campaign(spec, tmp_path / "local", workers=2, progress=None, report=False)
    with loopback_cluster(2, tmp_path) as cluster:
        remote = run_campaign(spec, tmp_path / "remote", scheduler=cluster.address,
                              progress=None, report=False)
    assert local.rows == remote.rows == 24
    a, b = rows(tmp_path / "local" / "results.parquet"), rows(
        tmp_path / "remote" / "results.parquet")
    assert _comparable(a) == _comparable(b)
    assert {r["worker"] for r in b}.isdisjoint({r["worker"] for r in a})  # really elsewhere
    assert [r["scenario_file"] for r in a] == [r["scenario_file"] for r in b]


@pytest.mark.slow
def test_a_worker_killed_mid_campaign_loses_and_duplicates_no_row(tmp_path: Path) -> None:
    n = 240  # enough that the kill lands mid-campaign on a fast host too
    spec = tiny_spec(tmp_path, n)
    out = tmp_path / "out"
    with loopback_cluster(2, tmp_path) as cluster:
        campaign = subprocess.Popen(
            [str(BIN / "uavbrake"), "campaign", str(spec), "--out", str(out), "--scheduler",
             cluster.address, "--quiet", "--no-report"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            written = wait_for_rows(out, 5)
            victim = cluster.workers[0]
            victim.send_signal(signal.SIGKILL)
            victim.wait(10)
            stdout, stderr = campaign.communicate(timeout=300)
        finally:
            if campaign.poll() is None:
                campaign.kill()
                campaign.wait(10)
    assert campaign.returncode == 0, stderr[-3000:]
    assert written < n                     # the kill was mid-campaign
    keys = part_keys(out)
    assert len(keys) == len(set(keys)) == n
    table = rows(out / "results.parquet")
    assert [r["index"] for r in table] == list(range(n))
    workers = {str(r["worker"]).rsplit(":", 1)[1] for r in table}
    assert str(victim.pid) in workers and len(workers) == 2   # rows from both, before the kill
    assert f"{n} rows in results.parquet" in stdout


@pytest.mark.slow
def test_resume_after_a_killed_campaign_completes_it_without_redoing_rows(
        tmp_path: Path) -> None:
    # Enough landings that the client is killed mid-campaign on a fast host too (2 workers
    # land about 25 of these a second; the first rows are on disk after a second).
    n = 200
    spec = tiny_spec(tmp_path, n)
    out = tmp_path / "out"
    with loopback_cluster(2, tmp_path) as cluster:
        campaign = subprocess.Popen(
            [str(BIN / "uavbrake"), "campaign", str(spec), "--out", str(out), "--scheduler",
             cluster.address, "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            wait_for_rows(out, 5)
        finally:
            campaign.send_signal(signal.SIGKILL)   # the client dies; its rows in parts stay
            campaign.wait(10)
        before = part_keys(out)
        assert 5 <= len(before) < n and not (out / "results.parquet").exists()
        parts_before = {p.name: p.read_bytes() for p in (out / "results").glob("*.parquet")}
        # without --resume the folder is refused, not overwritten
        assert main(["campaign", str(spec), "--out", str(out), "--scheduler",
                     cluster.address, "--quiet"]) == 2
        result = run_campaign(spec, out, scheduler=cluster.address, resume=True,
                              progress=None)
    assert result.skipped == len(before) and result.ran == n - len(before)
    after = part_keys(out)
    assert len(after) == len(set(after)) == n and set(before) <= set(after)
    for name, data in parts_before.items():   # earlier parts untouched
        assert (out / "results" / name).read_bytes() == data
    assert [r["index"] for r in rows(out / "results.parquet")] == list(range(n))
    assert (out / "report.html").is_file()


@pytest.mark.slow
def test_the_campaign_bench_reports_per_core_and_scaling_figures(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--quick", "--json", "--only", "campaign"]) == 0
    out = json.loads(capsys.readouterr().out)["campaign"]
    per_core = out["per_core"]
    assert per_core["landings"] == 4 and per_core["simulated_s_per_landing"] > 5.0
    assert per_core["realtime_factor_per_core"] == pytest.approx(
        per_core["simulated_s_per_landing"] / per_core["task_cpu_s_median"])
    assert per_core["loop_us_per_tick"] > per_core["pid_loop_us_per_tick"] > 0.0
    assert [s["workers"] for s in out["scaling"]] == [1, 2]
    assert all(s["landings"] == 12 and s["noop_tasks_per_s"] > 0 for s in out["scaling"])
    fleet = out["fleet_sample"]
    assert fleet["rows"] == 6 and set(fleet["task_cpu_s_mean_by_case"]) == {
        "adaptive-optimal auto", "pid fixed:0.1"}


@pytest.mark.slow
def test_ctrl_c_stops_a_local_campaign_in_order(tmp_path: Path) -> None:
    """SIGINT to the whole process group, as a terminal sends it: exit 130, one line, no
    worker tracebacks, the finished rows kept once each, no process left behind."""
    import os

    n = 200  # enough that the interrupt lands mid-campaign on a fast host too
    spec = tiny_spec(tmp_path, n)
    out = tmp_path / "out"
    campaign = subprocess.Popen(
        [str(BIN / "uavbrake"), "campaign", str(spec), "--out", str(out), "--workers", "2",
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        wait_for_rows(out, 5)
        os.killpg(campaign.pid, signal.SIGINT)
        _, stderr = campaign.communicate(timeout=120)
    finally:
        if campaign.poll() is None:
            os.killpg(campaign.pid, signal.SIGKILL)
            campaign.wait(10)
    assert campaign.returncode == 130, stderr[-3000:]
    assert "uavbrake campaign: interrupted" in stderr and "Traceback" not in stderr
    keys = part_keys(out)
    assert 5 <= len(keys) == len(set(keys)) < n
    import time

    deadline = time.monotonic() + 20.0   # multiprocessing's helpers leave as their pipes close
    while time.monotonic() < deadline:
        try:
            os.killpg(campaign.pid, 0)
        except ProcessLookupError:
            break                        # the group is empty: every worker stopped
        time.sleep(0.2)
    else:
        os.killpg(campaign.pid, signal.SIGKILL)
        pytest.fail("processes of the campaign outlived it by 20 s")
