from __future__ import annotations

from pathlib import Path

import pytest

from service.analysis.analyze import analyze


@pytest.fixture(scope="session")
def dry_ice_patch_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A live ``uavbrake sim --log --json`` of dry-ice-patch with pid (wheels lock on the ice,
    so lock time and locked-wheel protection are exercised): (log path, the sim's JSON)."""
    import contextlib
    import io
    import json

    from service.app.cli import main

    path = tmp_path_factory.mktemp("sim") / "dry-ice-patch.mcap"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["sim", "--scenario", "dry-ice-patch", "--controller", "pid",
                     "--slip-reference", "fixed:0.1", "--log", str(path), "--json",
                     "--quiet"]) == 0
    return path, json.loads(out.getvalue())


@pytest.fixture(scope="session")
def dry_ice_patch_summary(dry_ice_patch_log: tuple[Path, dict]) -> dict:
    return analyze([dry_ice_patch_log[0]], None)["logs"][0]
