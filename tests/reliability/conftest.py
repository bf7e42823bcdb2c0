from __future__ import annotations

import pytest

from service.config import ServiceConfig, load_service_config, override
from service.harness.in_process import free_udp_port

RELIABILITY_RATE_HZ = 250.0
"""The in-process runs use 250 Hz: two 500 Hz Python loops (emulator and service) share one
interpreter, and on a loaded 2-core machine a fault-free 500 Hz landing still misses up to 5 %
of its deadlines and can lock a wheel for 30-80 ms; at 250 Hz with SCHED_FIFO (as root) it is
clean (docs/reliability.md, "Limits"). The separate-process tests run the product's 500 Hz."""


@pytest.fixture
def reliability_config() -> ServiceConfig:
    return override(load_service_config(), loop={"rate_hz": RELIABILITY_RATE_HZ})


@pytest.fixture
def service_config(reliability_config: ServiceConfig) -> ServiceConfig:
    port = free_udp_port()
    return override(reliability_config, mavlink={"connection": f"udpin:127.0.0.1:{port}"},
                    can={"interface": "virtual", "channel": f"fuzz-{port}"})
