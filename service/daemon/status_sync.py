"""Sample-synchronous stepping (``[loop] step_on = "ema_status"``): a loop as soon as a fresh
EMA status from every braked wheel is in, instead of at a fixed phase of the schedule.

On the schedule a status waits on average half a period (up to one) before the loop reads it;
here the control thread reads the CAN socket itself (no ``can-rx`` thread): it waits on the
bus's file descriptor until every wheel has sent
a status since the last loop, or until ``TIMEOUT_PERIODS`` after the previous loop's trigger,
drains what is waiting (``EmaBus.drain``) and runs the loop at once. The loop's deadline is
one period after its trigger: the receive time of the last wheel's status (the kernel's stamp
with ``EmaBus.kernel_timestamps``), or the timeout's time when a status is missing (the
staleness checks then fault that wheel, as on the schedule) or when the control thread read
the statuses only after the timeout (a stall is late against the timeout).

The waiting is the driver's (``StatusSync.drive``), not the loop's: ``Service.loop`` stays a
generator, and is sent the ``Trigger`` of each loop it runs.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import TypeVar

import can

from service.daemon.ema_bus import EmaBus
from service.runtime.realtime import wait_readable

TIMEOUT_PERIODS = 1.5
"""A loop runs at the latest this many periods after the previous loop's trigger (one period
and a margin of half a period for the EMAs' jitter)."""

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Trigger:
    """What started a loop."""

    time_s: float
    """The receive time of the last wheel's status [s], or the timeout's time if that is
    earlier (the statuses waited for a stalled control thread) or a status is missing."""
    timed_out: bool
    """Some wheel's status had not arrived by the timeout."""


class StatusSync:
    """Waits for a fresh status from every wheel of ``ema``. ``wait_readable(timeout_s)``:
    waits [s] until the bus has a frame to read (injected so tests need no socket)."""

    def __init__(self, ema: EmaBus, period_s: float, clock_s: Callable[[], float],
                 wait_readable: Callable[[float], object]) -> None:
        self.ema = ema
        self.clock_s = clock_s
        self.wait_readable = wait_readable
        self.timeout_s = TIMEOUT_PERIODS * period_s
        """[s] after the previous trigger."""
        self._last_trigger_s: float | None = None
        self._used: list[int | None] = [None] * len(ema.nodes)
        """The ``seq`` of each wheel's status when the last loop started."""

    @classmethod
    def for_bus(cls, ema: EmaBus, period_s: float, clock_s: Callable[[], float]
                ) -> StatusSync | None:
        """A ``StatusSync`` on the bus's file descriptor (socketcan, unix_dgram,
        udp_multicast); None for a bus without one (python-can's ``virtual``, whose timed
        ``recv`` wakes up to a millisecond late on a busy machine): the loop then runs on its
        schedule, and its start-up line says so."""
        try:
            fd = ema.bus.fileno()
        except NotImplementedError:
            fd = -1
        if not isinstance(fd, int) or fd < 0:
            return None
        return cls(ema, period_s, clock_s, functools.partial(wait_readable, fd))

    def wait(self) -> Trigger:
        """Read the bus until every wheel has a status newer than the last loop's, or until
        the timeout; the next loop's trigger."""
        clock, inputs = self.clock_s, self.ema.inputs
        if self._last_trigger_s is None:
            self._last_trigger_s = clock()
        timeout_at_s = self._last_trigger_s + self.timeout_s
        while True:
            # As the receive thread: a refused read is tried again, the timeout bounds it.
            with contextlib.suppress(can.CanError):
                self.ema.drain()
            statuses = inputs.ema
            fresh = [s.rx_s for s, used in zip(statuses, self._used, strict=True)
                     if s is not None and s.seq != used]
            if len(fresh) == len(statuses):
                # Never later than the timeout: the receive times are taken when this thread
                # reads the frames, so a stall of this thread would otherwise hide in them.
                trigger = Trigger(min(max(fresh), timeout_at_s), timed_out=False)
                break
            remaining_s = timeout_at_s - clock()
            if remaining_s <= 0.0:
                trigger = Trigger(timeout_at_s, timed_out=True)
                break
            self.wait_readable(remaining_s)
        self._used = [None if s is None else s.seq for s in inputs.ema]
        self._last_trigger_s = trigger.time_s
        return trigger

    def drive(self, steps: Generator[float, Trigger | None, T]) -> T:
        """Run a loop generator (``Service.loop``) on the statuses: its first loop at once,
        then each one on the next ``wait()``, sent the trigger; return what it returns.
        Closing it on the way out runs its clean-up even when the caller is interrupted."""
        try:
            next(steps)
            while True:
                steps.send(self.wait())
        except StopIteration as done:
            result: T = done.value
            return result
        finally:
            steps.close()

