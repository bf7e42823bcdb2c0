"""The TIMESYNC filter (``service.core.clock_sync``) against clocks whose offset and drift are
known: a simulated autopilot clock, link legs and handling waits, and the analytic bound that
every round trip puts on the offset."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.core.clock_sync import DRIFT_BOUND, ClockSync, SampleResult

LOCAL_START_S = 86_400.0 * 3
"""A companion computer up three days: its monotonic clock is large beside the offsets."""


class Autopilot:
    """An autopilot clock ``remote = boot_s + (1 + drift) * (local - LOCAL_START_S)``."""

    def __init__(self, boot_s: float, drift: float) -> None:
        self.boot_s = boot_s
        self.drift = drift

    def remote(self, local_s: float) -> float:
        return self.boot_s + (1.0 + self.drift) * (local_s - LOCAL_START_S)

    def offset(self, local_s: float) -> float:
        """The truth: remote minus local at ``local_s``."""
        return self.remote(local_s) - local_s


def round_trip(ap: Autopilot, sync: ClockSync, sent_s: float, up_s: float, wait_s: float,
               down_s: float) -> SampleResult:
    """A request sent at ``sent_s``: ``up_s`` on the link, ``wait_s`` before the autopilot
    stamps it (its scheduler tick), ``down_s`` back."""
    stamped_s = sent_s + up_s + wait_s
    return sync.add(sent_s, ap.remote(stamped_s), stamped_s + down_s)


def test_a_symmetric_link_gives_the_offset_exactly() -> None:
    ap = Autopilot(boot_s=12.5, drift=0.0)
    sync = ClockSync()
    for k in range(10):
        assert round_trip(ap, sync, LOCAL_START_S + 20.0 + 0.2 * k, 0.004, 0.0, 0.004) \
            is SampleResult.USED
    est = sync.estimate
    assert est is not None
    now = LOCAL_START_S + 22.0
    assert est.offset_at(now) == pytest.approx(ap.offset(now), abs=1e-9)
    assert est.rtt_s == pytest.approx(0.008)
    assert est.offset_bound_s == pytest.approx(0.004, rel=1e-3)
    assert est.bound_at(now) >= est.offset_bound_s


@pytest.mark.parametrize("seed", range(5))
def test_waits_on_one_leg_are_filtered_out_and_the_drift_is_measured(seed: int) -> None:
    """ArduPilot answers on its scheduler tick (up to 20 ms at 50 Hz), on the request's leg
    only: the midpoint of such a round trip is up to 10 ms off. With 1 ms of jitter on each
    5 ms leg, once the drift is measured (after a minute), the filter gives the offset within
    1.5 ms at every round trip and within 0.5 ms at half of them, and a 40 ppm drift within
    its bound. What is left is the best round trip's own asymmetry (up to 0.5 ms of jitter)
    and the drift's error over its age."""
    rng = random.Random(seed)
    ap = Autopilot(boot_s=300.0, drift=40e-6)
    sync = ClockSync()
    t = LOCAL_START_S + 100.0
    errors_s = []
    for k in range(1500):  # 5 minutes at 5 Hz
        round_trip(ap, sync, t, 0.005 + 0.001 * rng.random(), 0.02 * rng.random(),
                   0.005 + 0.001 * rng.random())
        t += 0.2
        est = sync.estimate
        assert est is not None
        error_s = abs(est.offset_at(t) - ap.offset(t))
        assert error_s <= est.bound_at(t)
        if k >= 300:
            errors_s.append(error_s)
    est = sync.estimate
    assert est is not None
    assert max(errors_s) < 1.5e-3
    assert sorted(errors_s)[len(errors_s) // 2] < 0.5e-3
    assert est.drift == pytest.approx(ap.drift, abs=est.drift_bound)
    assert est.drift_bound < 100e-6
    # The midpoint of a typical round trip is far worse: the filter is what holds 1 ms.
    naive = ClockSync(window=1)
    round_trip(ap, naive, t, 0.006, 0.015, 0.006)
    assert naive.estimate is not None
    assert abs(naive.estimate.offset_at(t) - ap.offset(t)) > 5e-3


def test_a_reboot_starts_the_filter_again() -> None:
    ap = Autopilot(boot_s=1000.0, drift=0.0)
    sync = ClockSync()
    t = LOCAL_START_S + 10.0
    for _ in range(20):
        round_trip(ap, sync, t, 0.003, 0.0, 0.003)
        t += 0.2
    rebooted = Autopilot(boot_s=-(t - LOCAL_START_S) + 2.0, drift=0.0)  # 2 s since boot
    assert round_trip(rebooted, sync, t, 0.003, 0.0, 0.003) is SampleResult.RESTARTED
    assert sync.restarts == 1
    est = sync.estimate
    assert est is not None and est.samples == 1
    assert est.offset_at(t) == pytest.approx(rebooted.offset(t), abs=1e-6)


def test_implausible_round_trips_are_rejected() -> None:
    sync = ClockSync(max_rtt_s=0.5)
    assert sync.add(10.0, 5.0, 9.0) is SampleResult.REJECTED  # answered before it was asked
    assert sync.add(10.0, 5.0, 11.0) is SampleResult.REJECTED  # a 1 s round trip
    assert sync.add(10.0, float("nan"), 10.01) is SampleResult.REJECTED
    assert sync.estimate is None and sync.rejected == 3


@settings(max_examples=60, deadline=None)
@given(boot_s=st.floats(0.0, 1e6), drift=st.floats(-DRIFT_BOUND, DRIFT_BOUND),
       legs=st.lists(st.tuples(st.floats(0.0, 0.05), st.floats(0.0, 0.1),
                               st.floats(0.0, 0.05)), min_size=1, max_size=150),
       ahead_s=st.floats(0.0, 30.0))
def test_the_truth_lies_within_the_bound_whatever_the_link(
        boot_s: float, drift: float, legs: list[tuple[float, float, float]],
        ahead_s: float) -> None:
    """Whatever the legs and waits, the offset's error is within the bound stated, now and
    ``ahead_s`` after the last round trip (the drift's share grows with it)."""
    ap = Autopilot(boot_s, drift)
    sync = ClockSync()
    t = LOCAL_START_S + 5.0
    for up, wait, down in legs:
        round_trip(ap, sync, t, up, wait, down)
        t += 0.2
    est = sync.estimate
    assert est is not None
    for at in (t, t + ahead_s):
        assert abs(est.offset_at(at) - ap.offset(at)) <= est.bound_at(at) + 1e-9
