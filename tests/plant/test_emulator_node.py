"""The emulator node's EMAs: the validity a command carries and the EMA's own command timeout,
and, when the node itself runs late, ticks made up after a stall that apply each command when
it arrived and that timeout, as a real EMA would."""

from __future__ import annotations

import dataclasses
import gc
from collections.abc import Iterator

import can
import pytest

from plant_emulator.node import EmulatorNode, EmulatorSettings
from plant_emulator.scenario import load_scenario
from protocols import can_codec as cc
from protocols import mavlink_codec as mc
from service.runtime.transports import MavlinkLink

RATE_HZ = 500.0


@pytest.fixture
def node() -> Iterator[EmulatorNode]:
    bus = can.Bus(interface="virtual", channel="emulator-node-test")
    link = MavlinkLink("udpout:127.0.0.1:9", mc.MavlinkEndpoint(1, 1))
    n = EmulatorNode(load_scenario("dry"), link, bus, EmulatorSettings(RATE_HZ, (0, 1)))
    yield n
    bus.shutdown()
    link.close()


def test_a_stall_made_up_late_releases_after_the_ema_timeout(node: EmulatorNode) -> None:
    """40 A commanded at t = 0, then a 100 ms stall with no command: the made-up ticks hold
    40 A for the EMA's command timeout and release after it (the motor current reverses)."""
    period = 1.0 / RATE_HZ
    node._step_ticks([(0.0, 0, 40.0, 0.0), (0.0, 1, 40.0, 0.0)], [0.0], airborne=False)
    timeout = node.settings.command_timeout_s
    held = [k * period for k in range(1, round(timeout / period))]
    node._step_ticks([], held, airborne=False)
    assert all(i > 30.0 for i in node.plant.motor_current_a), node.plant.motor_current_a
    node._step_ticks([], [timeout + k * period for k in range(1, 25)], airborne=False)
    assert all(i < 0.0 for i in node.plant.motor_current_a), node.plant.motor_current_a


def test_commands_apply_at_their_arrival_within_the_made_up_ticks(node: EmulatorNode) -> None:
    """A release that arrived in the middle of a stall takes effect from its arrival: the
    ticks due before it still brake, the ones after it release."""
    period = 1.0 / RATE_HZ
    node._step_ticks([(0.0, 0, 40.0, 0.0), (0.0, 1, 40.0, 0.0)], [0.0], airborne=False)
    inside = round(node.settings.command_timeout_s / period) - 1  # ticks before the timeout
    due = [k * period for k in range(1, inside + 1)]
    pending = [(due[4], 0, -1.0, 0.0)]
    node._step_ticks(pending, due[:4], airborne=False)
    assert node.commands == [40.0, 40.0] and pending  # not arrived yet
    assert all(i > 30.0 for i in node.plant.motor_current_a)
    node._step_ticks(pending, due[4:], airborne=False)
    assert node.commands == [-1.0, 40.0] and node.command_rx_s[0] == due[4]
    assert node.plant.motor_current_a[0] < 0.0 and node.plant.motor_current_a[1] > 30.0


def _received(node: EmulatorNode, commands: list[cc.EmaCommand]) -> None:
    """``commands[w]`` sent to wheel w's EMA on the bus, received at t = 0 on the node's clock."""
    with can.Bus(interface="virtual", channel="emulator-node-test") as sender:
        for w, command in enumerate(commands):
            arb, data = cc.encode_command(node.settings.nodes[w], command, 0)
            sender.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    node._step_ticks(node._drain_commands(0.0, 0.0), [0.0], airborne=False)


@pytest.mark.parametrize("validity_s", [0.004, 0.008, 0.016])
def test_a_command_is_applied_for_its_validity_and_released_after_it(
        node: EmulatorNode, validity_s: float) -> None:
    """40 A with a validity (wheel 0) and without one (wheel 1), then silence: wheel 0's EMA
    drives 40 A on every tick up to the validity and its release current after it; wheel 1's
    holds 40 A until the EMA's own 20 ms timeout."""
    _received(node, [cc.EmaCommand(40.0, cc.EmaMode.CURRENT, validity_s),
                     cc.EmaCommand(40.0, cc.EmaMode.CURRENT)])
    release = [node.plant.release_current_a(w) for w in range(2)]
    timeout_s = node.settings.command_timeout_s
    for k in range(1, 15):
        t_s = k / RATE_HZ
        expected = [40.0 if t_s <= validity_s else release[0],
                    40.0 if t_s <= timeout_s else release[1]]
        assert node._ema_currents(t_s) == expected, t_s


def test_the_ema_timeout_applies_when_it_is_shorter_than_the_validity(
        node: EmulatorNode) -> None:
    """Whichever comes first: a 16 ms validity against a 10 ms EMA timeout releases at 10 ms."""
    node.settings = dataclasses.replace(node.settings, command_timeout_s=0.010)
    _received(node, [cc.EmaCommand(40.0, cc.EmaMode.CURRENT, 0.016)] * 2)
    assert node._ema_currents(0.010) == [40.0, 40.0]
    assert node._ema_currents(0.012) == [node.plant.release_current_a(w) for w in range(2)]


class _Stop(Exception):
    pass


def test_the_real_time_landing_runs_with_no_garbage_collection(node: EmulatorNode) -> None:
    """``run`` lands with collection paused (``collection_paused``), and gives it back."""
    enabled: list[bool] = []

    def on_tick() -> None:
        enabled.append(gc.isenabled())
        if len(enabled) == 5:
            raise _Stop

    was_enabled, was_frozen = gc.isenabled(), gc.get_freeze_count()
    gc.enable()
    gc.unfreeze()
    try:
        with pytest.raises(_Stop):
            node.run(on_tick=on_tick)
        assert enabled == [False] * 5
        assert gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        if was_frozen:
            gc.freeze()
        if not was_enabled:
            gc.disable()
