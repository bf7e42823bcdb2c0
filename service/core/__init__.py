"""The pure core: controllers, the brake pipeline, modes and the landing metrics. No clock,
no I/O; the same objects run in lockstep, against the emulator and on the aircraft."""

from __future__ import annotations

import importlib.machinery
import importlib.util


def compiled() -> bool:
    """Whether the core's pipeline and controllers load as C extensions (compiled by mypyc at
    install, ``setup.py``) rather than as pure Python."""
    return all(_is_extension(name) for name in (
        "service.core.pipeline", "service.core.controllers.adaptive_optimal"))


def _is_extension(module: str) -> bool:
    spec = importlib.util.find_spec(module)
    return spec is not None and isinstance(spec.loader, importlib.machinery.ExtensionFileLoader)
