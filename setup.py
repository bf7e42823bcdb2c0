"""Build the pure core and the plant as C extensions with mypyc, or fall back to pure Python.

Everything else about the package is in ``pyproject.toml``; this file only adds
``ext_modules``. The compiled modules are the same ``.py`` files, compiled by mypyc (part of
the pinned mypy, a build requirement in ``pyproject.toml``): both ``pip install -e .`` (the
extensions land beside the sources) and a wheel carry them. ``uavbrake --version`` and
``uavbrake bench --json`` say which path runs (``service.core.compiled``).

Pure Python, with a message on stderr, when ``UAVBRAKE_PURE_PYTHON=1`` is set, when mypyc or
a C compiler or the Python headers are missing, or when the compilation fails.
"""

from __future__ import annotations

import os
import shutil
import sys
import sysconfig
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent

COMPILED = [
    "service/core/controllers/base.py",
    "service/core/controllers/adaptive_optimal.py",
    "service/core/controllers/estimator.py",
    "service/core/controllers/critic.py",
    "service/core/controllers/pid.py",
    "service/core/controllers/bang_bang.py",
    "service/core/controllers/open_loop.py",
    "service/core/controllers/peak_search.py",
    "service/core/pipeline.py",
    "service/core/modes.py",
    "service/core/brake_modes.py",
    "service/core/loop_record.py",
    "service/core/freshness.py",
    "service/daemon/validation.py",
    "protocols/can_codec.py",
    "plant_emulator/friction.py",
    "plant_emulator/oracle.py",
    "plant_emulator/plant.py",
    "plant_emulator/sensors.py",
    "plant_emulator/sim.py",
]
"""The modules the profile names (docs/profile.md); the shared library is
``service._compiled__mypyc``."""


def _say(message: str) -> None:
    print(f"uavbrake setup: {message}", file=sys.stderr)


def _why_not_compiled() -> str | None:
    """None if the modules can be compiled here, else the reason."""
    if os.environ.get("UAVBRAKE_PURE_PYTHON", "") not in ("", "0"):
        return "UAVBRAKE_PURE_PYTHON is set"
    try:
        import mypyc.build  # noqa: F401
    except ImportError:
        return "mypyc (mypy) is not installed in the build environment"
    header = Path(sysconfig.get_paths()["include"]) / "Python.h"
    if not header.is_file():
        return f"no Python headers ({header} is missing; Debian: apt-get install python3-dev)"
    cc = (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None:
        return f"no C compiler ({cc!r} not found; Debian: apt-get install gcc)"
    return None


def _remove_stale_extensions() -> None:
    """An editable pure install must not leave an earlier build's extensions beside the
    sources: Python imports an extension before the ``.py`` of the same name."""
    suffixes = (".so", ".pyd")
    for source in COMPILED:
        for path in (ROOT / source).parent.glob(Path(source).stem + ".*"):
            if path.suffix in suffixes:
                path.unlink()
    for path in (ROOT / "service").glob("_compiled__mypyc.*"):
        if path.suffix in suffixes:
            path.unlink()


class OptionalBuildExt(build_ext):
    """``build_ext`` that falls back to pure Python when the C compilation fails."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as e:  # a compiler error: distutils raises its own types
            _say(f"compiling failed ({e}); installing pure Python")
            self.extensions = []
            _remove_stale_extensions()


BUILD_COMMANDS = {"bdist_wheel", "editable_wheel", "build", "build_ext", "install", "develop"}
"""The set-up commands that build; the metadata steps (``egg_info``, ``dist_info``) that pip
runs first skip mypyc's type check."""


def _ext_modules() -> list[object]:
    if not BUILD_COMMANDS & set(sys.argv[1:]):
        return []
    reason = _why_not_compiled()
    if reason is not None:
        _say(f"{reason}: installing the pure-Python core and plant")
        if "editable_wheel" in sys.argv:
            _remove_stale_extensions()
        return []
    from mypyc.build import mypycify

    _say(f"compiling {len(COMPILED)} modules with mypyc (UAVBRAKE_PURE_PYTHON=1 skips it)")
    # The project's [tool.mypy] applies, but for two flags: this build reads a subset of the
    # modules (so the pymavlink section is unused here), and a build environment may lack the
    # run-time dependencies (numpy, which the compiled code only hands arrays to).
    try:
        extensions = list(mypycify(
            ["--no-warn-unused-configs", "--ignore-missing-imports", *COMPILED],
            group_name="service._compiled"))
    except (Exception, SystemExit) as e:  # mypyc reports a type error with sys.exit(1)
        _say(f"mypyc failed ({e!r}, its messages above): installing pure Python")
        if "editable_wheel" in sys.argv:
            _remove_stale_extensions()
        return []
    for ext in extensions:
        # IEEE arithmetic as CPython does it: no fused multiply-add where the CPU has one, so
        # the compiled and the pure core agree to the last bit (tests/test_compiled.py).
        ext.extra_compile_args = [*ext.extra_compile_args, "-ffp-contract=off"]  # a shared list
    return extensions


setup(ext_modules=_ext_modules(), cmdclass={"build_ext": OptionalBuildExt})
