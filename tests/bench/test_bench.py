"""``uavbrake bench`` runs and prints one JSON object keyed by benchmark name (no timing is
asserted: figures live in the benchmark, not in tests)."""

from __future__ import annotations

import gc
import json

import pytest

from service.app.cli import main


def test_bench_quick_json_has_every_cheap_section(capsys: pytest.CaptureFixture[str]) -> None:
    sections = ["plant_realtime", "controller_step", "protocols"]
    argv = ["bench", "--quick", "--json"] + [a for s in sections for a in ("--only", s)]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"machine", "build", *sections}
    assert set(out["build"].values()) <= {"compiled", "pure"}  # which path made the figures
    assert out["plant_realtime"]["plant_step_us"]["median_us"] > 0
    assert out["controller_step"]["adaptive-optimal auto"]["median_us"] > 0


def test_the_analysis_bench_reports_its_throughput() -> None:
    from service.bench.analysis import run

    out = run(quick=True)
    assert out["records"] == 5000
    for path in ("chunk_index_1_process", "chunk_index_all_cpus", "read_log"):
        assert out[path]["mb_per_s"] > 0 and out[path]["records_per_s"] > 0
    assert out["hour_log_s"] > 0
    # The DataFlash log of a dry landing after a minute's flight: read, and its rollout is the
    # plant's (touchdown to the stop).
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate
    from service.core.metrics import find_stop

    dry = load_scenario("dry")
    tr = simulate(dry, "adaptive-optimal", dry.slip_reference, record_state=False).trace
    truth_m = find_stop(tr["t_s"], tr["speed_mps"], tr["position_m"], 0).position_m
    df = out["dataflash"]
    assert df["flight_s"] == 60.0 and df["file_mb"] > 1.0 and df["mb_per_s"] > 0
    assert df["rollout_distance_m"] == pytest.approx(truth_m, rel=0.002)


@pytest.mark.slow
def test_bench_demo_reports_each_landing_against_lockstep(
        capsys: pytest.CaptureFixture[str]) -> None:
    """With an injected stall of the service's control thread (30 ms, 15 periods), which its
    counters see as a loop started that late, at the instant the run reports."""
    assert main(["bench", "--quick", "--json", "--only", "demo", "--stall-ms", "30"]) == 0
    out = json.loads(capsys.readouterr().out)["demo"]
    assert out["mode"] == "processes" and len(out["runs"]) == 2 and out["stall_ms"] == 30.0
    for run in out["runs"]:
        assert run["stall_ms"] == 30.0 and run["stall_after_braking_began_s"] > 0.0
        assert run["max_lateness_us"] >= 20_000
        assert run["stop_ratio_to_lockstep"] == pytest.approx(
            run["stopping_distance_m"] / run["lockstep_stopping_distance_m"])
        assert run["loops"] > 1000 and 0.0 <= run["deadline_misses_pct"] <= 100.0
    assert isinstance(out["all_within_3pct_of_lockstep"], bool)


def test_the_stall_bench_lands_each_stall_with_and_without_the_re_entry() -> None:
    from service.bench.stall import run

    out = run(quick=True, scenarios=("dry",), landings=1)
    dry = out["scenarios"]["dry"]
    assert dry["stop_without_stall_m"] > 0.0 and len(dry["braking_s"]) == 2
    for key in ("reentry", "no_reentry", "reentry_validity_8ms"):
        (landing,) = dry[key]["landings"]
        assert 10.0 <= landing["stall_ms"] <= 60.0
        assert dry["braking_s"][0] <= landing["at_s"] <= dry["braking_s"][1]
        assert dry[key]["mean_stop_ratio"] == pytest.approx(
            landing["stop_m"] / dry["stop_without_stall_m"])
    assert dry["reentry"]["landings"][0]["at_s"] == dry["no_reentry"]["landings"][0]["at_s"]


def test_the_modes_bench_judges_each_mode_on_the_plant(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    assert main(["bench", "--quick", "--json", "--only", "modes"]) == 0
    out = json.loads(capsys.readouterr().out)["modes"]
    assert out["side"] == "lockstep" and "real_time" not in out  # --quick: no real time
    assert {(r["scenario"], r["brake_mode"]) for r in out["decel"]} == {
        (s, m) for s in ("dry", "wet") for m in ("decel:low", "decel:3", "decel:high")}
    for r in out["decel"]:
        target = {"decel:low": 1.7, "decel:3": 3.0, "decel:high": 4.5}[r["brake_mode"]]
        assert r["mean_deceleration_mps2"] == pytest.approx(target, abs=0.2)
    for r in out["beyond_the_surface"]:
        assert r["efficiency_below_max"] == pytest.approx(
            r["max_efficiency"] - r["braking_efficiency"])
    assert all(r["worst_force_rate_n_per_s"] > 0.0 for r in out["transitions"])
    slow = [r for r in out["rto"] if r["speed_mps"] < 30.0]
    assert slow and all(r["distance_vs_max"] > 0.3 for r in slow)


def test_the_floor_loop_counts_a_miss_when_its_work_ends_after_the_next_deadline() -> None:
    from service.bench.service import floor_loop

    fits = floor_loop(rate_hz=200.0, compute_us=100.0, fifo=0, loops=50)
    assert fits["loops"] == 50 and 0.0 <= fits["deadline_misses_pct"] <= 100.0
    assert fits["lateness_us"]["p50"] >= 0.0
    # Compute longer than the period: every loop's work ends after its next deadline.
    never = floor_loop(rate_hz=1000.0, compute_us=1500.0, fifo=0, loops=20)
    assert never["deadline_misses_pct"] == 100.0


def test_the_floor_loop_gives_the_garbage_collector_back() -> None:
    """It pauses collection while it runs and gives it back: called in the test process, it
    left collection off for the rest of the session."""
    from service.bench.service import floor_loop

    was_enabled = gc.isenabled()
    gc.enable()
    try:
        floor_loop(rate_hz=1000.0, compute_us=10.0, fifo=0, loops=5)
        assert gc.isenabled()
    finally:
        if not was_enabled:
            gc.disable()


def test_the_cpu_hog_stops_by_itself() -> None:
    from service.bench.service import CpuHog

    hog = CpuHog(limit_s=0.3)
    for proc in hog.procs:
        assert proc.wait(timeout=30) == 0


def test_status_to_command_counts_each_status_once_at_its_first_loop() -> None:
    from service.bench.service import status_to_command_us

    def loop(t_s: float, ages_s: tuple[float, float], command_us: float) -> dict:
        return {"t_s": t_s, "loop": {"command_us": command_us},
                "wheels": [{"ema_age_s": a} for a in ages_s]}

    loops = [loop(1.000, (0.0001, 0.0002), 50.0),
             # wheel 1 silent: the loop ran on the timeout, its status is the one above
             loop(1.003, (0.0001, 0.0032), 60.0),
             # a status that waited 5 ms in the socket (a stall) counts, with its wait
             loop(1.010, (0.005, 0.005), 70.0)]
    assert status_to_command_us(loops) == pytest.approx(
        [150.0, 250.0, 160.0, 5070.0, 5070.0])


@pytest.mark.slow
def test_the_surfaces_bench_lands_under_another_aircraft_on_request(
        capsys: pytest.CaptureFixture[str]) -> None:
    """``--surface-base light`` lands the same runways under `light`'s aircraft (3.5 t,
    50 m/s): the ideal stops are shorter than under `dry`'s (5 t, 60 m/s), so the efficiencies
    differ, and the JSON names the base. An unknown scenario is a clear error, before any
    landing."""
    from protocols.errors import ConfigError
    from service.bench.surfaces import run

    assert main(["bench", "--quick", "--json", "--only", "surfaces",
                 "--surface-base", "light"]) == 0
    light = json.loads(capsys.readouterr().out)["surfaces"]
    assert light["base_scenario"] == "light"
    dry = run(quick=True, count=2)
    assert dry["base_scenario"] == "dry"
    assert [s["adaptive-optimal"] for s in light["per_surface"][:2]] \
        != [s["adaptive-optimal"] for s in dry["per_surface"]]
    with pytest.raises(ConfigError):
        run(quick=True, count=1, base_scenario="no-such-aircraft")


@pytest.mark.slow
def test_the_surfaces_bench_draws_other_runways_on_request(
        capsys: pytest.CaptureFixture[str]) -> None:
    """``--surface-seed`` draws runways that the shipped draw (seed 14) does not hold, and the
    section reports each controller's summary on them, with every drawn surface inside the
    requirement's ranges."""
    from plant_emulator.surfaces import draw_surfaces
    from service.bench.surfaces import CASES, QUICK_COUNT, SURFACE_SEED

    assert main(["bench", "--quick", "--json", "--only", "surfaces", "--surface-seed", "3"]) == 0
    out = json.loads(capsys.readouterr().out)["surfaces"]
    assert out["seed"] == 3 and out["surfaces"] == QUICK_COUNT
    shipped = {s.coefficients[:3] for s in draw_surfaces(QUICK_COUNT, SURFACE_SEED)}
    drawn = [(s["c1"], s["c2"], s["c3"]) for s in out["per_surface"]]
    assert not shipped & set(drawn)
    for s in out["per_surface"]:
        assert 0.03 <= s["peak_slip"] <= 0.45 and 0.05 <= s["peak_mu"] <= 1.4
        assert 0.4 <= s["falloff_ratio"] <= 0.95
    for key, _, _ in CASES:
        summary = out[key]
        assert summary["landings"] == QUICK_COUNT
        assert summary["efficiency_min"] <= summary["efficiency_p5"] \
            <= summary["efficiency_median"] <= 1.0


def test_the_surfaces_bench_lands_each_family_beside_its_true_optimum() -> None:
    """``--surface-family all``: a block per family, each surface landed by every case; the
    estimating controllers are compared with the fixed true optimum's locks and their last
    estimate with the true optimum, by table shape."""
    from plant_emulator.surfaces import SURFACE_FAMILIES, draw_surfaces
    from service.bench.surfaces import CASES, ESTIMATING, run, summary

    out = run(quick=True, count=2, family="all")
    table = summary(out)                       # what the terminal shows without --json
    assert len(table) == len(SURFACE_FAMILIES) * (len(CASES) + 3)
    assert [line.split(":")[0].strip() for line in table[::len(CASES) + 3]] == \
        list(SURFACE_FAMILIES)
    assert out["family"] == "all" and set(out) == {"family", *SURFACE_FAMILIES}
    for family in SURFACE_FAMILIES:
        block = out[family]
        drawn = draw_surfaces(2, block["seed"], family)
        assert [s["true_optimal_slip"] for s in block["per_surface"]] == \
            [s.peak_slip for s in drawn]
        for key, _, _ in CASES:
            assert block[key]["landings"] == 2
        for key in ESTIMATING:
            summary = block[key]
            assert 0 <= summary["locks_where_true_optimum_has_none"] \
                <= summary["locks_beyond_true_optimum"] <= 2
            shares = summary["optimal_slip_within_tolerance"]
            assert sum(v["surfaces"] for v in shares.values()) == 2
            assert {s.shape for s in drawn} == set(shares)
            for row in block["per_surface"]:
                assert 0.0 < row[f"{key}_final_optimal_slip"] < 1.0
    assert sum(v["surfaces"] for v in out["table"]["by_shape"].values()) == 2


@pytest.mark.slow
def test_the_ground_station_bench_times_mavproxys_fetch_and_set(
        capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("MAVProxy.mavproxy", reason="MAVProxy is not installed "
                        "(requirements.lock)")
    assert main(["bench", "--quick", "--json", "--only", "ground-station"]) == 0
    out = json.loads(capsys.readouterr().out)["ground-station"]
    assert out["parameters"] > 0 and out["runs"] == 5
    for figure in ("fetch", "set"):
        assert 0 < out[figure]["min_s"] <= out[figure]["median_s"] <= out[figure]["max_s"]
