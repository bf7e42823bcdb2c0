"""MCAP logging for lockstep runs: the same schema as the daemon, on simulated time."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from plant_emulator.scenario import Scenario
from plant_emulator.sim import plant_summary
from protocols.mcap_log import LogWriter
from service.config import DEFAULT_CONFIG
from service.core import controllers
from service.core.controllers.base import SlipReference
from service.core.pipeline import PipelineConfig


def run_info(scenario: Scenario, controller: str, slip_reference: SlipReference, seed: int,
             gains: Mapping[str, Any] | None = None, source: str = "sim") -> dict[str, Any]:
    """The ``/uavbrake/run`` record of a simulated or emulated landing."""
    return {
        "source": source, "scenario": scenario.name, "controller": controller,
        "slip_reference": str(slip_reference), "seed": seed,
        "gains": dataclasses.asdict(controllers.load_gains(controller, gains)),
        "rate_hz": scenario.controller_rate_hz,
        "cutoff_speed_mps": PipelineConfig.load(DEFAULT_CONFIG).cutoff_speed_mps,
        "plant": plant_summary(scenario.plant),
    }


def sim_loop_sink(writer: LogWriter) -> Callable[[dict[str, Any]], None]:
    """A ``simulate(loop_sink=...)`` that logs each record at its simulated time."""
    def sink(record: dict[str, Any]) -> None:
        writer.write_loop(record, log_time_ns=round(record["t_s"] * 1e9))
    return sink
