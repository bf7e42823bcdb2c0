"""``collection_paused``: no garbage collection inside, the interpreter's GC state back after."""

from __future__ import annotations

import gc

import pytest

from service.runtime.realtime import collection_paused


def test_no_collection_inside_and_the_gc_given_back_after() -> None:
    assert gc.isenabled() and gc.get_freeze_count() == 0
    collections: list[int] = []

    def seen(phase: str, info: dict) -> None:
        if phase == "start":
            collections.append(info["generation"])

    gc.callbacks.append(seen)
    try:
        with collection_paused():
            assert not gc.isenabled()
            assert gc.get_freeze_count() > 1000      # the heap at entry is out of every pass
            for _ in range(200_000):                 # far beyond gen 0's threshold (700)
                _cycle: list = []
                _cycle.append(_cycle)
            assert collections == []
    finally:
        gc.callbacks.remove(seen)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_an_error_inside_still_gives_the_gc_back() -> None:
    with pytest.raises(RuntimeError), collection_paused():
        raise RuntimeError("landing aborted")
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_what_was_frozen_before_stays_frozen_and_disabled_stays_disabled() -> None:
    """The service's ``realtime_setup`` froze and disabled collection for good."""
    gc.freeze()
    gc.disable()
    try:
        before = gc.get_freeze_count()
        with collection_paused():
            pass
        assert gc.get_freeze_count() >= before and not gc.isenabled()
    finally:
        gc.unfreeze()
        gc.enable()
