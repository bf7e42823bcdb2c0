"""The scenario's optional ``headwind_mps``: lift and drag on airspeed, the ideal stop in the
same wind, and still air (the default) exactly as before."""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_emulator.oracle import ideal_stop
from plant_emulator.params import GRAVITY_MPS2
from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario, scenario_path
from plant_emulator.sim import simulate
from protocols.errors import ConfigError
from service.core.controllers.base import SlipReference

FIXED = SlipReference.parse("fixed:0.1")


def _windy(tmp_path: Path, base: str, headwind: str) -> Path:
    path = tmp_path / f"{base}-wind.toml"
    path.write_text(f'extends = "{scenario_path(base)}"\nheadwind_mps = {headwind}\n')
    return path


def test_an_explicit_zero_wind_is_the_scenario_itself(tmp_path: Path) -> None:
    still = simulate(load_scenario("light"), "pid", FIXED, 3).metrics
    zero = simulate(load_scenario(_windy(tmp_path, "light", "0.0")), "pid", FIXED, 3).metrics
    for key in ("stopping_distance_m", "ideal_stopping_distance_m", "braking_efficiency",
                "control_energy_a2s", "slip_rms_error"):
        assert zero[key] == still[key], key   # bit for bit
    assert zero["plant"]["headwind_mps"] == 0.0


def test_drag_and_lift_act_on_airspeed(tmp_path: Path) -> None:
    windy = load_scenario(_windy(tmp_path, "light", "10.0")).plant
    plant = Plant(windy)
    a = windy.aircraft
    airspeed = windy.initial.speed_mps + 10.0
    plant.step([0.0] * plant.n_wheels, 1e-4)  # no brake: only drag and rolling decelerate
    drag = 0.5 * a.air_density_kgpm3 * a.wing_area_m2 * a.drag_coefficient * airspeed ** 2
    lift = 0.5 * a.air_density_kgpm3 * a.wing_area_m2 * a.lift_coefficient * airspeed ** 2
    unbraked = (a.mass_kg * GRAVITY_MPS2 - lift) * (1.0 - a.braked_load_fraction)
    tyres = sum(mu * plant.load_per_wheel_n for mu in plant.mu)
    expected = -(drag + a.rolling_resistance * unbraked + tyres) / a.mass_kg
    assert plant.accel_mps2 == pytest.approx(expected, rel=1e-9)


def test_a_tailwind_faster_than_the_aircraft_pushes(tmp_path: Path) -> None:
    a = load_scenario("light").plant.aircraft
    assert a.drag_n(-5.0) == -a.drag_n(5.0) < 0.0


@pytest.mark.parametrize("headwind", ["12.0", "-8.0"])
def test_in_wind_the_ideal_stop_stays_the_yardstick(tmp_path: Path, headwind: str) -> None:
    scenario = load_scenario(_windy(tmp_path, "light", headwind))
    m = simulate(scenario, "adaptive-optimal", None, 0).metrics
    still = simulate(load_scenario("light"), "adaptive-optimal", None, 0).metrics
    # The best controller comes close to the ideal stop in the same wind, never beyond it.
    assert m["stopped"] and 0.93 < m["braking_efficiency"] <= 1.0
    assert m["ideal_stopping_distance_m"] != still["ideal_stopping_distance_m"]
    no_wind = ideal_stop(load_scenario("light").plant, 0.5, 0.0, 50.0).distance_m
    assert ideal_stop(scenario.plant, 0.5, 0.0, 50.0).distance_m != no_wind


@pytest.mark.parametrize("value", ["nan", "inf", '"strong"'])
def test_a_bad_wind_is_a_clear_error(tmp_path: Path, value: str) -> None:
    with pytest.raises(ConfigError, match="headwind_mps"):
        load_scenario(_windy(tmp_path, "light", value))
