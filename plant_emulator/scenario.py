"""Scenario files: ``configs/scenarios/NAME.toml``, each optionally ``extends`` another.

A scenario sets every plant parameter (the dataclasses in ``params.py`` have no defaults), the
runway as patches along distance, the controller rate and the default slip reference.

``[[runway]]`` entries: ``start_m``, ``surface`` (a row of the law's surface table, or any name if
the law's parameters are given), optional ``model`` (``burckhardt``, the default;
``magic-formula``; ``table``: docs/plant.md section 1), the law's parameters (``coefficients =
[c1, c2, c3]`` or ``[B, C, D, E]``; a table's ``slip`` and ``mu`` lists or its ``file``, relative
to the scenario file), optional ``c4`` [s/m] (speed dependence), optional ``wheels = [0, 1]``
(default: every braked wheel; this is how a mu-split is written). An extending file's
``runway`` replaces the base's; tables merge.

``headwind_mps`` (optional, top level): steady wind along the runway [m/s], negative a tailwind
(``PlantParams.headwind_mps``; default 0, still air).

``[model_error]`` (optional): factors by which the plant differs from what the controller is
told, one key per nominal parameter (``MODEL_ERROR_KEYS``), each optional with factor 1. The
plant (``Scenario.plant``) takes the value times the factor; the controller's nominal model
(``Scenario.nominal``) keeps the value as written.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from plant_emulator.friction import MAGIC_FORMULA_SURFACES, SURFACES, make_law
from plant_emulator.params import (
    AircraftParams,
    DisturbanceParams,
    EmaParams,
    FrictionPatch,
    InitialConditions,
    PlantParams,
    Runway,
    SensorParams,
    WheelParams,
)
from protocols.errors import ConfigError
from service.core.brake_modes import MAX_MODE, BrakeMode, ModeConfig
from service.core.controllers.base import SlipReference
from service.core.resources import config_file
from service.core.typed_toml import (
    Bound,
    bound_of,
    build,
    check_number_range,
    read_toml,
    table,
    typed_value,
)

SCENARIO_DIR = config_file("scenarios")
T = TypeVar("T")

MODEL_ERROR_KEYS: dict[str, tuple[str, str]] = {
    "torque_per_force": ("ema", "torque_per_force_m"),
    "wheel_inertia": ("wheel", "inertia_kgm2"),
    "torque_constant": ("ema", "torque_constant_nmpa"),
    "disc_stiffness": ("ema", "disc_stiffness_npm"),
    "mass": ("aircraft", "mass_kg"),
    "wheel_radius": ("wheel", "radius_m"),
}
"""``[model_error]`` key -> (plant table, parameter) it multiplies."""


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    plant: PlantParams
    controller_rate_hz: float
    """Control-loop rate [Hz]; must divide the plant rate."""
    slip_reference: SlipReference
    """The scenario's default slip reference (``--slip-reference`` overrides it)."""
    max_time_s: float
    """The simulation gives up after this long [s] (the stop was not reached)."""
    nominal: PlantParams | None = None
    """What the controller is told of the plant, where it differs from ``plant`` (the
    ``[model_error]`` table); None: the plant itself."""
    model_error: tuple[tuple[str, float], ...] = ()
    """The ``[model_error]`` factors other than 1, as (key, factor)."""
    brake_mode: BrakeMode = MAX_MODE
    """The brake mode from the brake onset (optional key ``brake_mode``, as ``uavbrake sim
    --brake-mode`` takes it; ``max`` without it)."""
    runway_axis: ModeConfig = ModeConfig()
    """Where the runway lies on the globe (optional keys ``threshold_lat_deg``,
    ``threshold_lon_deg``, ``runway_heading_deg``; none without them): the emulator's
    GLOBAL_POSITION_INT carries the position along it (0, 0 without it), and the service in the
    harness is configured with it."""

    @property
    def nominal_plant(self) -> PlantParams:
        """The plant parameters the controller's nominal model is built from."""
        return self.plant if self.nominal is None else self.nominal


def available() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml") if not p.stem.startswith("_"))


def _read(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    if path in seen:
        raise ConfigError(f"scenario {path}: 'extends' loops back on itself")
    data = read_toml(path, "scenario")
    for patch in data.get("runway", []):
        # A table's file is relative to the scenario file that names it.
        if isinstance(patch, dict) and isinstance(patch.get("file"), str):
            patch["file"] = str(path.parent / patch["file"])
    base_name = data.pop("extends", None)
    if base_name is None:
        return data
    base = _read(path.parent / base_name, (*seen, path))
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return base


def _build(cls: type[T], values: dict[str, Any], where: str) -> T:
    """The table ``values`` as ``cls``: every numeric parameter finite and >= 0, > 0 if
    ``cls.POSITIVE`` names it and <= 1 if ``cls.FRACTIONS`` does (a negative mass or a NaN
    inertia raised a traceback, a negative GNSS rate hung the simulator)."""
    positive, fractions = getattr(cls, "POSITIVE", ()), getattr(cls, "FRACTIONS", ())
    bounds: dict[str, Bound | None] = {name: bound_of(name, positive, fractions)
                                       for name in (*positive, *fractions)}
    for name in getattr(cls, "ANY_SIGN", ()):
        if name in values and not math.isfinite(
                float(typed_value(float, values[name], f"{where}: {name} = ", None))):
            raise ConfigError(f"{where}: {name} = {values[name]!r} must be finite")
        bounds[name] = None
    return build(cls, values, where, bounds)


def _runway(entries: list[dict[str, Any]], n_wheels: int, where: str) -> Runway:
    if not entries:
        raise ConfigError(f"{where}: at least one [[runway]] patch is needed")
    per_wheel: list[list[FrictionPatch]] = [[] for _ in range(n_wheels)]
    for k, entry in enumerate(entries):
        e = dict(entry)
        here = f"{where} [[runway]] #{k + 1}"
        try:
            start = float(e.pop("start_m"))
            surface = str(e.pop("surface"))
        except KeyError as missing:
            raise ConfigError(f"{here}: missing {missing}") from None
        c4 = float(e.pop("c4", 0.0))
        wheels = e.pop("wheels", list(range(n_wheels)))
        model = str(e.pop("model", "burckhardt"))
        try:
            coefficients = _law_coefficients(model, surface, e)
        except ConfigError as err:
            raise ConfigError(f"{here}: {err}") from None
        if e:
            raise ConfigError(f"{here}: unknown key(s) {sorted(e)}")
        if any(not isinstance(w, int) or not 0 <= w < n_wheels for w in wheels):
            raise ConfigError(f"{here}: wheels must be indices in 0..{n_wheels - 1}")
        check_number_range(f"{here}: start_m = ", start)
        patch = FrictionPatch(start, surface, model, (*map(float, coefficients), c4))
        try:
            make_law(model, patch.coefficients)   # the law's own checks, at load time
        except ConfigError as e:
            raise ConfigError(f"{here}: {e}") from None
        for w in wheels:
            per_wheel[w].append(patch)
    for w, patches in enumerate(per_wheel):
        if not patches or min(p.start_m for p in patches) > 0.0:
            raise ConfigError(f"{where}: wheel {w} has no runway patch starting at 0 m")
    return Runway(tuple(tuple(sorted(p, key=lambda q: q.start_m)) for p in per_wheel))


def _law_coefficients(model: str, surface: str, entry: dict[str, Any]) -> tuple[float, ...]:
    """The law's coefficients from a runway patch (its keys are popped from ``entry``), the
    speed term ``c4`` not yet appended: Burckhardt's and the Magic Formula's ``coefficients``
    or the named ``surface`` of the law's table; a table's ``slip`` and ``mu``, or its
    ``file`` (CSV, one ``slip,mu`` pair a line, a header line allowed)."""
    coefficients = entry.pop("coefficients", None)
    if model == "table":
        if coefficients is not None:
            raise ConfigError("a table takes slip = [...] and mu = [...], or file = "
                              "\"curve.csv\", not coefficients")
        file = entry.pop("file", None)
        if file is not None:
            if "slip" in entry or "mu" in entry:
                raise ConfigError("a table takes file, or slip and mu, not both")
            slip, mu = read_friction_csv(Path(file))
        else:
            try:
                slip, mu = entry.pop("slip"), entry.pop("mu")
            except KeyError as missing:
                raise ConfigError(f"a table needs slip = [...] and mu = [...], or file; "
                                  f"missing {missing}") from None
        try:
            return (*map(float, slip), *map(float, mu))
        except (TypeError, ValueError):
            raise ConfigError("a table's slip and mu are lists of numbers") from None
    if coefficients is None:
        table = MAGIC_FORMULA_SURFACES if model == "magic-formula" else SURFACES
        if surface not in table:
            raise ConfigError(f"unknown surface {surface!r} for the {model} law; known: "
                              f"{', '.join(table)} (or give coefficients)")
        coefficients = table[surface]
    return tuple(map(float, coefficients))


def read_friction_csv(path: Path) -> tuple[list[float], list[float]]:
    """A measured friction curve from ``path``: ``slip,mu`` a line; a first line that is not
    numbers is a header."""
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise ConfigError(f"friction table {path}: {e.strerror or e}") from None
    slip: list[float] = []
    mu: list[float] = []
    for n, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        try:
            if len(cells) != 2:
                raise ValueError
            s, m = float(cells[0]), float(cells[1])
        except ValueError:
            if not slip and n == 1:
                continue   # a header
            raise ConfigError(f"friction table {path} line {n}: expected slip,mu; got "
                              f"{line!r}") from None
        slip.append(s)
        mu.append(m)
    return slip, mu


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a scenario given by name (``configs/scenarios/NAME.toml``) or by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ConfigError(f"unknown scenario {name_or_path!r}; available: "
                              f"{', '.join(available())} (or give a path to a .toml file)")
    return path


def read_scenario_table(name_or_path: str | Path) -> dict[str, Any]:
    """The scenario's TOML as one table, its ``extends`` chain merged in: written back as a
    file without ``extends``, it loads as the same scenario."""
    return _read(scenario_path(name_or_path))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by name (``configs/scenarios/NAME.toml``) or by path."""
    path = scenario_path(name_or_path)
    return scenario_from_table(_read(path), f"scenario {path.name}", path.stem)


def scenario_from_table(data: dict[str, Any], where: str, default_name: str) -> Scenario:
    """The scenario of a merged table (``read_scenario_table``); ``where`` names it in errors,
    ``default_name`` is its name when the table has no ``name``."""
    initial = dict(table(data, "initial", where))
    if initial.get("wheel_slip") == "rest":
        initial["wheel_slip"] = None

    def section(cls: type[T], name: str) -> T:
        return _build(cls, table(data, name, where), f"{where} [{name}]")

    def rate_or_time(name: str) -> float:
        if name not in data:
            raise ConfigError(f"{where}: missing {name!r}")
        return float(typed_value(float, data[name], f"{where}: {name} = ", Bound.POSITIVE))

    aircraft = section(AircraftParams, "aircraft")
    plant = PlantParams(
        aircraft=aircraft,
        wheel=section(WheelParams, "wheel"),
        ema=section(EmaParams, "ema"),
        sensors=_sensors(table(data, "sensors", where), f"{where} [sensors]"),
        runway=_runway(data.get("runway", []), aircraft.braked_wheels, where),
        initial=_build(InitialConditions, initial, f"{where} [initial]"),
        disturbance=section(DisturbanceParams, "disturbance"),
        plant_rate_hz=rate_or_time("plant_rate_hz"),
        headwind_mps=float(typed_value(float, data.get("headwind_mps", 0.0),
                                       f"{where}: headwind_mps = ", None)),
    )
    if not math.isfinite(plant.headwind_mps):
        raise ConfigError(f"{where}: headwind_mps = {plant.headwind_mps!r} must be finite")
    errors = _model_error(data.get("model_error", {}), where)
    nominal = plant
    if errors:
        plant = _with_model_error(plant, errors)
    rate = rate_or_time("controller_rate_hz")
    if "slip_reference" not in data:
        raise ConfigError(f"{where}: missing 'slip_reference'")
    scenario = Scenario(
        name=str(data.get("name", default_name)),
        description=str(data.get("description", "")),
        plant=plant,
        controller_rate_hz=rate,
        slip_reference=SlipReference.parse(str(data["slip_reference"])),
        max_time_s=rate_or_time("max_time_s"),
        nominal=nominal if errors else None,
        model_error=tuple(sorted(errors.items())),
        brake_mode=_brake_mode(data.get("brake_mode", "max"), where),
        runway_axis=ModeConfig.from_table(
            {k: data[k] for k in ("threshold_lat_deg", "threshold_lon_deg",
                                  "runway_heading_deg") if k in data}, where),
    )
    _check_controller_rate(plant.plant_rate_hz, rate, where)
    if plant.plant_rate_hz < 2000.0:
        raise ConfigError(f"{where}: plant_rate_hz must be at least 2000 (got "
                          f"{plant.plant_rate_hz:g})")
    return scenario


WHEEL_SPEED_MAVLINK_KEYS = ("wheel_speed_rate_hz", "wheel_speed_latency_s",
                            "wheel_speed_jitter_s")
"""``[sensors]`` keys of the MAVLink wheel-speed path."""


def _sensors(values: dict[str, Any], where: str) -> SensorParams:
    """The ``[sensors]`` table. ``wheel_speed_source`` is ``mavlink`` or ``can``; with
    ``can`` the wheel speed travels in the EMA status (its rate, latency and jitter), so the
    MAVLink path's keys are refused rather than ignored."""
    params = _build(SensorParams, values, where)
    if params.wheel_speed_source not in SensorParams.SOURCES:
        raise ConfigError(f"{where}: wheel_speed_source = {params.wheel_speed_source!r} must "
                          f"be one of {', '.join(repr(s) for s in SensorParams.SOURCES)}")
    latencies = SensorParams.MAVLINK_LATENCIES + (
        ("wheel_speed_latency_s",) if params.wheel_speed_source == "mavlink" else ())
    short = [k for k in latencies if getattr(params, k) < params.link_latency_s]
    if short:
        raise ConfigError(f"{where}: {', '.join(short)} below link_latency_s = "
                          f"{params.link_latency_s:g}: a MAVLink stream's latency is the "
                          f"autopilot's processing delay plus the link's, so at least the link's")
    given = [k for k in WHEEL_SPEED_MAVLINK_KEYS if k in values]
    if params.wheel_speed_source == "can" and given:
        raise ConfigError(f"{where}: {', '.join(given)} with wheel_speed_source = \"can\": "
                          f"the wheel speed then travels in the EMA status, at its rate; set "
                          f"ema_status_latency_s and ema_status_jitter_s instead")
    return params


def _model_error(values: object, where: str) -> dict[str, float]:
    """The ``[model_error]`` table: known keys only, each factor finite and > 0; factors of 1
    are left out."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: model_error must be a table")
    unknown = sorted(set(values) - set(MODEL_ERROR_KEYS))
    if unknown:
        raise ConfigError(f"{where} [model_error]: unknown key(s) {unknown}; known: "
                          f"{', '.join(MODEL_ERROR_KEYS)}")
    out: dict[str, float] = {}
    for key, value in values.items():
        factor = float(typed_value(float, value, f"{where} [model_error] {key} = ",
                                   Bound.POSITIVE))
        if factor != 1.0:
            out[key] = factor
    return out


def _with_model_error(plant: PlantParams, errors: dict[str, float]) -> PlantParams:
    """``plant`` with each parameter named in ``errors`` multiplied by its factor."""
    tables: dict[str, Any] = {"aircraft": plant.aircraft, "wheel": plant.wheel,
                              "ema": plant.ema}
    for key, factor in errors.items():
        name, field = MODEL_ERROR_KEYS[key]
        tables[name] = dataclasses.replace(tables[name],
                                           **{field: getattr(tables[name], field) * factor})
    return dataclasses.replace(plant, **tables)


def _check_controller_rate(plant_rate_hz: float, rate_hz: float, where: str) -> None:
    ratio = plant_rate_hz / rate_hz if rate_hz > 0 else 0.0
    if rate_hz <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(f"{where}: controller_rate_hz {rate_hz:g} must divide plant_rate_hz "
                          f"{plant_rate_hz:g}")


def with_controller_rate(scenario: Scenario, rate_hz: float) -> Scenario:
    """``scenario`` run at another control rate [Hz]; ConfigError unless it divides the
    plant rate."""
    _check_controller_rate(scenario.plant.plant_rate_hz, rate_hz, f"scenario {scenario.name}")
    return dataclasses.replace(scenario, controller_rate_hz=rate_hz)


def _brake_mode(value: object, where: str) -> BrakeMode:
    """The scenario's ``brake_mode``; ConfigError naming the scenario."""
    try:
        return BrakeMode.parse(str(value))
    except ConfigError as e:
        raise ConfigError(f"{where}: brake_mode: {e}") from None


def rejected_take_off(scenario: Scenario, speed_mps: float,
                      demand: float = 1.0) -> Scenario:
    """``scenario``'s aircraft and runway in a rejected take-off: on the ground at
    ``speed_mps`` with its lift dumpers stowed (the take-off lift throughout), the brake in
    ``rto`` (``rto:demand``) from the onset, which is the reject (the plant has no thrust, so
    the roll before it is not flown; ``simulate`` starts ``rto`` armed)."""
    def take_off(p: PlantParams) -> PlantParams:
        a = p.aircraft
        return dataclasses.replace(
            p, initial=dataclasses.replace(p.initial, speed_mps=speed_mps),
            aircraft=dataclasses.replace(a, lift_coefficient_dumped=a.lift_coefficient))

    mode = BrakeMode.parse("rto" if demand == 1.0 else f"rto:{demand:g}")
    return dataclasses.replace(
        scenario, name=f"{scenario.name}-rto-{speed_mps:g}", plant=take_off(scenario.plant),
        nominal=None if scenario.nominal is None else take_off(scenario.nominal),
        brake_mode=mode)


def with_slip_reference(scenario: Scenario, slip_reference: SlipReference) -> Scenario:
    return dataclasses.replace(scenario, slip_reference=slip_reference)


def with_model_error(scenario: Scenario, errors: dict[str, float]) -> Scenario:
    """``scenario`` with the ``[model_error]`` factors ``errors`` on top of its own (a key in
    both: the product): the plant changes, the controller's nominal model does not."""
    merged = dict(scenario.model_error)
    for key, factor in _model_error(errors, f"scenario {scenario.name}").items():
        merged[key] = merged.get(key, 1.0) * factor
    nominal = scenario.nominal_plant
    merged = {k: f for k, f in merged.items() if f != 1.0}
    return dataclasses.replace(
        scenario, plant=_with_model_error(nominal, merged) if merged else nominal,
        nominal=nominal if merged else None, model_error=tuple(sorted(merged.items())))
