"""The parameters alone: the shipped table against every controller and the service config,
the parameter protocol with scripted PARAM_* messages (PARAM_VALUE and the notes out), and the
store across a restart."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from protocols.errors import ConfigError
from protocols.generated import uavbrake as dialect
from service.config import ServiceConfig, load_service_config, override
from service.core import controllers
from service.daemon.counters import Counters
from service.daemon.param_store import ParamStore, reset
from service.daemon.param_table import (
    PARAM_ID_CHARS,
    ParamDef,
    ParamTable,
    legacy_name,
    load_definitions,
)
from service.daemon.params import ParamServer, ParamUpdate
from tests.service.support import FakeLink

SYSTEM_ID, COMPONENT_ID = 1, 191
CONTROLLER = "adaptive-optimal"
WARNING, NOTICE = dialect.MAV_SEVERITY_WARNING, dialect.MAV_SEVERITY_NOTICE


def _table(cfg: ServiceConfig | None = None, name: str = CONTROLLER) -> ParamTable:
    cfg = cfg or load_service_config()
    return ParamTable(name, controllers.controller_class(name), controllers.load_gains(name),
                      cfg)


def _server(*links: FakeLink, store: ParamStore | None = None
            ) -> tuple[ParamServer, Counters]:
    counters = Counters()
    return ParamServer(_table(), SYSTEM_ID, COMPONENT_ID, list(links), counters, store), \
        counters


def _set(server: ParamServer, link: FakeLink, name: str, value: float) -> None:
    server.handle(link, dialect.MAVLink_param_set_message(
        SYSTEM_ID, COMPONENT_ID, name.encode(), value, dialect.MAV_PARAM_TYPE_REAL32))


def _values(link: FakeLink) -> list[tuple[str, float]]:
    return [(m.param_id, m.param_value) for m in link.sent if m.get_type() == "PARAM_VALUE"]


@pytest.mark.parametrize("name", controllers.names())
def test_every_controller_gets_a_parameter_for_every_numeric_gain(name: str) -> None:
    table = _table(name=name)
    gains = controllers.load_gains(name)
    numeric = {f.name for f in dataclasses.fields(gains)
               if isinstance(getattr(gains, f.name), int | float)}
    assert {p.definition.gain for p in table.params.values() if p.definition.gain} == numeric
    for param in table.params.values():
        assert param.min <= param.default <= param.max, param.name
    cls = controllers.controller_class(name)
    frozen = getattr(cls, "CONSTRUCTION_GAINS", frozenset())
    assert {p.definition.gain for p in table.params.values() if p.definition.restart} - {""} \
        == numeric & frozen


def test_names_carry_the_prefix_fit_sixteen_characters_and_every_refusal_fits_a_statustext(
        ) -> None:
    defs = load_definitions()
    assert len({d.name for d in defs}) == len(defs)
    for d in defs:
        assert d.name.startswith("BRK_") and len(d.name) <= PARAM_ID_CHARS
    table = _table()
    for param in table.params.values():
        for value in (param.min - 1.0, param.max * 10.0 + 1.0, float("nan")):
            why = param.refusal(value)
            assert why is not None and why.startswith(f"{param.name} = ") and len(why) <= 50


def test_the_range_replaces_the_factor_of_ten() -> None:
    table = _table()
    assert table.refusal("BRK_SLIP_MAX", 7.0) == "BRK_SLIP_MAX = 7 refused: max 0.6"
    assert table.refusal("BRK_SLIP_MAX", 0.9) == "BRK_SLIP_MAX = 0.9 refused: max 0.6"
    assert table.refusal("BRK_SLIP_MAX", 0.3) is None
    assert table.refusal("BRK_K1", 0.0) == "BRK_K1 = 0 refused: min 0.1"
    assert table.refusal("BRK_BANK_SIZE", 8.5) == "BRK_BANK_SIZE = 8.5 refused: not whole"
    assert table.refusal("BRK_CURRENT_MAX", 41.0) == \
        "BRK_CURRENT_MAX = 41 refused: config max 40"
    # A service setting is checked with the config's rules across keys: at 100 Hz the
    # command validity of 8 ms is less than two periods.
    cfg = override(load_service_config(), can={"command_validity_s": 0.008})
    why = _table(cfg).refusal("BRK_LOOP_HZ", 100.0)
    assert why is not None and "command_validity_s" in why


def test_a_broken_table_names_the_parameter() -> None:
    cfg = load_service_config()
    gains = controllers.load_gains("pid")
    cls = controllers.controller_class("pid")
    good = [d for d in load_definitions() if d.gain != "ki_n_per_m"]
    with pytest.raises(ConfigError, match="ki_n_per_m have no parameter"):
        ParamTable("pid", cls, gains, cfg, good)
    live_k1 = ParamDef("BRK_EST_TC", "s", 0.002, 10.0, "x", "g", restart=False,
                       gain="filter_time_constant_s")
    defs = [live_k1 if d.name == "BRK_EST_TC" else d for d in load_definitions()]
    with pytest.raises(ConfigError, match=r"BRK_EST_TC .* must have restart = true"):
        _table_with(defs)


def _table_with(defs: list[ParamDef]) -> ParamTable:
    return ParamTable(CONTROLLER, controllers.controller_class(CONTROLLER),
                      controllers.load_gains(CONTROLLER), load_service_config(), defs)


def test_list_and_read_answer_on_the_asking_link_by_name_index_and_previous_name() -> None:
    asking, other = FakeLink(), FakeLink()
    server, _ = _server(asking, other)
    ids = server.table.ids
    server.handle(asking, dialect.MAVLink_param_request_list_message(SYSTEM_ID, COMPONENT_ID))
    assert [m.param_index for m in asking.sent] == list(range(len(ids)))
    assert {m.param_count for m in asking.sent} == {len(ids)}
    asking.sent.clear()
    for raw, index in ((b"BRK_K1", -1), (b"", 2), (b"K1_PER_S", -1), (b"NO_SUCH", -1)):
        server.handle(asking, dialect.MAVLink_param_request_read_message(
            SYSTEM_ID, COMPONENT_ID, raw, index))
    assert [m for m, _ in _values(asking)] == ["BRK_K1", ids[2], "BRK_K1"]
    assert other.sent == []
    assert server.updates() == [ParamUpdate(NOTICE, "param K1_PER_S is now BRK_K1")]


def test_a_live_set_is_queued_once_with_the_gains_and_answered_on_every_link() -> None:
    asking, other = FakeLink(), FakeLink()
    server, counters = _server(asking, other)
    _set(server, asking, "BRK_K1", 45.0)
    (update,) = server.updates()
    assert update.text == "param BRK_K1 = 45" and update.gains.k1_per_s == 45.0
    assert server.updates() == []
    assert _values(asking) == _values(other) == [("BRK_K1", 45.0)]
    assert counters.param_rejects == 0


def test_a_refused_set_is_explained_counted_and_answered_with_the_value_in_force() -> None:
    asking = FakeLink()
    server, counters = _server(asking)
    _set(server, asking, "BRK_SLIP_MAX", 7.0)
    assert server.updates() == [ParamUpdate(WARNING, "BRK_SLIP_MAX = 7 refused: max 0.6")]
    assert counters.param_rejects == 1
    assert _values(asking) == [("BRK_SLIP_MAX", pytest.approx(0.5))]


def test_a_previous_name_sets_the_new_one_and_names_the_replacement() -> None:
    asking = FakeLink()
    server, _ = _server(asking)
    old = legacy_name("hold_force_gain_apn")
    assert old == "HOLD_FORCE_GAIN_"
    _set(server, asking, old, 0.02)
    notes = server.updates()
    assert notes[0] == ParamUpdate(NOTICE, "param HOLD_FORCE_GAIN_ is now BRK_HOLD_KP")
    assert notes[1].text == "param BRK_HOLD_KP = 0.02"
    assert notes[1].gains.hold_force_gain_apn == pytest.approx(0.02)
    assert _values(asking) == [("BRK_HOLD_KP", pytest.approx(0.02))]


def test_a_restart_parameter_needs_a_store_and_then_waits_for_the_next_start(
        tmp_path: Path) -> None:
    asking = FakeLink()
    server, counters = _server(asking)
    _set(server, asking, "BRK_LOOP_HZ", 1000.0)
    assert server.updates() == [ParamUpdate(WARNING,
                                            "BRK_LOOP_HZ = 1000 refused: no param_file")]
    assert counters.param_rejects == 1
    path = tmp_path / "params.json"
    server, counters = _server(asking, store=ParamStore(path))
    asking.sent.clear()
    _set(server, asking, "BRK_LOOP_HZ", 1000.0)
    _set(server, asking, "BRK_K1", 45.0)
    notes = server.updates()
    assert notes[0] == ParamUpdate(NOTICE, "param BRK_LOOP_HZ = 1000 at next start")
    assert notes[1].gains.k1_per_s == 45.0
    assert _values(asking) == [("BRK_LOOP_HZ", 1000.0), ("BRK_K1", 45.0)]
    assert server.table.config.loop.rate_hz == 500.0  # in force until the restart
    stored = json.loads(path.read_text())
    assert stored["service"] == {"BRK_LOOP_HZ": 1000.0}
    assert stored["controllers"] == {CONTROLLER: {"BRK_K1": 45.0}}
    assert not list(tmp_path.glob("*.tmp"))
    # The next start: both are in force.
    table = _table()
    values, warnings = ParamStore(path).load(CONTROLLER)
    assert table.apply_stored(values) == (2, []) and warnings == []
    assert table.config.loop.rate_hz == 1000.0 and table.gains.k1_per_s == 45.0
    assert table.value("BRK_LOOP_HZ") == 1000.0
    assert table.params["BRK_LOOP_HZ"].default == 500.0
    assert reset(path) and not path.exists() and not reset(path)


def test_a_store_keeps_another_controllers_values(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"format": "uavbrake-params", "version": 1,
                                "controllers": {"pid": {"BRK_PID_KP": 600.0}},
                                "service": {}}))
    store = ParamStore(path)
    assert store.load(CONTROLLER) == ({}, [])
    store.save(CONTROLLER, "BRK_K1", 45.0, service_setting=False)
    assert json.loads(path.read_text())["controllers"] == {
        "pid": {"BRK_PID_KP": 600.0}, CONTROLLER: {"BRK_K1": 45.0}}


@pytest.mark.parametrize("text, warning", [
    ("{not json", "not JSON"),
    ('{"format": "other", "version": 1}', "not a uavbrake-params version 1 file"),
    ('{"format": "uavbrake-params", "version": 1, "controllers": [], "service": {}}',
     "'controllers' is not an object"),
])
def test_a_corrupt_store_is_skipped_with_a_warning(tmp_path: Path, text: str,
                                                   warning: str) -> None:
    path = tmp_path / "params.json"
    path.write_text(text)
    values, warnings = ParamStore(path).load(CONTROLLER)
    assert values == {} and len(warnings) == 1 and warning in warnings[0]


def test_bad_stored_values_are_skipped_one_by_one() -> None:
    table = _table()
    applied, warnings = table.apply_stored({
        "BRK_K1": 45.0, "BRK_SLIP_MAX": 0.9, "BRK_NO_SUCH": 1.0, "BRK_K2": "fast",
        "K2_PER_S": 120.0})
    assert applied == 2 and table.gains.k1_per_s == 45.0 and table.gains.k2_per_s == 120.0
    assert warnings == ["stored parameter BRK_K2 skipped: 'fast' is not a number",
                        "stored parameter BRK_NO_SUCH skipped: no such parameter",
                        "stored parameter BRK_SLIP_MAX = 0.9 refused: max 0.6; skipped"]


def test_an_unwritable_store_refuses_a_restart_parameter_and_keeps_a_live_set(
        tmp_path: Path) -> None:
    asking = FakeLink()
    server, counters = _server(asking, store=ParamStore(tmp_path / "missing" / "params.json"))
    _set(server, asking, "BRK_LOOP_HZ", 1000.0)
    _set(server, asking, "BRK_K1", 45.0)
    notes = server.updates()
    assert notes[0].severity == WARNING and notes[0].text.startswith(
        "BRK_LOOP_HZ = 1000 refused: not stored (parameter file")
    assert notes[1].text == "param BRK_K1 = 45" and notes[1].gains.k1_per_s == 45.0
    assert notes[2].severity == WARNING and notes[2].text.startswith("param BRK_K1 not stored")
    assert counters.param_rejects == 1
    assert _values(asking) == [("BRK_LOOP_HZ", 500.0), ("BRK_K1", 45.0)]


def test_messages_for_another_component_or_an_unknown_name_are_ignored() -> None:
    asking = FakeLink()
    server, counters = _server(asking)
    server.handle(asking, dialect.MAVLink_param_request_list_message(SYSTEM_ID, 1))
    server.handle(asking, dialect.MAVLink_param_set_message(
        2, COMPONENT_ID, b"BRK_K1", 45.0, dialect.MAV_PARAM_TYPE_REAL32))
    _set(server, asking, "WINDOW", 9.0)
    assert asking.sent == [] and server.updates() == [] and counters.param_rejects == 0
