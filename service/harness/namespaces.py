"""Private Linux namespaces for runs that must not touch the host: a network namespace with
only loopback (multicast routed on it), where udp_multicast CAN between processes reaches
nobody else (the cross-process tests, ``uavbrake bench --only service``), and a mount
namespace (the full-disk test's tiny tmpfs). Both need root (``unshare``)."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence

LOOPBACK_MULTICAST_SETUP = ("ip link set lo up", "ip link set lo multicast on",
                            "ip route add 224.0.0.0/4 dev lo")
"""Run inside a new network namespace: loopback up and multicast routed on it, so that
udp_multicast works with no other interface."""


def unavailable(flag: str = "-n") -> str | None:
    """Why ``unshare FLAG`` (``-n``: network, ``-m``: mount) cannot run here, None if it can:
    not root, no ``unshare`` (or no ``ip`` for a network namespace), or not permitted (a
    container without the capability)."""
    if os.geteuid() != 0:
        return "needs root"
    tools = ("unshare", "ip") if flag == "-n" else ("unshare",)
    missing = [tool for tool in tools if shutil.which(tool) is None]
    if missing:
        return f"needs {' and '.join(missing)}"
    probe = subprocess.run(["unshare", flag, "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        return f"unshare {flag} not permitted here: {probe.stderr.decode().strip()}"
    return None


def in_private_network(argv: Sequence[str]) -> list[str]:
    """The command that runs ``argv`` in a new network namespace with only loopback
    (``LOOPBACK_MULTICAST_SETUP`` first); its exit status is ``argv``'s."""
    return ["unshare", "-n", "sh", "-c", " && ".join(LOOPBACK_MULTICAST_SETUP)
            + ' && exec "$0" "$@"', *argv]
