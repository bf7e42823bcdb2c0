"""The Magic Formula and the measured-curve (table) laws: their values, slopes and peaks against
independent references (SciPy's PCHIP, a dense grid, a numerical derivative), the checks that
refuse a bad law with the patch and the point named, and a landing on each against the fixed
true optimum."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from plant_emulator.friction import MAGIC_FORMULA_SURFACES, MagicFormula, Table, make_law
from plant_emulator.scenario import load_scenario
from plant_emulator.sim import simulate
from plant_emulator.surfaces import runway_optimal_slip
from protocols.errors import ConfigError
from service.core.controllers.base import SlipReference

ROOT = Path(__file__).resolve().parents[2]
TYRES = ROOT / "configs" / "tyres"
SLIPS = np.linspace(0.0, 1.0, 2001)
FLAT_TOP = ([0.0, 0.02, 0.05, 0.08, 0.12, 0.25, 0.4, 0.6, 1.0],
            [0.0, 0.30, 0.58, 0.72, 0.80, 0.80, 0.72, 0.62, 0.55])
SECOND_MAXIMUM = ([0.0, 0.03, 0.06, 0.1, 0.2, 0.35, 0.6, 1.0],
                  [0.0, 0.40, 0.62, 0.55, 0.70, 0.66, 0.50, 0.45])


@pytest.mark.parametrize("points", [FLAT_TOP, SECOND_MAXIMUM])
def test_a_table_is_scipys_pchip_and_its_slope_the_derivative(
        points: tuple[list[float], list[float]]) -> None:
    slip, mu = points
    law = Table(*slip, *mu, 0.0)
    reference = PchipInterpolator(slip, mu)
    slope = reference.derivative()
    for s in SLIPS[:-1]:
        value, d = law.mu_and_slope(float(s), 0.0)
        assert value == pytest.approx(float(reference(s)), abs=1e-12)
        assert d == pytest.approx(float(slope(s)), abs=1e-9)
    # Shape-preserving: between two points the curve stays within their values.
    for k in range(len(slip) - 1):
        inside = [law.mu_and_slope(float(s), 0.0)[0]
                  for s in np.linspace(slip[k], slip[k + 1], 50)]
        assert min(mu[k], mu[k + 1]) - 1e-12 <= min(inside)
        assert max(inside) <= max(mu[k], mu[k + 1]) + 1e-12


def test_a_table_holds_its_last_friction_beyond_its_last_point_and_is_odd_in_slip() -> None:
    law = Table(0.0, 0.05, 0.1, 0.5, 0.0, 0.5, 0.7, 0.6, 0.0)
    assert law.mu_and_slope(0.8, 0.0) == (0.6, 0.0)
    mu, slope = law.mu_and_slope(0.07, 0.0)
    assert law.mu_and_slope(-0.07, 0.0) == (-mu, slope)


def test_the_peak_of_a_table_is_its_global_maximum_not_the_first_one() -> None:
    slip, mu = SECOND_MAXIMUM
    law = Table(*slip, *mu, 0.0)
    best = max(SLIPS, key=lambda s: law.mu_and_slope(float(s), 0.0)[0])
    peak_slip, peak_mu = law.peak(0.0)
    assert peak_slip == pytest.approx(float(best), abs=1e-3) and peak_slip > 0.1
    assert peak_mu == pytest.approx(0.70, abs=1e-9)


@pytest.mark.parametrize("name", sorted(MAGIC_FORMULA_SURFACES))
def test_each_magic_formula_surface_peaks_at_d_where_the_grid_does(name: str) -> None:
    b, c, d, e = MAGIC_FORMULA_SURFACES[name]
    law = MagicFormula(b, c, d, e)
    values = [law.mu_and_slope(float(s), 0.0)[0] for s in SLIPS]
    assert min(values) >= 0.0
    slip, mu = law.peak(0.0)
    assert slip == pytest.approx(float(SLIPS[int(np.argmax(values))]), abs=1e-3)
    assert mu == pytest.approx(d, rel=1e-9)  # the sine reaches 1 at the peak when C > 1


def test_the_magic_formula_slope_is_its_derivative_with_the_speed_term() -> None:
    law = MagicFormula(10.0, 1.9, 1.0, 0.97, 0.03)
    h = 1e-6
    for s in (0.01, 0.1, 0.18, 0.5, 0.9):
        numeric = (law.mu_and_slope(s + h, 40.0)[0] - law.mu_and_slope(s - h, 40.0)[0]) / (2 * h)
        assert law.mu_and_slope(s, 40.0)[1] == pytest.approx(numeric, rel=1e-6)
    assert law.mu_and_slope(0.1, 40.0)[0] == pytest.approx(
        law.mu_and_slope(0.1, 0.0)[0] * math.exp(-0.03 * 0.1 * 40.0))
    assert law.peak(40.0)[0] < law.peak(0.0)[0]  # the speed term moves the peak down


@pytest.mark.parametrize(("coefficients", "message"), [
    ((12.0, 2.3, 0.82, 1.0), "1 < C <= 2"),       # MathWorks' wet tarmac: negative past 0.4
    ((0.0, 1.9, 1.0, 0.97), "B > 0"),
    ((10.0, 1.0, 1.0, 0.97), "1 < C <= 2"),
    ((10.0, 1.9, -1.0, 0.97), "D > 0"),
    ((10.0, 1.9, 1.0, 1.5), "E <= 1"),
])
def test_a_magic_formula_outside_its_bounds_is_refused(coefficients: tuple[float, ...],
                                                       message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("<", ".").replace(">", ".")):
        make_law("magic-formula", (*coefficients, 0.0))


def _patch_error(tmp_path: Path, patch: str) -> str:
    path = tmp_path / "s.toml"
    surface = "" if "surface =" in patch else 'surface = "mine"\n'
    path.write_text(f'extends = "{ROOT}/configs/scenarios/_common.toml"\n[[runway]]\n'
                    f'start_m = 0.0\n{surface}{patch}')
    with pytest.raises(ConfigError) as e:
        load_scenario(path)
    return str(e.value)


@pytest.mark.parametrize(("patch", "message"), [
    ('model = "table"\nslip = [0, 0.1, 0.05, 0.5]\nmu = [0, 0.5, 0.6, 0.5]\n',
     "point 3: slip 0.05 does not increase"),
    ('model = "table"\nslip = [0, 0.05, 0.1, 0.5]\nmu = [0, 0.5, -0.1, 0.5]\n',
     "point 3: friction -0.1 at slip 0.1 is negative"),
    ('model = "table"\nslip = [0, 0.05, 0.5]\nmu = [0, 0.5, 0.5]\n', "at least 4 points"),
    ('model = "table"\nslip = [0.01, 0.05, 0.1, 0.5]\nmu = [0, 0.5, 0.6, 0.5]\n',
     "starts at slip 0 with friction 0"),
    ('model = "table"\nslip = [0, 0.001, 0.1, 0.5]\nmu = [0, 0.5, 0.6, 0.5]\n',
     "point 2: the first segment rises at 500"),
    ('model = "table"\nslip = [0, 0.05, 0.1, 0.5]\n', "missing 'mu'"),
    ('model = "table"\nfile = "absent.csv"\n', "absent.csv"),
    ('model = "magic-formula"\ncoefficients = [12, 2.3, 0.82, 1]\n', "1 < C <= 2"),
    ('model = "magic-formula"\nsurface = "lava"\n', "unknown surface"),
])
def test_a_bad_patch_is_refused_naming_the_patch_and_the_point(
        tmp_path: Path, patch: str, message: str) -> None:
    text = _patch_error(tmp_path, patch)
    assert "[[runway]] #" in text and message in text, text


def test_a_table_file_is_read_relative_to_the_scenario_file(tmp_path: Path) -> None:
    (tmp_path / "curves").mkdir()
    (tmp_path / "curves" / "c.csv").write_text("slip,mu\n0,0\n0.05,0.5\n0.1,0.6\n1,0.4\n")
    path = tmp_path / "s.toml"
    path.write_text(f'extends = "{ROOT}/configs/scenarios/_common.toml"\n[[runway]]\n'
                    f'start_m = 0.0\nsurface = "c"\nmodel = "table"\nfile = "curves/c.csv"\n')
    (patch,) = load_scenario(path).plant.runway.patches_by_wheel[0]
    law = make_law(patch.model, patch.coefficients)
    assert law.peak(0.0) == pytest.approx((0.1, 0.6), abs=1e-6)


@pytest.mark.parametrize("name", ["dry-tarmac-magic-formula", "concrete-flat-top-table"])
def test_a_tyre_scenario_brakes_within_0_02_of_its_fixed_true_optimum(name: str) -> None:
    scenario = load_scenario(TYRES / f"{name}.toml")
    auto = simulate(scenario, record_state=False).metrics
    optimum = simulate(scenario, "adaptive-optimal",
                       SlipReference("fixed", runway_optimal_slip(scenario.plant)),
                       record_state=False).metrics
    print(f"\n{name}: auto {auto['braking_efficiency']:.4f}, true optimum "
          f"{optimum['braking_efficiency']:.4f}")
    assert auto["wheel_lock_time_s"] == 0.0 and auto["stopped"]
    assert auto["braking_efficiency"] >= optimum["braking_efficiency"] - 0.02
