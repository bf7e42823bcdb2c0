"""``analyze`` reports progress through every stage."""

from __future__ import annotations

from pathlib import Path

from service.analysis.analyze import analyze
from tests.analysis.support import GOLDEN_LOG


def test_progress_reaches_every_stage(tmp_path: Path) -> None:
    seen: list[tuple[str, float]] = []
    analyze([GOLDEN_LOG], tmp_path, lambda stage, fraction: seen.append((stage, fraction)))
    stages = " ".join(s for s, _ in seen)
    assert "decoding chunks" in stages and "metrics" in stages and "plot" in stages
    assert all(0.0 <= f <= 1.0 for _, f in seen)
    assert ("plots", 1.0) in seen
