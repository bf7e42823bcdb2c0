"""The autopilot's clock on the service's: MAVLink TIMESYNC round trips in, the clocks' offset,
their drift and an uncertainty for both out (https://mavlink.io/en/services/timesync.html).
Pure: every time is passed in, so the daemon, replay and the tests run the same filter.

One round trip: the request leaves at local time ``t1``; the autopilot stamps ``tc1`` on its
own clock at some local instant between ``t1`` and ``t4``; the answer arrives at ``t4``. The
offset (autopilot minus local) at that instant therefore lies in ``[tc1 - t4, tc1 - t1]``,
and the midpoint estimate ``tc1 - (t1 + t4) / 2`` errs by at most half the round trip, and by
nothing when both legs take equally long (docs/integration.md "Sample ages"). A wait on one leg
only (the autopilot handles the request a scheduler tick after it arrived; a queue on the
link) lengthens the round trip and biases the midpoint by up to half of it. So the filter
keeps the short round trips and bounds rather than averages:

- the drift is the least-squares slope through the shortest round trip of each
  ``DRIFT_BIN_S`` over up to ``DRIFT_BINS`` of them, and its bound the worst slope that
  errors of half a round trip each could make;
- the offset is taken from the recent round trip that is likely best (half its round trip
  against the drift's standard error over its age) and carried forward with the drift; its
  bound is half that round trip plus the drift's bound over its age.

Both bounds hold whatever the link (no symmetry is assumed), as long as the drift is constant
and within ``DRIFT_BOUND``. On a link of 5 ms each way the offset is known within 5 ms
however long the filter runs, and in practice far better: its error is half the asymmetry of
the best round trip (``tests/test_clock_sync.py``, docs/integration.md "Sample ages").

A jump back of the autopilot's clock (a reboot resets ``time_boot_ms``), or an offset that moves
by more than ``JUMP_S`` at once, starts the filter again.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

WINDOW_SAMPLES = 128
"""Recent round trips kept for the offset [-]: at the service's 5 Hz, the last 25.6 s."""
DRIFT_BIN_S = 5.0
"""For the drift, the shortest round trip of each stretch this long [s] is kept ..."""
DRIFT_BINS = 120
"""... for this many stretches [-] (10 minutes): the drift's baseline."""
MIN_DRIFT_SPAN_S = 20.0
"""The drift is fitted once the kept stretches span this long [s]; before, it is taken as 0
with the uncertainty ``DRIFT_BOUND``."""
DRIFT_BOUND = 500e-6
"""The largest drift between the two clocks before it is measured [-]: a crystal's tolerance
(tens of ppm) plus the 500 ppm by which NTP may slew the local monotonic clock."""
DRIFT_TYPICAL = 50e-6
"""The drift's likely error before it is measured [-] (a crystal's tolerance): it weighs a round
trip's age when the offset's round trip is chosen, never a bound."""
JUMP_S = 1.0
"""An offset this far [s] from the estimate is another clock (a reboot, a new autopilot)."""
MAX_RTT_S = 0.5
"""A round trip longer than this [s] (or negative) is not used."""


class SampleResult(Enum):
    USED = "used"
    """Added to the window."""
    REJECTED = "rejected"
    """Its round trip is negative or longer than ``max_rtt_s``."""
    RESTARTED = "restarted"
    """The autopilot's clock jumped (a reboot): the window was emptied, this sample starts it."""


@dataclass(frozen=True, slots=True)
class ClockEstimate:
    """The autopilot's clock against the local one, as fitted. Immutable: the control thread
    replaces it whole, a receive thread reads it once per message."""

    offset_s: float
    """Autopilot time minus local time at local time ``reference_s`` [s]."""
    drift: float
    """d(offset)/d(local time) [-]: the autopilot's clock runs ``1 + drift`` times as fast."""
    reference_s: float
    """Local time the offset is given at [s]."""
    offset_bound_s: float
    """Bound on the offset's error at ``reference_s`` [s]: half that round trip."""
    drift_bound: float
    """Bound on the drift's error [-] (``DRIFT_BOUND`` before it is measured)."""
    rtt_s: float
    """The round trip the offset comes from [s]."""
    samples: int
    """Round trips in the window."""

    def offset_at(self, local_s: float) -> float:
        """The offset at local time ``local_s`` [s]."""
        return self.offset_s + self.drift * (local_s - self.reference_s)

    def bound_at(self, local_s: float) -> float:
        """Bound on the offset's error at local time ``local_s`` [s]."""
        return self.offset_bound_s + self.drift_bound * abs(local_s - self.reference_s)

    def to_local(self, remote_s: float, now_s: float) -> float:
        """The local time [s] of the autopilot's stamp ``remote_s`` [s], with the offset at
        ``now_s`` (the drift over a sample's age, microseconds, is below its resolution)."""
        return remote_s - self.offset_at(now_s)


@dataclass(frozen=True, slots=True)
class _RoundTrip:
    mid_s: float
    """Local midpoint of the round trip [s]."""
    offset_s: float
    """Midpoint offset estimate [s]."""
    rtt_s: float
    remote_s: float


class ClockSync:
    """The filter. ``add`` one round trip at a time (local send and receive times, the
    autopilot's stamp, all in seconds); ``estimate`` once ``samples`` >= 1."""

    def __init__(self, window: int = WINDOW_SAMPLES, max_rtt_s: float = MAX_RTT_S) -> None:
        if window < 1:
            raise ValueError(f"clock-sync window {window} must hold at least one round trip")
        self.max_rtt_s = max_rtt_s
        self._trips: deque[_RoundTrip] = deque(maxlen=window)
        self._bins: deque[_RoundTrip] = deque(maxlen=DRIFT_BINS)
        """The shortest round trip of each ``DRIFT_BIN_S``, oldest first (the last one is
        the stretch still filling)."""
        self._bin_start_s = -math.inf
        """Local time the stretch still filling began [s]."""
        self.estimate: ClockEstimate | None = None
        """The fit after the last sample used; None before the first."""
        self.restarts = 0
        """Times the autopilot's clock jumped and the filter started again."""
        self.rejected = 0
        """Round trips not used (``SampleResult.REJECTED``)."""

    def add(self, sent_s: float, remote_s: float, received_s: float) -> SampleResult:
        """One round trip: request sent at local ``sent_s``, stamped ``remote_s`` by the
        autopilot, answer received at local ``received_s`` [s]."""
        rtt = received_s - sent_s
        if not (math.isfinite(rtt) and math.isfinite(remote_s)) or not 0.0 <= rtt <= \
                self.max_rtt_s:
            self.rejected += 1
            return SampleResult.REJECTED
        mid = 0.5 * (sent_s + received_s)
        trip = _RoundTrip(mid, remote_s - mid, rtt, remote_s)
        result = SampleResult.USED
        if self._trips and self._jumped(trip):
            self._trips.clear()
            self._bins.clear()
            self.restarts += 1
            result = SampleResult.RESTARTED
        self._trips.append(trip)
        if not self._bins or mid >= self._bin_start_s + DRIFT_BIN_S:
            self._bins.append(trip)
            self._bin_start_s = mid
        elif trip.rtt_s < self._bins[-1].rtt_s:
            self._bins[-1] = trip
        self.estimate = self._fit()
        return result

    def _jumped(self, trip: _RoundTrip) -> bool:
        last = self._trips[-1]
        if trip.remote_s < last.remote_s:
            return True  # the autopilot's clock went back
        expected = self.estimate.offset_at(trip.mid_s) if self.estimate is not None \
            else last.offset_s
        return abs(trip.offset_s - expected) > JUMP_S

    def _drift(self) -> tuple[float, float, float]:
        """(drift, its bound, its standard error) from the stretches' shortest round
        trips."""
        bins = self._bins
        if len(bins) < 3 or bins[-1].mid_s - bins[0].mid_s < MIN_DRIFT_SPAN_S:
            return 0.0, DRIFT_BOUND, DRIFT_TYPICAL
        # Least squares about the mean time (no cancellation between a monotonic clock of
        # days and offsets of microseconds).
        t_mean = sum(r.mid_s for r in bins) / len(bins)
        o_mean = sum(r.offset_s for r in bins) / len(bins)
        stt = sum((r.mid_s - t_mean) ** 2 for r in bins)
        drift = sum((r.mid_s - t_mean) * (r.offset_s - o_mean) for r in bins) / stt
        # Sample i errs by at most e_i = half its round trip (stretched by the drift: the
        # stamp lies up to that far from the midpoint); the slope then by at most
        # sum |t_i - t_mean| e_i / stt.
        bound = sum(abs(r.mid_s - t_mean) * 0.5 * r.rtt_s * (1.0 + DRIFT_BOUND)
                    for r in bins) / stt
        if bound >= DRIFT_BOUND:
            return 0.0, DRIFT_BOUND, DRIFT_TYPICAL
        residuals = sum((r.offset_s - o_mean - drift * (r.mid_s - t_mean)) ** 2 for r in bins)
        return drift, bound, math.sqrt(residuals / (len(bins) - 2) / stt)

    def _fit(self) -> ClockEstimate:
        drift, drift_bound, drift_error = self._drift()
        # The round trip whose offset, carried forward to the newest, is likely the best:
        # half its round trip against the drift's likely error over its age.
        newest_s = self._trips[-1].mid_s
        best = min(self._trips,
                   key=lambda r: 0.5 * r.rtt_s + drift_error * (newest_s - r.mid_s))
        return ClockEstimate(best.offset_s, drift, best.mid_s,
                             0.5 * best.rtt_s * (1.0 + DRIFT_BOUND), drift_bound, best.rtt_s,
                             len(self._trips))
