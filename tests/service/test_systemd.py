"""The systemd units are valid, and say what the daemon relies on."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parents[2] / "systemd"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
@pytest.mark.parametrize("name", ["uavbrake.service", "uavbrake@primary.service"])
def test_systemd_analyze_verify_accepts_the_service_unit(tmp_path: Path, name: str) -> None:
    """The unit, and the same file as the template the warm standby runs twice."""
    # verify checks that ExecStart exists: point it at this checkout's console script.
    script = Path(sys.executable).with_name("uavbrake")
    source = "uavbrake@.service" if "@" in name else "uavbrake.service"
    unit = tmp_path / (source if "@" in name else name)
    unit.write_text((SYSTEMD / source).read_text().replace(
        "/opt/uavbrake/.venv/bin/uavbrake", str(script)))
    target = tmp_path / name if "@" in name else unit
    r = subprocess.run(["systemd-analyze", "verify", str(target)], capture_output=True,
                       text=True, timeout=60, check=False, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Unknown key" not in r.stderr and "Unknown section" not in r.stderr, r.stderr


def test_service_unit_has_what_the_daemon_needs() -> None:
    text = (SYSTEMD / "uavbrake.service").read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "RestrictRealtime=no",
                 "AF_CAN", "CAP_SYS_NICE", "ProtectSystem=strict", "NoNewPrivileges=yes",
                 "StateDirectory=uavbrake"):
        assert line in text


def test_the_standby_template_is_the_service_unit() -> None:
    template = SYSTEMD / "uavbrake@.service"
    assert template.is_symlink() and template.resolve() == (SYSTEMD / "uavbrake.service")
    assert "RuntimeDirectoryPreserve=yes" in template.read_text()


def test_network_files_bring_up_can0_and_vcan0() -> None:
    assert "BitRate=1M" in (SYSTEMD / "uavbrake-can0.network").read_text()
    assert "Kind=vcan" in (SYSTEMD / "uavbrake-vcan0.netdev").read_text()
