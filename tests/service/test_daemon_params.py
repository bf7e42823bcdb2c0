"""The MAVLink parameter protocol alone: scripted PARAM_* messages in, PARAM_VALUE out."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from protocols.errors import ConfigError
from protocols.generated import uavbrake as dialect
from service.daemon.counters import Counters
from service.daemon.params import GainUpdate, ParamServer, ParamTable
from tests.service.support import FakeLink

SYSTEM_ID, COMPONENT_ID = 1, 191


@dataclass(frozen=True)
class Gains:
    kp_n_per_mps: float = 500.0
    ki_n_per_m: float = 15000.0
    zero_gain: float = 0.0
    window: int = 8
    enabled: bool = True
    """Not a number to tune: no parameter."""


def _server(*links: FakeLink) -> tuple[ParamServer, Counters]:
    counters = Counters()
    table = ParamTable(Gains(), construction_only=frozenset({"window"}))
    return ParamServer(table, SYSTEM_ID, COMPONENT_ID, list(links), counters), counters


def _values(link: FakeLink) -> list[tuple[str, float, int, int]]:
    return [(m.param_id, m.param_value, m.param_index, m.param_count) for m in link.sent]


def test_table_names_the_numeric_gains_and_checks_a_factor_of_ten() -> None:
    table = ParamTable(Gains(), construction_only=frozenset({"window"}))
    assert table.ids == ["KI_N_PER_M", "KP_N_PER_MPS", "ZERO_GAIN"]
    assert table.check("KP_N_PER_MPS", 5000.0) and table.check("KP_N_PER_MPS", 50.0)
    assert not table.check("KP_N_PER_MPS", 5000.1)
    assert not table.check("KP_N_PER_MPS", -500.0)
    assert not table.check("KP_N_PER_MPS", float("nan"))
    assert table.check("ZERO_GAIN", 0.0) and not table.check("ZERO_GAIN", 1e-9)
    assert not table.check("WINDOW", 8.0)
    assert table.set("KP_N_PER_MPS", 750.0) == Gains(kp_n_per_mps=750.0)
    assert table.value("KP_N_PER_MPS") == 750.0


def test_table_refuses_two_gains_with_one_parameter_name() -> None:
    @dataclass(frozen=True)
    class Long:
        a_very_long_gain_name_1: float = 1.0
        a_very_long_gain_name_2: float = 2.0

    with pytest.raises(ConfigError, match="share the MAVLink parameter name"):
        ParamTable(Long())


def test_list_and_read_answer_on_the_asking_link() -> None:
    asking, other = FakeLink(), FakeLink()
    server, _ = _server(asking, other)
    server.handle(asking, dialect.MAVLink_param_request_list_message(SYSTEM_ID, COMPONENT_ID))
    assert _values(asking) == [("KI_N_PER_M", 15000.0, 0, 3), ("KP_N_PER_MPS", 500.0, 1, 3),
                               ("ZERO_GAIN", 0.0, 2, 3)]
    asking.sent.clear()
    server.handle(asking, dialect.MAVLink_param_request_read_message(
        SYSTEM_ID, COMPONENT_ID, b"KP_N_PER_MPS", -1))
    server.handle(asking, dialect.MAVLink_param_request_read_message(
        SYSTEM_ID, COMPONENT_ID, b"", 2))  # by index
    server.handle(asking, dialect.MAVLink_param_request_read_message(
        SYSTEM_ID, COMPONENT_ID, b"NO_SUCH_GAIN", -1))
    assert _values(asking) == [("KP_N_PER_MPS", 500.0, 1, 3), ("ZERO_GAIN", 0.0, 2, 3)]
    assert other.sent == []


def test_a_set_is_queued_once_and_answered_on_every_link() -> None:
    asking, other = FakeLink(), FakeLink()
    server, counters = _server(asking, other)
    server.handle(asking, dialect.MAVLink_param_set_message(
        SYSTEM_ID, COMPONENT_ID, b"KP_N_PER_MPS", 750.0, dialect.MAV_PARAM_TYPE_REAL32))
    assert server.updates() == [GainUpdate("KP_N_PER_MPS", 750.0, Gains(kp_n_per_mps=750.0))]
    assert server.updates() == []
    assert _values(asking) == _values(other) == [("KP_N_PER_MPS", 750.0, 1, 3)]
    assert counters.param_rejects == 0


def test_a_refused_set_is_counted_and_answered_with_the_value_in_force() -> None:
    asking = FakeLink()
    server, counters = _server(asking)
    server.handle(asking, dialect.MAVLink_param_set_message(
        SYSTEM_ID, COMPONENT_ID, b"KP_N_PER_MPS", 5e6, dialect.MAV_PARAM_TYPE_REAL32))
    assert server.updates() == [] and counters.param_rejects == 1
    assert _values(asking) == [("KP_N_PER_MPS", 500.0, 1, 3)]


def test_messages_for_another_component_or_an_unknown_name_are_ignored() -> None:
    asking = FakeLink()
    server, counters = _server(asking)
    server.handle(asking, dialect.MAVLink_param_request_list_message(SYSTEM_ID, 1))
    server.handle(asking, dialect.MAVLink_param_set_message(
        2, COMPONENT_ID, b"KP_N_PER_MPS", 750.0, dialect.MAV_PARAM_TYPE_REAL32))
    server.handle(asking, dialect.MAVLink_param_set_message(
        SYSTEM_ID, COMPONENT_ID, b"WINDOW", 9.0, dialect.MAV_PARAM_TYPE_REAL32))
    assert asking.sent == [] and server.updates() == [] and counters.param_rejects == 0
