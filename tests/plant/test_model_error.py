"""``[model_error]``: the plant takes value x factor, the controller's nominal model keeps the
value as written."""

from __future__ import annotations

from pathlib import Path

import pytest

from plant_emulator.scenario import SCENARIO_DIR, load_scenario, with_model_error
from plant_emulator.sim import nominal_model
from protocols.errors import ConfigError


def _write(tmp_path: Path, table: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'extends = "{SCENARIO_DIR / "dry.toml"}"\nname = "s"\n'
                    f"[model_error]\n{table}\n")
    return path


def test_each_factor_moves_the_plant_and_not_the_nominal_model(tmp_path: Path) -> None:
    dry = load_scenario("dry").plant
    sc = load_scenario(_write(tmp_path, "torque_per_force = 0.7\nwheel_inertia = 1.1\n"
                                        "torque_constant = 0.9\ndisc_stiffness = 1.1\n"
                                        "mass = 0.9\nwheel_radius = 1.03"))
    p, n = sc.plant, nominal_model(sc.nominal_plant)
    assert p.ema.torque_per_force_m == pytest.approx(0.7 * dry.ema.torque_per_force_m)
    assert p.wheel.inertia_kgm2 == pytest.approx(1.1 * dry.wheel.inertia_kgm2)
    assert p.ema.torque_constant_nmpa == pytest.approx(0.9 * dry.ema.torque_constant_nmpa)
    assert p.ema.disc_stiffness_npm == pytest.approx(1.1 * dry.ema.disc_stiffness_npm)
    assert p.aircraft.mass_kg == pytest.approx(0.9 * dry.aircraft.mass_kg)
    assert p.wheel.radius_m == pytest.approx(1.03 * dry.wheel.radius_m)
    assert n == nominal_model(dry)
    assert p.runway == dry.runway and p.sensors == dry.sensors


def test_without_the_table_the_controller_knows_the_plant() -> None:
    sc = load_scenario("dry")
    assert sc.nominal is None and sc.model_error == ()
    assert sc.nominal_plant is sc.plant


def test_bad_tables_are_refused_with_the_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="pad_friction"):
        load_scenario(_write(tmp_path, "pad_friction = 0.7"))
    with pytest.raises(ConfigError, match="mass"):
        load_scenario(_write(tmp_path, "mass = 0.0"))
    with pytest.raises(ConfigError, match="mass"):
        load_scenario(_write(tmp_path, 'mass = "heavy"'))


def test_with_model_error_multiplies_on_top_of_the_file_s_factors() -> None:
    sc = with_model_error(load_scenario("pad-friction-low"), {"torque_per_force": 2.0,
                                                              "mass": 1.0})
    assert dict(sc.model_error) == {"torque_per_force": pytest.approx(1.4)}
    nominal = load_scenario("dry").plant
    assert sc.plant.ema.torque_per_force_m == pytest.approx(1.4 * nominal.ema.torque_per_force_m)
    assert sc.nominal_plant == nominal


def test_shipped_model_error_scenarios() -> None:
    assert dict(load_scenario("pad-friction-low").model_error) == {"torque_per_force": 0.7}
    assert dict(load_scenario("pad-friction-high").model_error) == {"torque_per_force": 1.3}
    assert len(load_scenario("model-error").model_error) == 6
