"""Real-time helpers shared by the daemon and the emulator node: a loop generator driven on the
wall clock, waiting on a socket, SCHED_FIFO per thread, mlockall and GC control, per-thread CPU
time."""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import os
import select
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterator
from typing import TypeVar

log = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.0002
"""GIL switch interval for the service process [s] (CPython's default is 5 ms)."""

T = TypeVar("T")


def run_in_real_time(steps: Generator[float, None, T], clock_s: Callable[[], float]) -> T:
    """Drive a loop generator (``Service.loop``, ``EmulatorNode.steps``) in real time: sleep
    until each time [s, on ``clock_s``] it yields; return what it returns. Closing it on the
    way out runs its clean-up even when the caller is interrupted."""
    try:
        while True:
            try:
                due_s = next(steps)
            except StopIteration as done:
                return done.value
            delay_s = due_s - clock_s()
            if delay_s > 0:
                time.sleep(delay_s)
    finally:
        steps.close()


def wait_readable(fd: int, timeout_s: float) -> bool:
    """Wait until ``fd`` has something to read or ``timeout_s`` [s] has passed; whether it
    has (a sample-synchronous loop waiting on its CAN socket)."""
    readable, _, _ = select.select([fd], [], [], max(timeout_s, 0.0))
    return bool(readable)


def thread_cpu_s(threads: dict[str, threading.Thread]) -> dict[str, float]:
    """CPU time [s] each live thread has used so far (POSIX per-thread clocks)."""
    out: dict[str, float] = {}
    for name, t in threads.items():
        if t.ident is None or not t.is_alive():
            continue
        with contextlib.suppress(OSError, OverflowError):
            out[name] = time.clock_gettime(time.pthread_getcpuclockid(t.ident))
    return out


def realtime_setup(*, mlockall: bool, gc_freeze: bool) -> None:
    """SCHED_FIFO, mlockall and GC control where permitted; a logged warning where not.

    The GIL switch interval drops from 5 ms to 0.2 ms so the control thread, when it wakes,
    takes the interpreter from an I/O thread within a fraction of a loop period."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if mlockall:
        libc = ctypes.CDLL(None, use_errno=True)
        mcl_current, mcl_future = 1, 2
        if libc.mlockall(mcl_current | mcl_future) != 0:
            log.warning("mlockall failed (%s); pages may fault", os.strerror(ctypes.get_errno()))
    if gc_freeze:
        gc.collect()
        gc.freeze()
        gc.disable()


@contextlib.contextmanager
def collection_paused() -> Iterator[None]:
    """No garbage collection while the block runs, for a bounded real-time run in a process
    that is not the service's (the emulator on the demo's thread or a test's): what lives at
    entry is frozen out of every collection (``gc.freeze``) and automatic collection is off;
    both are given back at exit. A full collection holds the GIL for as long as it walks the
    heap: late in the test session it took 0.15-0.25 s, and one at 0.55 s into braking stalled
    the emulator for 80 ticks and the landing stopped 4.4 % long. Objects frozen before entry
    (the service's ``realtime_setup``) stay frozen."""
    enabled, frozen = gc.isenabled(), gc.get_freeze_count()
    gc.disable()
    gc.freeze()
    try:
        yield
    finally:
        if frozen == 0:
            gc.unfreeze()
        if enabled:
            gc.enable()


def set_thread_fifo(priority: int, warn: Callable[[str], None] = log.warning,
                    native_id: int = 0) -> None:
    """Put one thread (Linux schedules threads; ``native_id`` 0 is the caller) on SCHED_FIFO
    ``priority``; 0 leaves it alone. A warning (``warn``, by default this module's logger),
    not an error, where it is not permitted."""
    if not priority:
        return
    try:
        os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        warn(f"SCHED_FIFO {priority} not permitted ({e}); running SCHED_OTHER")


def restore_thread_scheduling(priority: int) -> None:
    """Undo ``set_thread_fifo(priority, ...)`` on the calling thread: a thread that ran a loop
    (a test's main thread, the demo's) must not leave SCHED_FIFO to what it runs next."""
    if priority:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
