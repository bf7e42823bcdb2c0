"""The wheel is what a companion computer gets: built from this tree and installed into a fresh
virtual environment, it lands the dry scenario from a directory outside the checkout, with the
shipped configs found as package data."""

from __future__ import annotations

import json
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

import plant_emulator
from service import core

ROOT = Path(__file__).resolve().parents[1]


def _wheel(tmp_path: Path) -> Path:
    out = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--disable-pip-version-check", "-w", str(out), str(ROOT)],
                   check=True, timeout=600, cwd=tmp_path)
    (wheel,) = out.glob("uavbrake-*.whl")
    return wheel


@pytest.mark.slow
def test_wheel_installed_in_a_fresh_venv_lands_dry_from_another_directory(tmp_path) -> None:
    wheel = _wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    assert "service/configs/service.toml" in names
    assert "service/configs/scenarios/dry.toml" in names
    assert not any(n.startswith("configs/") for n in names)  # no top-level `configs` package
    # Where this checkout's install compiled the core and the plant, the wheel carries them too.
    compiled_here = core.compiled() and plant_emulator.compiled()
    if compiled_here:
        for module in ("service/core/pipeline", "plant_emulator/plant"):
            assert any(n.startswith(module + ".") and n.endswith(".so") for n in names), module
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    # The dependencies come from this test's environment (no network needed): a .pth file adds
    # its site-packages after the fresh venv's own, so the wheel's packages are found first and
    # the checkout's editable install (a finder that its own .pth would install) is not.
    fresh_site = Path(subprocess.check_output(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        text=True).strip())
    (fresh_site / "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps",
                    "--disable-pip-version-check", str(wheel)], check=True, timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run = subprocess.run([str(env_dir / "bin" / "uavbrake"), "sim", "--scenario", "dry", "--json"],
                         capture_output=True, text=True, timeout=600, cwd=elsewhere, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    metrics = json.loads(run.stdout)
    assert metrics["stopped"] and metrics["wheel_lock_time_s"] == 0.0
    where = subprocess.check_output(
        [str(python), "-c", "import service; print(service.__file__)"], text=True, cwd=elsewhere)
    assert str(env_dir) in where and str(ROOT) not in where
    version = subprocess.check_output([str(env_dir / "bin" / "uavbrake"), "--version"],
                                      text=True, cwd=elsewhere)
    if compiled_here:
        assert "core: compiled, plant: compiled" in version, version


def test_every_declared_dependency_is_pinned_in_the_lock_file_within_its_range() -> None:
    import tomllib

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = [Requirement(r) for r in
                [*project["dependencies"], *project["optional-dependencies"]["test"]]]
    pins: dict[str, str] = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, version = line.split("#")[0].strip().partition("==")
            pins[canonicalize_name(name)] = version
    for requirement in declared:
        version = pins.get(canonicalize_name(requirement.name))
        assert version is not None, f"{requirement.name} is not pinned in requirements.lock"
        assert requirement.specifier.contains(version), \
            f"requirements.lock pins {requirement.name}=={version}, outside {requirement.specifier}"
