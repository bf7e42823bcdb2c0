"""The CAN side of the daemon: the one owner of the CAN socket, part of the hard real-time part.

In: EMA_STATUS frames, validated (CRC, counter, DLC, range: ``cc.FrameValidator``) into
``Inputs.ema``; SocketCAN error frames counted, bus-off held until a restart or a good frame.
Out: one current command (or RELEASE) per EMA per loop, each with the validity the config
gives (``[can] command_validity_s``; 0: none, the EMA's own timeout applies), so an EMA releases
by itself when the next command is late. A refused send is counted, never retried: the
command's validity or the EMA's own command timeout releases if it persists.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

import can

from protocols import can_codec as cc
from service.core.modes import Mode
from service.core.pipeline import WheelOutput
from service.daemon.counters import Counters
from service.daemon.inputs import Inputs
from service.runtime.transports import frame_kind

RELEASE_REPEATS = 5
"""Release commands sent to every EMA on shutdown (one may be lost on the bus)."""
SEND_TIMEOUT_S = 0.0005
"""How long a command send may wait for room in the TX queue [s]."""
RECEIVE_POLL_S = 0.05
"""How long the receive thread waits for a frame before it looks at its stop event [s]."""
MAX_KERNEL_AGE_S = 1.0
"""A kernel receive timestamp further than this [s] from the time the frame is read (or in
the future) is not believed (a step of the wall clock): the read time is used."""


class EmaBus:
    """EMA frames on ``bus``: ``nodes[w]`` is wheel w's EMA node id."""

    def __init__(self, bus: can.BusABC, nodes: Sequence[int], validator: cc.FrameValidator,
                 inputs: Inputs, counters: Counters, clock_s: Callable[[], float],
                 command_validity_s: float = 0.0, kernel_timestamps: bool = False) -> None:
        """``command_validity_s`` [s]: the validity every command carries, one of
        ``cc.COMMAND_VALIDITIES_S``; 0 sends none. ``kernel_timestamps``: a status's receive
        time is the kernel's (``msg.timestamp``, wall clock, moved onto ``clock_s``), not the
        time this process read it, so a frame that waited in the socket is as old as it is
        (a real clock only: a virtual one has no relation to the kernel's)."""
        cc.validity_code(command_validity_s)  # refuse one the frame cannot carry, at start
        self.command_validity_s = command_validity_s
        self.bus = bus
        self.nodes = tuple(nodes)
        self.validator = validator
        self.inputs = inputs
        self.counters = counters
        self.clock_s = clock_s
        self.kernel_timestamps = kernel_timestamps
        self.bus_off = False
        """Set by a bus-off error frame; cleared by a restart frame or an accepted frame."""
        self.last_error: cc.CanBusError | None = None
        """The last error frame's content."""
        self._cmd_counter = [0] * len(self.nodes)

    # --- in ----------------------------------------------------------------------------------
    def receive(self, stop: threading.Event) -> None:
        """The receive thread: every frame until ``stop`` is set."""
        while not stop.is_set():
            try:
                msg = self.bus.recv(timeout=RECEIVE_POLL_S)
            except can.CanError:
                continue
            if msg is not None:
                self.take(msg)

    def drain(self) -> None:
        """Every frame waiting now, without waiting (a lockstep run's ``poll_io``)."""
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.take(msg)

    def take(self, msg: can.Message) -> None:
        """One received frame: an EMA status that passes validation replaces the wheel's."""
        if msg.is_remote_frame:
            return
        if msg.is_error_frame:
            self._on_error(cc.decode_error_frame(msg.arbitration_id, msg.data))
            return
        now_s = self.clock_s()
        if frame_kind(msg.arbitration_id, msg.is_extended_id) is cc.FrameKind.COMMAND:
            return  # our own commands looped back (udp_multicast)
        rx_s = now_s
        if self.kernel_timestamps:
            waited_s = time.time() - msg.timestamp
            if 0.0 <= waited_s <= MAX_KERNEL_AGE_S:
                rx_s = now_s - waited_s
        frame = self.validator.accept(msg.arbitration_id, msg.data, rx_s, now_s,
                                      is_extended_id=msg.is_extended_id)
        if frame is None or not isinstance(frame.value, cc.EmaStatus):  # a heartbeat
            return
        w = self.nodes.index(frame.node)
        self.inputs.ema[w] = self.inputs.stamp(frame.value, rx_s)
        self.bus_off = False  # a frame came through: the bus is on again

    def _on_error(self, error: cc.CanBusError) -> None:
        """Count a SocketCAN error frame; bus-off holds until a restart or a good frame. The
        control loop reports it (CAN_BUS_ERROR); the response is the staleness checks'."""
        self.counters.can_error_frames += 1
        self.last_error = error
        if error.bus_off and not self.bus_off:
            self.counters.can_bus_off += 1
        if error.bus_off or error.restarted:
            self.bus_off = error.bus_off

    # --- what the fault report asks ------------------------------------------------------------
    def rejects(self) -> int:
        """Frames the validator refused so far."""
        return sum(v for k, v in self.validator.counts().items()
                   if k not in ("accepted", "lost_frames"))

    def errors(self) -> int:
        """Error frames received and sends refused so far."""
        return self.counters.can_error_frames + self.counters.can_send_errors

    def describe_errors(self) -> str:
        """The last error and the error counts, for the fault's event."""
        c = self.counters
        last = self.last_error
        return (f"{last.describe() if last else 'send refused'}; {c.can_error_frames} error "
                f"frames, {c.can_send_errors} refused sends, bus-off {c.can_bus_off}x")

    # --- out ---------------------------------------------------------------------------------
    def send_commands(self, outputs: Sequence[WheelOutput]) -> None:
        """Each wheel's command: its current while braking or holding force, else RELEASE."""
        for w, out in enumerate(outputs):
            if out.mode in (Mode.BRAKING, Mode.LOW_SPEED) and out.command.current_a >= 0.0:
                cmd = cc.EmaCommand(out.command.current_a, cc.EmaMode.CURRENT,
                                    self.command_validity_s)
            else:
                cmd = cc.EmaCommand(0.0, cc.EmaMode.RELEASE, self.command_validity_s)
            self._send(w, cmd)

    def release_all(self) -> None:
        """RELEASE to every EMA, ``RELEASE_REPEATS`` times."""
        for _ in range(RELEASE_REPEATS):
            for w in range(len(self.nodes)):
                self._send(w, cc.EmaCommand(0.0, cc.EmaMode.RELEASE, self.command_validity_s))

    def _send(self, w: int, cmd: cc.EmaCommand) -> None:
        arb, data = cc.encode_command(self.nodes[w], cmd, self._cmd_counter[w])
        self._cmd_counter[w] = (self._cmd_counter[w] + 1) % cc.COUNTER_MODULO
        try:
            self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False),
                          timeout=SEND_TIMEOUT_S)
        except can.CanError:
            self.counters.can_send_errors += 1
