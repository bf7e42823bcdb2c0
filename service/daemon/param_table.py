"""The MAVLink parameters: their one definition (``configs/parameters.toml``) and the table of a
running service, which holds each parameter's value, checks a set against its range and keeps
the gains and the config that the values give.

A parameter is either a gain of the running controller (``gain = "FIELD"``) or a key of the
service config (``setting = "TABLE.KEY"``). One that needs a restart (``restart = true``: a gain
built into the estimator or the critic at construction, or a service setting) is stored by a set
and takes effect at the next start (``service.daemon.param_store``); the others take effect at
the next loop. Pure: no I/O but reading the definitions file.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols.errors import ConfigError
from service.config import SECTIONS, ServiceConfig, check_service_config
from service.core.resources import config_file
from service.core.typed_toml import read_toml

PARAMETERS_FILE = config_file("parameters.toml")
PARAM_ID_CHARS = 16
"""A MAVLink parameter id is at most this long [characters]."""
PREFIX = "BRK_"
"""Every parameter's group prefix (ArduPilot's convention): it sets them apart from the
autopilot's on the aircraft's list."""
_NAME = re.compile(r"BRK_[A-Z0-9]+(_[A-Z0-9]+)*")
_KEYS = {"gain", "setting", "unit", "min", "max", "max_configured", "description", "group",
         "restart", "decimals"}
_REQUIRED = {"unit", "min", "max", "description", "group", "restart"}


@dataclass(frozen=True, slots=True)
class ParamDef:
    """One table of ``configs/parameters.toml``."""

    name: str
    unit: str
    min: float
    max: float
    description: str
    group: str
    restart: bool
    """A set is stored and takes effect at the next start."""
    gain: str = ""
    """The gains field it sets (or "")."""
    setting: str = ""
    """The service config key it sets, ``TABLE.KEY`` (or "")."""
    max_configured: bool = False
    """The configured value is the upper bound (when below ``max``)."""
    decimals: int = 3
    """Decimal places a ground station shows."""


def _definition(name: str, data: Any, where: str) -> ParamDef:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: {name} must be a table")
    if not _NAME.fullmatch(name) or len(name) > PARAM_ID_CHARS:
        raise ConfigError(f"{where}: [{name}]: a name is {PREFIX} and upper-case words, at most "
                          f"{PARAM_ID_CHARS} characters")
    unknown, missing = sorted(set(data) - _KEYS), sorted(_REQUIRED - set(data))
    if unknown or missing:
        raise ConfigError(f"{where}: [{name}]: unknown key(s) {unknown or 'none'}; missing "
                          f"key(s) {missing or 'none'}")
    if bool(data.get("gain")) == bool(data.get("setting")):
        raise ConfigError(f"{where}: [{name}]: give one of gain or setting")
    lo, hi = data["min"], data["max"]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
               for v in (lo, hi)) or not lo < hi:
        raise ConfigError(f"{where}: [{name}]: min and max must be finite numbers, min < max")
    text = [data["unit"], data["description"], data["group"], data.get("gain", ""),
            data.get("setting", "")]
    if not all(isinstance(v, str) for v in text) or not data["description"] or \
            not data["group"]:
        raise ConfigError(f"{where}: [{name}]: unit, description and group must be strings "
                          f"(description and group not empty)")
    setting = data.get("setting", "")
    if setting and setting.partition(".")[0] not in SECTIONS:
        raise ConfigError(f"{where}: [{name}]: setting {setting!r} is not TABLE.KEY of a "
                          f"service config table ({', '.join(SECTIONS)})")
    flags = [data["restart"], data.get("max_configured", False)]
    decimals = data.get("decimals", 3)
    if not all(isinstance(v, bool) for v in flags) or not isinstance(decimals, int) or \
            isinstance(decimals, bool) or not 0 <= decimals <= 9:
        raise ConfigError(f"{where}: [{name}]: restart and max_configured are true or false, "
                          f"decimals 0..9")
    return ParamDef(name=name, unit=data["unit"], min=float(lo), max=float(hi),
                    description=data["description"], group=data["group"],
                    restart=data["restart"], gain=data.get("gain", ""), setting=setting,
                    max_configured=flags[1], decimals=decimals)


@functools.cache
def load_definitions(path: Path = PARAMETERS_FILE) -> tuple[ParamDef, ...]:
    """Every parameter of ``path``, in name order; ConfigError names a bad one."""
    where = f"parameter table {path}"
    defs = tuple(_definition(name, data, where)
                 for name, data in sorted(read_toml(path, "parameter table").items()))
    for key in ("gain", "setting"):
        seen: dict[str, str] = {}
        for d in defs:
            target = getattr(d, key)
            if target and target in seen:
                raise ConfigError(f"{where}: {seen[target]} and {d.name} both set {key} "
                                  f"{target!r}")
            seen[target] = d.name
    return defs


def legacy_name(gain: str) -> str:
    """The name a live gain had before the table: its field upper-cased, cut at 16
    characters. Still accepted until the next minor version (CHANGELOG)."""
    return gain.upper()[:PARAM_ID_CHARS]


@dataclass(frozen=True, slots=True)
class Param:
    """One parameter of a running service."""

    definition: ParamDef
    integer: bool
    """An ``int`` field: a set must be a whole number (Int32 in the metadata)."""
    default: float
    """The configured value (the gains file's or the config file's)."""
    max: float
    """The upper bound in force: ``definition.max``, or the configured value with
    ``max_configured``."""
    legacy_name: str
    """The name it had before the table ("" for none)."""

    @property
    def name(self) -> str:
        return self.definition.name

    @property
    def min(self) -> float:
        return self.definition.min

    def refusal(self, value: float) -> str | None:
        """Why ``value`` cannot be set, or None; short enough for one STATUSTEXT (50
        characters)."""
        head = f"{self.name} = {value:g} refused:"
        if not math.isfinite(value):
            return f"{head} not finite"
        if self.integer and value != round(value):
            return f"{head} not whole"
        if value < self.min:
            return f"{head} min {self.min:g}"
        if value > self.max:
            return f"{head} {'config max' if self.max < self.definition.max else 'max'} " \
                   f"{self.max:g}"
        return None


def _numeric(kind: Any) -> bool:
    return kind in (int, float)


class ParamTable:
    """The parameters of one service: the running controller's gains (``controller``: its
    name, ``controller_cls``: its class, ``gains``: as configured) and the service settings of
    ``cfg``. Values are held by name; ``gains`` and ``config`` are what is in force.

    ConfigError if the definitions and the controller disagree: a numeric gain without a
    parameter, a live parameter for a gain the controller fixes at construction (or the other
    way round), a minimum that lets a gain the controller requires positive be 0."""

    def __init__(self, controller: str, controller_cls: type, gains: Any, cfg: ServiceConfig,
                 defs: Iterable[ParamDef] | None = None) -> None:
        self.controller = controller
        self.gains = gains
        """The gains in force."""
        self.config = cfg
        """The service config in force."""
        construction: frozenset[str] = getattr(controller_cls, "CONSTRUCTION_GAINS",
                                               frozenset())
        positive: frozenset[str] = getattr(controller_cls, "POSITIVE_GAINS", frozenset())
        hints = typing.get_type_hints(type(gains))
        numeric = {f.name for f in dataclasses.fields(gains) if _numeric(hints[f.name])}
        where = f"parameter table, controller {controller!r}"
        self.params: dict[str, Param] = {}
        """By name, in name order (the index order of the parameter protocol)."""
        self._values: dict[str, float] = {}
        """The value of each parameter: in force, or stored for the next start (restart)."""
        covered = set()
        for d in defs if defs is not None else load_definitions():
            if d.gain:
                if d.gain not in numeric:
                    continue
                covered.add(d.gain)
                if d.restart != (d.gain in construction):
                    raise ConfigError(f"{where}: {d.name} (gain {d.gain}) must have restart = "
                                      f"{str(d.gain in construction).lower()}")
                if d.gain in positive and d.min <= 0.0:
                    raise ConfigError(f"{where}: {d.name}: gain {d.gain} must be > 0, so min "
                                      f"must be > 0")
                integer = hints[d.gain] is int
                default = float(getattr(gains, d.gain))
                legacy = "" if d.restart else legacy_name(d.gain)
            else:
                section, key = _setting(d, cfg)
                kind = type(getattr(getattr(cfg, section), key))
                integer = kind is int
                default = float(getattr(getattr(cfg, section), key))
                legacy = ""
            top = min(d.max, default) if d.max_configured else d.max
            self.params[d.name] = Param(d, integer, default, top, legacy)
            self._values[d.name] = default
        missing = sorted(numeric - covered)
        if missing:
            raise ConfigError(f"{where}: gain(s) {', '.join(missing)} have no parameter in "
                              f"{PARAMETERS_FILE}")
        self.ids = list(self.params)
        """Names in index order."""
        self.legacy = {p.legacy_name: p.name for p in self.params.values() if p.legacy_name}
        """The new name of each previous one."""

    def resolve(self, name: str) -> str | None:
        """The parameter ``name`` is, or replaces (a previous name), or None."""
        if name in self.params:
            return name
        return self.legacy.get(name)

    def value(self, name: str) -> float:
        return self._values[name]

    def values(self) -> dict[str, float]:
        return dict(self._values)

    def refusal(self, name: str, value: float) -> str | None:
        """Why ``value`` cannot be set to ``name``, or None: its range and type, then, for a
        service setting, the config's checks across keys with the value in place."""
        param = self.params[name]
        why = param.refusal(value)
        if why is None and param.definition.setting:
            try:
                check_service_config(self._with_setting(self.config, param, value))
            except ConfigError as e:
                why = f"{name} = {value:g} refused: {str(e).removeprefix(f'{self.config.path} ')}"
        return why

    def set(self, name: str, value: float) -> Any | None:
        """Set a value ``refusal`` passed. Returns the new gains if they take effect now
        (a live gain), else None (a restart parameter: stored, in force at the next start)."""
        param = self.params[name]
        self._values[name] = float(round(value)) if param.integer else float(value)
        if param.definition.restart:
            return None
        self.gains = self._with_gain(self.gains, param, value)
        return self.gains

    def apply_stored(self, stored: Mapping[str, Any]) -> tuple[int, list[str]]:
        """At the start, before anything is built: put stored values (by name) in force, the
        restart parameters' too. Returns (how many were applied, a warning for each skipped
        one: unknown, of the wrong type, out of range, or refused by the config's checks)."""
        applied, warnings = 0, []
        for name, raw in sorted(stored.items()):
            target = self.resolve(name)
            if target is None:
                warnings.append(f"stored parameter {name} skipped: no such parameter")
                continue
            if not isinstance(raw, int | float) or isinstance(raw, bool):
                warnings.append(f"stored parameter {name} skipped: {raw!r} is not a number")
                continue
            why = self.refusal(target, float(raw))
            if why is not None:
                warnings.append(f"stored parameter {why}; skipped")
                continue
            param = self.params[target]
            value = float(raw)
            self._values[target] = float(round(value)) if param.integer else value
            if param.definition.gain:
                self.gains = self._with_gain(self.gains, param, value)
            else:
                self.config = self._with_setting(self.config, param, value)
            applied += 1
        return applied, warnings

    @staticmethod
    def _with_gain(gains: Any, param: Param, value: float) -> Any:
        field = param.definition.gain
        return dataclasses.replace(gains, **{field: round(value) if param.integer
                                             else float(value)})

    @staticmethod
    def _with_setting(cfg: ServiceConfig, param: Param, value: float) -> ServiceConfig:
        section, key = param.definition.setting.split(".")
        table = getattr(cfg, section)
        new = dataclasses.replace(table, **{key: round(value) if param.integer
                                            else float(value)})
        return dataclasses.replace(cfg, **{section: new})


def _setting(d: ParamDef, cfg: ServiceConfig) -> tuple[str, str]:
    section, _, key = d.setting.partition(".")
    table = getattr(cfg, section, None)
    if table is None or key not in {f.name for f in dataclasses.fields(table)} or \
            not isinstance(getattr(table, key), int | float) or \
            isinstance(getattr(table, key), bool):
        raise ConfigError(f"parameter table: {d.name}: setting {d.setting!r} is not a numeric "
                          f"key of the service config")
    return section, key


def _range_text(d: ParamDef) -> str:
    top = f"{d.max:g}" + (" or the configured value, if lower" if d.max_configured else "")
    return f"{d.min:g} .. {top}"


def markdown(defs: Iterable[ParamDef] | None = None) -> str:
    """The parameter list of docs/service.md: one table per group, the groups in the order of
    the definitions file, each by name."""
    ordered = list(defs if defs is not None else load_definitions())
    out = []
    for group in dict.fromkeys(d.group for d in _file_order(ordered)):
        out += [f"**{group}**", "", "| Name | Sets | Unit | Range | Restart | Description |",
                "|---|---|---|---|---|---|"]
        for d in sorted((d for d in ordered if d.group == group), key=lambda d: d.name):
            sets = f"gain `{d.gain}`" if d.gain else f"`[{d.setting.replace('.', '] ', 1)}`"
            out.append(f"| `{d.name}` | {sets} | {d.unit or '-'} | {_range_text(d)} | "
                       f"{'yes' if d.restart else 'no'} | {d.description} |")
        out.append("")
    return "\n".join(out)


def _file_order(defs: list[ParamDef]) -> list[ParamDef]:
    """``defs`` in the order of the definitions file (``load_definitions`` sorts by name)."""
    order = {name: i for i, name in enumerate(read_toml(PARAMETERS_FILE, "parameter table"))}
    return sorted(defs, key=lambda d: order.get(d.name, len(order)))
