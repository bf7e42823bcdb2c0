"""The landing gear in software: plant, friction, sensors, scenarios, the lockstep simulator,
the emulator node."""

from __future__ import annotations

import importlib.machinery
import importlib.util


def compiled() -> bool:
    """Whether the plant and the lockstep simulator load as C extensions (compiled by mypyc at
    install, ``setup.py``) rather than as pure Python."""
    return all(_is_extension(name) for name in ("plant_emulator.plant", "plant_emulator.sim"))


def _is_extension(module: str) -> bool:
    spec = importlib.util.find_spec(module)
    return spec is not None and isinstance(spec.loader, importlib.machinery.ExtensionFileLoader)
