"""The compiled core and plant (mypyc, ``setup.py``) compute what the pure-Python sources do:
one whole lockstep landing, run once on the C extensions and once on the ``.py`` files alone,
gives the same per-tick trace to 1e-12 and the same metrics."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import plant_emulator
from service import core

PURE_FINDER = '''
import importlib.machinery as m
import sys


class SourcesOnly:
    """Finds the project's modules as .py sources only: no C extension is imported."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if path is None or not name.startswith(("service.", "plant_emulator.")):
            return None
        for entry in path:
            spec = m.FileFinder(entry, (m.SourceFileLoader, m.SOURCE_SUFFIXES)).find_spec(name)
            if spec is not None:
                return spec
        return None


sys.meta_path.insert(0, SourcesOnly)
'''

LANDING = '''
import json, sys
import numpy as np
from plant_emulator.scenario import load_scenario
from plant_emulator.sim import simulate
from service import core
import plant_emulator
from service.core.controllers.base import SlipReference

result = simulate(load_scenario("dry"), "adaptive-optimal", SlipReference.parse("auto"), 0)
np.savez(sys.argv[1], **result.trace)
metrics = {k: v for k, v in result.metrics.items() if k not in ("wall_time_s", "realtime_factor")}
print(json.dumps({"compiled": [core.compiled(), plant_emulator.compiled()],
                  "metrics": metrics}))
'''


def _land(out: Path, pure: bool) -> dict[str, object]:
    code = (PURE_FINDER if pure else "") + LANDING
    run = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True,
                         timeout=300, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    result: dict[str, object] = json.loads(run.stdout)
    return result


@pytest.mark.skipif(not (core.compiled() and plant_emulator.compiled()),
                    reason="the core and the plant are not compiled here (pure-Python install)")
def test_compiled_and_pure_python_land_dry_alike_to_1e_12(tmp_path: Path) -> None:
    compiled = _land(tmp_path / "compiled.npz", pure=False)
    pure = _land(tmp_path / "pure.npz", pure=True)
    assert compiled["compiled"] == [True, True]
    assert pure["compiled"] == [False, False]  # the finder really kept the extensions out
    a, b = np.load(tmp_path / "compiled.npz"), np.load(tmp_path / "pure.npz")
    assert sorted(a.files) == sorted(b.files)
    assert len(a["t_s"]) > 2000  # a whole landing: about 3000 ticks on dry
    for key in a.files:
        x, y = a[key], b[key]
        assert x.shape == y.shape, key
        if x.dtype.kind in "fc":
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=key)
        else:
            np.testing.assert_array_equal(x, y, err_msg=key)
    assert compiled["metrics"] == pure["metrics"]
