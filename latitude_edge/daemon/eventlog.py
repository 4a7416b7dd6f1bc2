"""Rate-limited structured logging: named events with fields, as text or JSON lines.

An event is ``(level, name, fields)``. :class:`EventLog` emits each ``(name, reason)`` pair at
most once per ``rate_limit_s`` and adds ``suppressed=N`` (how many were swallowed since) to the
next one that gets through, so a flood of bad frames costs one line per period. The
``logging`` records carry the fields in ``record.fields``; :func:`configure_logging` installs
a text (``ts LEVEL name k=v ...``) or JSON-lines formatter on the ``latitude_edge`` logger.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Callable
from typing import IO, Any

_LOGGER_NAME = "latitude_edge"


class JsonLinesFormatter(logging.Formatter):
    """One JSON object per line: ``ts`` (UNIX seconds), ``level``, ``event``, then the fields."""

    def format(self, record: logging.LogRecord) -> str:
        out = {"ts": round(record.created, 6), "level": record.levelname.lower(), "event": record.getMessage()}
        out.update(getattr(record, "fields", {}))
        if record.exc_info:
            out["traceback"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str, separators=(",", ":"))


class TextFormatter(logging.Formatter):
    """``2026-12-13T11:06:00.123 WARNING frame_rejected reason=oversize bytes=104857600``."""

    def format(self, record: logging.LogRecord) -> str:
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(record.created)) + f".{int(record.msecs):03d}"
        fields = " ".join(f"{k}={v}" for k, v in getattr(record, "fields", {}).items())
        line = f"{ts} {record.levelname} {record.getMessage()}" + (f" {fields}" if fields else "")
        return line + ("\n" + self.formatException(record.exc_info) if record.exc_info else "")


def configure_logging(level: str = "info", fmt: str = "text", stream: IO[str] | None = None) -> logging.Logger:
    """Send ``latitude_edge`` records to ``stream`` (stderr) as ``text`` or ``json`` lines."""
    logger = logging.getLogger(_LOGGER_NAME)
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonLinesFormatter() if fmt == "json" else TextFormatter())
    logger.addHandler(handler)
    logger.setLevel(level.upper())
    logger.propagate = False
    return logger


class EventLog:
    """Named, rate-limited events on a logger (thread-safe)."""

    def __init__(self, logger: logging.Logger | None = None, rate_limit_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._logger = logger or logging.getLogger(_LOGGER_NAME)
        self._rate_limit_s = rate_limit_s
        self._clock = clock
        self._lock = threading.Lock()
        self._last: dict[tuple[str, str], float] = {}
        self._suppressed: dict[tuple[str, str], int] = {}

    def event(self, level: int, name: str, /, **fields: Any) -> bool:
        """Log ``name`` with ``fields`` unless the same ``(name, fields['reason'])`` was logged
        less than ``rate_limit_s`` ago; returns whether it was emitted."""
        if not self._logger.isEnabledFor(level):
            return False
        key = (name, str(fields.get("reason", "")))
        now = self._clock()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self._rate_limit_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return False
            self._last[key] = now
            suppressed = self._suppressed.pop(key, 0)
        if suppressed:
            fields["suppressed"] = suppressed
        self._logger.log(level, name, extra={"fields": fields})
        return True
