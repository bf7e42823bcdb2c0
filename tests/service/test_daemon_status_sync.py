"""Stepping on the EMA statuses (``[loop] step_on = "ema_status"``) on a virtual clock: the
bus's readiness is scripted (``Script``), the frames are real ones on a python-can virtual
bus or on ``unix_dgram``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import can
import pytest

from protocols import can_codec as cc
from protocols.errors import ConfigError
from protocols.mcap_log import TOPIC_EVENT, TOPIC_LOOP, read_log
from service.config import ServiceConfig, load_service_config, override
from service.daemon.counters import Counters
from service.daemon.ema_bus import EmaBus
from service.daemon.inputs import Inputs
from service.daemon.service import Service, make_links
from service.daemon.status_sync import TIMEOUT_PERIODS, StatusSync, Trigger
from service.harness.in_process import VirtualClock
from service.runtime.transports import open_can_bus

NODES = (0, 1)
PERIOD_S = 0.002
STATUS = cc.EmaStatus(5.0, 20_000.0, -3.0, 40.0)


class Script:
    """``wait_readable`` for a ``StatusSync``: each call is the bus becoming readable after
    the next step's delay [s], its nodes' statuses then sent on ``emulator``; once the steps
    run out (or a delay is past the timeout), the whole timeout passes with nothing."""

    def __init__(self, clock: VirtualClock, emulator: can.BusABC,
                 steps: Sequence[tuple[float, Sequence[int]]]) -> None:
        self.clock, self.emulator, self.steps = clock, emulator, list(steps)
        self.calls = 0
        self._counters = dict.fromkeys(NODES, 0)

    def __call__(self, timeout_s: float) -> bool:
        self.calls += 1
        if not self.steps or self.steps[0][0] > timeout_s:
            self.clock.now_s += timeout_s
            return False
        delay_s, nodes = self.steps.pop(0)
        self.clock.now_s += delay_s
        for node in nodes:
            arb, data = cc.encode_status(node, STATUS, self._counters[node])
            self._counters[node] = (self._counters[node] + 1) % cc.COUNTER_MODULO
            self.emulator.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
        return True



def _sync(bus: can.BusABC, clock: VirtualClock, script: Script) -> StatusSync:
    validator = cc.FrameValidator(NODES, kinds={cc.FrameKind.STATUS}, max_age_s=0.02)
    ema = EmaBus(bus, NODES, validator, Inputs(len(NODES)), Counters(), clock)
    return StatusSync(ema, PERIOD_S, clock, script)


def test_a_step_waits_for_every_wheel_and_runs_at_the_last_ones_status(buses) -> None:
    ours, theirs = buses
    clock = VirtualClock(7.0)
    script = Script(clock, theirs, [(0.0003, [0]), (0.0005, [1])])
    sync = _sync(ours, clock, script)
    assert sync.wait() == Trigger(pytest.approx(7.0008), timed_out=False)
    assert script.calls == 2  # wheel 0's status alone did not start it
    assert clock.now_s == pytest.approx(7.0008)
    # Both in one read (one wakeup, two frames); the timeout counts from the last trigger.
    script.steps = [(0.0019, [1, 0])]
    assert sync.wait() == Trigger(pytest.approx(7.0027), timed_out=False)
    assert script.calls == 3


def test_a_missing_status_runs_the_step_on_the_timeout(buses) -> None:
    ours, theirs = buses
    clock = VirtualClock(7.0)
    script = Script(clock, theirs, [(0.0003, [0])])
    sync = _sync(ours, clock, script)
    timeout_s = TIMEOUT_PERIODS * PERIOD_S
    assert sync.wait() == Trigger(pytest.approx(7.0 + timeout_s), timed_out=True)
    assert clock.now_s == pytest.approx(7.0 + timeout_s)
    # Wheel 0's status was used by that step: wheel 1's alone is not enough for the next one.
    script.steps = [(0.001, [1])]
    assert sync.wait() == Trigger(pytest.approx(7.0 + 2 * timeout_s), timed_out=True)
    script.steps = [(0.0002, [1]), (0.0001, [0])]
    assert sync.wait() == Trigger(pytest.approx(7.0 + 2 * timeout_s + 0.0003),
                                  timed_out=False)


def test_statuses_read_after_the_timeout_make_a_late_step_not_a_timeout(buses) -> None:
    """A stalled control thread: the statuses were waiting, but it reads them (and stamps
    them) only 10 ms later. The trigger is the timeout, so the loop is late against it."""
    ours, theirs = buses
    clock = VirtualClock(7.0)
    script = Script(clock, theirs, [(0.0003, [0, 1])])
    sync = _sync(ours, clock, script)
    assert sync.wait() == Trigger(pytest.approx(7.0003), timed_out=False)
    script.steps = [(0.0, [0, 1])]
    script(0.0)  # the frames arrive; the thread stalls
    clock.now_s += 0.010
    assert sync.wait() == Trigger(pytest.approx(7.0003 + TIMEOUT_PERIODS * PERIOD_S),
                                  timed_out=False)


def _config(service_config: ServiceConfig, tmp_path: Path, interface: str) -> ServiceConfig:
    channel = str(tmp_path / "can") if interface == "unix_dgram" else service_config.can.channel
    return override(service_config, loop={"step_on": "ema_status"},
                    can={"interface": interface, "channel": channel, "nodes": NODES},
                    mavlink={"gcs_connection": ""})


def test_the_loop_runs_on_the_triggers_and_counts_the_timeouts(
        service_config: ServiceConfig, tmp_path: Path) -> None:
    """The whole loop on ``unix_dgram`` (a bus with a file descriptor): no ``can-rx``
    thread; each loop's lateness and deadline are its trigger's; a timeout is counted."""
    cfg = _config(service_config, tmp_path, "unix_dgram")
    clock = VirtualClock(50.0)
    links = make_links(cfg)
    bus = open_can_bus(cfg.can.interface, cfg.can.channel)
    emulator = open_can_bus(cfg.can.interface, cfg.can.channel)
    try:
        service = Service(cfg, links, bus, tmp_path / "logs", clock_s=clock)
        assert service.status_sync is not None
        service.start_io()
        assert "can-rx" not in [t.name for t in service._threads]
        script = Script(clock, emulator, [(0.0004, [0]), (0.0003, [1]),  # loop 1
                                          (0.0011, [0, 1]),               # loop 2
                                          (0.0005, [1])])                 # loop 3: timeout
        service.status_sync.wait_readable = script
        counters = service.run(max_loops=4)
    finally:
        service.stop()
        emulator.shutdown()
        bus.shutdown()
        for link in links:
            link.close()
    assert counters.loops == 4 and counters.status_timeouts == 1
    assert counters.deadline_misses == 0 and counters.overruns == 0
    msgs, _ = read_log(service.log_paths[0])
    loops = [m.data for m in msgs[TOPIC_LOOP]]
    t0 = 50.0 - service.started_s
    assert [r["t_s"] - t0 for r in loops] == pytest.approx(
        [0.0, 0.0007, 0.0018, 0.0018 + TIMEOUT_PERIODS * service.period_s])
    assert [r["loop"]["lateness_us"] for r in loops] == pytest.approx([0.0] * 4)
    assert any("status_timeouts=1" in m.data["text"] for m in msgs[TOPIC_EVENT])


def test_a_bus_without_a_file_descriptor_runs_on_the_schedule_and_says_so(
        service_config: ServiceConfig, tmp_path: Path) -> None:
    cfg = _config(service_config, tmp_path, "virtual")
    lines: list[str] = []
    links = make_links(cfg)
    bus = open_can_bus(cfg.can.interface, cfg.can.channel)
    try:
        service = Service(cfg, links, bus, tmp_path / "logs", status=lines.append)
        assert service.status_sync is None and service.counters.status_timeouts is None
        service.start_io()
        service.run(max_loops=1)
    finally:
        service.stop()
        bus.shutdown()
        for link in links:
            link.close()
    assert any(line.endswith("500 Hz up, on the schedule") for line in lines), lines


def test_step_on_is_optional_and_checked(tmp_path: Path) -> None:
    shipped = Path(load_service_config().path)
    old = tmp_path / "old.toml"
    old.write_text("\n".join(line for line in shipped.read_text().splitlines()
                             if not line.startswith("step_on")))
    assert load_service_config(old).loop.step_on == "schedule"  # a file without the key
    assert load_service_config(None, ["loop.step_on=ema_status"]).loop.step_on == "ema_status"
    with pytest.raises(ConfigError) as info:
        load_service_config(None, ["loop.step_on=status"])
    assert "service.toml [loop] step_on = 'status': must be one of 'schedule', " \
           "'ema_status'" in str(info.value)
