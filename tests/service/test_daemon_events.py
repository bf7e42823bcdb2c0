"""What the daemon says, alone: log channel, STATUSTEXT, and logging at the level of each
MAV_SEVERITY, with journald's <priority> prefix on the journal's stream."""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path
from typing import Any

import pytest

from protocols.generated import uavbrake as dialect
from service.daemon.events import Events
from service.runtime.journal import (
    LEVEL_BY_PRIORITY,
    JournalFormatter,
    is_journal_stream,
    log_to_stderr,
    logging_level,
)
from tests.service.support import FakeLink


class FakeRunLog:
    def __init__(self) -> None:
        self.events: list[tuple[float, int, str, str]] = []

    def write_event(self, t_s: float, severity: int, source: str, text: str) -> None:
        self.events.append((t_s, severity, source, text))


def _events(listener: Any = None) -> tuple[Events, list[FakeLink], FakeRunLog]:
    links, run_log = [FakeLink(), FakeLink()], FakeRunLog()
    return Events(links, run_log, lambda: 1.25, listener), links, run_log  # type: ignore[arg-type]


def test_severities_map_to_logging_levels() -> None:
    assert [logging_level(p) for p in range(8)] == [
        logging.CRITICAL, logging.CRITICAL, logging.CRITICAL, logging.ERROR, logging.WARNING,
        logging.INFO, logging.INFO, logging.DEBUG]
    assert dialect.MAV_SEVERITY_EMERGENCY == 0 and dialect.MAV_SEVERITY_DEBUG == 7
    assert set(LEVEL_BY_PRIORITY) == set(range(8))


def test_an_event_goes_to_the_log_every_link_and_logging(caplog: pytest.LogCaptureFixture
                                                         ) -> None:
    lines: list[str] = []
    events, links, run_log = _events(lines.append)
    with caplog.at_level(logging.DEBUG, logger="service.daemon"):
        events.say(dialect.MAV_SEVERITY_WARNING, "fault X (detail)", "fault")
        events.say(dialect.MAV_SEVERITY_NOTICE, "param KP = 2")
    assert run_log.events == [(1.25, 4, "fault", "fault X (detail)"),
                              (1.25, 5, "service", "param KP = 2")]
    for link in links:
        assert [(m.get_type(), m.severity, m.text) for m in link.sent] == [
            ("STATUSTEXT", 4, "fault X (detail)"), ("STATUSTEXT", 5, "param KP = 2")]
    assert lines == ["[   1.250] fault X (detail)", "[   1.250] param KP = 2"]
    assert [(r.name, r.levelno, r.getMessage(), r.priority) for r in caplog.records] == [
        ("service.daemon.events", logging.WARNING, "[   1.250] fault X (detail)", 4),
        ("service.daemon.events", logging.INFO, "[   1.250] param KP = 2", 5)]


def test_status_lines_and_records_stay_off_the_links(caplog: pytest.LogCaptureFixture) -> None:
    events, links, run_log = _events()
    with caplog.at_level(logging.DEBUG, logger="service.daemon"):
        events.warning("SCHED_FIFO 50 not permitted")
        events.record(dialect.MAV_SEVERITY_INFO, "counters", "loops=3")
    assert all(link.sent == [] for link in links)
    assert run_log.events == [(1.25, 6, "counters", "loops=3")]
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (logging.WARNING, "SCHED_FIFO 50 not permitted")]


def test_deferred_events_are_said_once() -> None:
    events, links, run_log = _events()
    events.defer(dialect.MAV_SEVERITY_WARNING, "said later", "signing")
    assert run_log.events == [] and links[0].sent == []
    events.say_deferred()
    events.say_deferred()
    assert run_log.events == [(1.25, 4, "signing", "said later")]


def _record(level: int, **extra: Any) -> logging.LogRecord:
    record = logging.LogRecord("x", level, __file__, 1, "text %s", ("here",), None)
    record.__dict__.update(extra)
    return record


def test_the_journal_format_carries_the_exact_priority() -> None:
    fmt = JournalFormatter()
    assert fmt.format(_record(logging.INFO, priority=5)) == "<5>text here"
    assert [fmt.format(_record(level)) for level in (
        logging.CRITICAL, logging.ERROR, logging.WARNING, logging.INFO, logging.DEBUG)] == [
        "<2>text here", "<3>text here", "<4>text here", "<6>text here", "<7>text here"]


def test_the_prefix_only_on_the_stream_systemd_named(tmp_path: Path) -> None:
    with (tmp_path / "err").open("w") as stream:
        st = os.fstat(stream.fileno())
        named = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert is_journal_stream(stream, named)
        assert not is_journal_stream(stream, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"})
        assert not is_journal_stream(stream, {"JOURNAL_STREAM": "garbage"})
        assert not is_journal_stream(stream, {})
        assert not is_journal_stream(io.StringIO(), named)
        root = logging.getLogger()
        level = root.level
        handler = log_to_stderr(logging.INFO, stream, named)
        try:
            logging.getLogger("service.daemon.test").warning("loud")
            logging.getLogger("service.daemon.test").debug("quiet")
        finally:
            root.removeHandler(handler)
            root.setLevel(level)
    assert (tmp_path / "err").read_text() == "<4>loud\n"
    plain = io.StringIO()
    handler = log_to_stderr(logging.INFO, plain, {})
    try:
        logging.getLogger("service.daemon.test").info("plain")
    finally:
        root.removeHandler(handler)
        root.setLevel(level)
    assert plain.getvalue() == "plain\n"
