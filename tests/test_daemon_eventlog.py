"""Rate-limited structured logging, text and JSON lines."""

from __future__ import annotations

import io
import json
import logging

from latitude_edge.daemon.eventlog import EventLog, configure_logging


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_json_lines_and_rate_limit_with_suppressed_count() -> None:
    stream = io.StringIO()
    logger = configure_logging("info", "json", stream)
    clock = FakeClock()
    log = EventLog(logger, rate_limit_s=5.0, clock=clock)
    assert log.event(logging.WARNING, "frame_rejected", reason="oversize", bytes=104857600)
    for _ in range(10):
        clock.t += 0.1
        assert not log.event(logging.WARNING, "frame_rejected", reason="oversize", bytes=1)
    assert log.event(logging.WARNING, "frame_rejected", reason="stale", age_ms=900.0)  # another reason: own budget
    clock.t += 5.0
    assert log.event(logging.WARNING, "frame_rejected", reason="oversize", bytes=2)
    lines = [json.loads(line) for line in stream.getvalue().splitlines()]
    assert [(d["event"], d["reason"]) for d in lines] == [("frame_rejected", "oversize"), ("frame_rejected", "stale"), ("frame_rejected", "oversize")]
    assert lines[0]["level"] == "warning" and lines[0]["bytes"] == 104857600 and "suppressed" not in lines[0]
    assert lines[2]["suppressed"] == 10 and isinstance(lines[2]["ts"], float)


def test_text_format_and_levels() -> None:
    stream = io.StringIO()
    logger = configure_logging("warning", "text", stream)
    log = EventLog(logger, rate_limit_s=0.0)
    assert not log.event(logging.INFO, "status", state="TRACKING")  # below the level: not even counted
    assert log.event(logging.ERROR, "localiser_error", reason="ValueError", error="boom")
    line = stream.getvalue().strip()
    assert " ERROR localiser_error reason=ValueError error=boom" in line
    try:
        raise RuntimeError("link failed")
    except RuntimeError:
        logger.exception("daemon_failed", extra={"fields": {"error": "link failed"}})
    assert "Traceback" in stream.getvalue() and "RuntimeError: link failed" in stream.getvalue()
