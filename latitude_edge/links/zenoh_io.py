"""The daemon's Zenoh side: session, camera frames in, pose out, status queryable, liveliness.

- Frames: a ``RingChannel(1)`` subscriber polled with ``try_recv``; Zenoh drops the older sample
  when a newer one arrives, so the daemon only ever sees the newest frame (latest frame wins).
  A blocking ``recv()`` cannot be interrupted, hence the short polling sleeps.
- Pose: JSON on ``pose_key`` (congestion control DROP: a late pose is worthless).
- Status: a queryable on ``status_key`` answering JSON (``application/json``) from a thread of
  its own, so it answers while the pipeline is busy.
- Liveliness: a token on ``liveliness_key`` for as long as the session lives.

Non-finite floats are sent as JSON ``null``.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from ..config import ZenohSection

_POLL_S = 0.002
_QUERY_POLL_S = 0.01


def session_config(cfg: ZenohSection) -> zenoh.Config:
    """The Zenoh config: ``cfg.config_file`` (json5) if set, then ``mode``/``listen``/``connect``/scouting.

    Empty ``listen``/``connect`` keep the file's (or Zenoh's default) endpoints.
    """
    try:
        conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    except Exception as e:  # zenoh raises its own ZError for unreadable/invalid files
        raise ValueError(f"[zenoh] config_file {cfg.config_file!r}: {e}") from None
    conf.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    return conf


def to_json_bytes(obj: Any) -> bytes:
    """Strict JSON (non-finite floats -> null) as UTF-8 bytes."""
    return json.dumps(_finite(obj), allow_nan=False, separators=(",", ":")).encode()


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


class FrameSubscriber:
    """Newest-sample-only subscriber on ``key`` (``RingChannel(1)``)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))

    def take(self, timeout_s: float, stop: threading.Event | None = None) -> zenoh.Sample | None:
        """The newest sample, waiting up to ``timeout_s`` (returns early when ``stop`` is set)."""
        deadline = time.monotonic() + timeout_s
        while True:
            sample = self._sub.try_recv()
            if sample is not None or time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                return sample
            time.sleep(_POLL_S)

    def close(self) -> None:
        """Undeclare the subscriber."""
        self._sub.undeclare()


class PosePublisher:
    """Publishes pose dictionaries as JSON on ``key``."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._pub = session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON,
                                              congestion_control=zenoh.CongestionControl.DROP,
                                              priority=zenoh.Priority.REAL_TIME, express=True)

    def publish(self, pose: dict[str, Any]) -> None:
        """Send one pose (see ``docs/daemon.md`` for the fields)."""
        self._pub.put(to_json_bytes(pose))

    def close(self) -> None:
        """Undeclare the publisher."""
        self._pub.undeclare()


class StatusQueryable:
    """Answers queries on ``key`` with ``provider()`` as JSON, from a thread of its own."""

    def __init__(self, session: zenoh.Session, key: str, provider: Callable[[], dict[str, Any]]) -> None:
        self._queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(16))
        self._provider = provider
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="latitude-status", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            query = self._queryable.try_recv()
            if query is None:
                time.sleep(_QUERY_POLL_S)
                continue
            with query:
                query.reply(query.key_expr, to_json_bytes(self._provider()), encoding=zenoh.Encoding.APPLICATION_JSON)

    def close(self) -> None:
        """Stop answering and undeclare."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._queryable.undeclare()


class ZenohLinks:
    """Everything the daemon declares on one session; a context manager that undeclares it all."""

    def __init__(self, cfg: ZenohSection, frames_key: str, status_provider: Callable[[], dict[str, Any]]) -> None:
        self.session = zenoh.open(session_config(cfg))
        try:
            self.frames = FrameSubscriber(self.session, frames_key)
            self.pose = PosePublisher(self.session, cfg.pose_key)
            self.status = StatusQueryable(self.session, cfg.status_key, status_provider)
            self._token = self.session.liveliness().declare_token(cfg.liveliness_key)
        except Exception:
            self.session.close()
            raise

    def close(self) -> None:
        """Undeclare the token first (observers see us go at once), then close the session."""
        self._token.undeclare()
        self.status.close()
        self.pose.close()
        self.frames.close()
        self.session.close()

    def __enter__(self) -> "ZenohLinks":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
