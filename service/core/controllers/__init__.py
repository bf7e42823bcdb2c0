"""Controller registry: a name maps to ``(module, class)``, imported lazily (python-can style).

Every controller class has a frozen ``Gains`` dataclass whose fields have no defaults: the
values live once, in ``configs/controllers.toml``, one table per controller name. A user's
gains file (``[controller] gains_file``) may leave gains out, which take the shipped values: a
file written for an older version still loads (``RETIRED_GAINS``). Every numeric gain is
finite and >= 0; those a class names in ``POSITIVE_GAINS`` (time constants it
divides by) are > 0.
"""

from __future__ import annotations

import dataclasses
import importlib
import typing
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from protocols.errors import ConfigError
from service.core.controllers.base import NominalModel, SlipReference, WheelController
from service.core.resources import config_file
from service.core.typed_toml import Bound, build, read_toml, table, typed_value

CONTROLLERS: dict[str, tuple[str, str]] = {
    "adaptive-optimal": (".adaptive_optimal", "AdaptiveOptimalController"),
    "gradient-adaptive": (".adaptive_optimal", "GradientAdaptiveController"),
    "bang-bang": (".bang_bang", "BangBangController"),
    "critic-actor": (".adaptive_optimal", "CriticActorController"),
    "open-loop": (".open_loop", "OpenLoopController"),
    "pid": (".pid", "PidController"),
}
"""Name -> (module relative to this package, class)."""

DEFAULT_GAINS_FILE = config_file("controllers.toml")

RETIRED_GAINS = {
    "bank_c1": "the candidates are a log-spaced grid in c2, bank_c2_min..bank_c2_max, "
               "bank_size; docs/derivation.md section 6",
    "bank_c2": "replaced by bank_c2_min, bank_c2_max and bank_size",
    "falloff_ratio_min": "the projection bounds each candidate's optimum: peak_slip_min",
    "falloff_ratio_max": "the projection bounds each candidate's optimum: peak_slip_max",
}
"""Gains an older ``controllers.toml`` may name and this version no longer reads, with what
replaced them: a user's gains file that names one still loads, with a warning."""


def names() -> list[str]:
    return sorted(CONTROLLERS)


def controller_class(name: str) -> type:
    try:
        module_name, class_name = CONTROLLERS[name]
    except KeyError:
        raise ConfigError(
            f"unknown controller {name!r}; registered: {', '.join(names())}") from None
    cls: type = getattr(importlib.import_module(module_name, __package__), class_name)
    return cls


def load_gains(name: str, overrides: Mapping[str, Any] | None = None,
               gains_file: Path = DEFAULT_GAINS_FILE) -> Any:
    """The controller's ``Gains`` from ``gains_file``'s ``[name]`` table, then ``overrides``
    (``--set NAME=VALUE``: an unknown name is an error that lists the known ones, and a bad
    value names the override, not the file)."""
    cls: Any = controller_class(name)
    hints = typing.get_type_hints(cls.Gains)
    positive: frozenset[str] = getattr(cls, "POSITIVE_GAINS", frozenset())
    bounds = {key: Bound.POSITIVE for key in positive}
    unknown = sorted(set(overrides or {}) - set(hints))
    if unknown:
        raise ConfigError(f"controller {name!r} has no gain(s) {', '.join(unknown)}; "
                          f"known: {', '.join(f.name for f in dataclasses.fields(cls.Gains))}")
    checked = {key: typed_value(hints[key], value, f"controller {name!r}: gain {key}=",
                                bounds.get(key, Bound.NON_NEGATIVE))
               for key, value in (overrides or {}).items()}
    where = f"gains file {gains_file}"
    given = table(read_toml(gains_file, "gains file"), name, where)
    for key in sorted(set(given) & set(RETIRED_GAINS)):
        warnings.warn(f"{where} [{name}] {key}: no longer used ({RETIRED_GAINS[key]}); "
                      f"ignored", UserWarning, stacklevel=2)
        del given[key]
    if gains_file != DEFAULT_GAINS_FILE:
        # A gain added after the user's file was written takes the shipped value.
        shipped = table(read_toml(DEFAULT_GAINS_FILE, "gains file"), name,
                        f"gains file {DEFAULT_GAINS_FILE}")
        given = {**{k: v for k, v in shipped.items() if k in hints}, **given}
    return build(cls.Gains, {**given, **checked}, f"{where} [{name}]", bounds)


def create(name: str, model: NominalModel, slip_reference: SlipReference,
           overrides: Mapping[str, Any] | None = None,
           gains_file: Path = DEFAULT_GAINS_FILE) -> WheelController:
    """A new per-wheel controller ``name`` with gains from ``gains_file`` and ``overrides``."""
    controller: WheelController = controller_class(name)(
        model, slip_reference, load_gains(name, overrides, gains_file))
    return controller


def parse_gain_overrides(items: Sequence[str]) -> dict[str, float]:
    """``--set NAME=VALUE`` items as gain overrides for ``load_gains``."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"--set {item!r}: expected NAME=VALUE, e.g. --set ki_n_per_m=8000")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--set {item!r}: VALUE must be a number") from None
    return out
