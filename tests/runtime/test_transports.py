"""``MavlinkLink`` between threads: the daemon sends on a link from its control thread while
the link's receive thread reads it."""

from __future__ import annotations

import socket
import threading
import time

from protocols import mavlink_codec as mc
from service.harness.in_process import free_udp_port
from service.runtime.transports import MavlinkLink

RACE_S = 2.0
"""How long senders and new peers race [s]."""


def test_a_new_peer_on_a_udp_server_link_never_breaks_a_send() -> None:
    """pymavlink's UDP server (``udpin``) adds every new peer to a set in ``recv`` that
    ``write`` iterates: a peer that appears during a send (a new autopilot or ground-station
    port) must not raise in the sender ("Set changed size during iteration" ended the daemon in
    the soak, at its 14th landing)."""
    port = free_udp_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", mc.MavlinkEndpoint(1, 191))
    heartbeat = mc.MavlinkEndpoint(1, 1).pack(mc.build_heartbeat())
    errors: list[BaseException] = []
    stop = threading.Event()

    def send() -> None:
        msg = mc.build_heartbeat()
        while not stop.is_set():
            try:
                link.send(msg)
            except BaseException as e:  # the point of the test
                errors.append(e)
                return

    def receive() -> None:
        while not stop.is_set():
            link.poll(0.01)

    def new_peers() -> None:
        while not stop.is_set():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
                peer.sendto(heartbeat, ("127.0.0.1", port))

    threads = [threading.Thread(target=f, daemon=True) for f in (send, receive, new_peers)]
    try:
        for t in threads:
            t.start()
        deadline = time.monotonic() + RACE_S
        while time.monotonic() < deadline and not errors:
            time.sleep(0.01)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
        link.close()
    assert not errors, errors[0]
    assert link.bytes_in > 0 and link.bytes_out > 0
