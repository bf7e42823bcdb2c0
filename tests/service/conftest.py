from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from service.config import ServiceConfig, load_service_config, override
from service.harness.in_process import free_udp_port
from tests.service.support import RunningService

CHANNELS = itertools.count()


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two nodes on a fresh python-can virtual bus: the one under test's and the EMAs'."""
    channel = f"test-buses-{next(CHANNELS)}"
    ours = can.Bus(interface="virtual", channel=channel)
    theirs = can.Bus(interface="virtual", channel=channel)
    yield ours, theirs
    ours.shutdown()
    theirs.shutdown()


@pytest.fixture
def service_config() -> ServiceConfig:
    port, gcs = free_udp_port(), free_udp_port()
    return override(load_service_config(),
                    mavlink={"connection": f"udpin:127.0.0.1:{port}",
                             "gcs_connection": f"udpin:127.0.0.1:{gcs}"},
                    can={"interface": "virtual", "channel": f"test-{port}"})


@pytest.fixture
def running_service(service_config: ServiceConfig, tmp_path: Path
                    ) -> Iterator[RunningService]:
    rs = RunningService(service_config, tmp_path).start()
    yield rs
    rs.stop()
