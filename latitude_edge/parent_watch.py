"""Ending a child process with its parent.

A process whose parent dies is re-parented (to init or a subreaper), so ``os.getppid()``
changes: :func:`watch_parent` polls it on a daemon thread. Used by ``serve --exit-with-parent``
and by map-training workers, which a SIGTERM or SIGKILL of the trainer would otherwise leave
training on their own (two orphaned workers kept both cores busy for 10 minutes in session 14).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable

#: How often the parent is looked at (seconds).
PARENT_CHECK_S = 0.5


def watch_parent(stop: threading.Event, on_exit: Callable[[], None], period_s: float = PARENT_CHECK_S,
                 parent: int | None = None) -> threading.Thread:
    """Set ``stop`` (after ``on_exit()``) once the parent process ``parent`` (default: the
    current parent) is no longer this process's parent. Pass ``parent`` when the parent may
    already have died before the call. A daemon thread; it ends with ``stop``."""
    expected = os.getppid() if parent is None else parent

    def watch() -> None:
        while True:
            if os.getppid() != expected:
                on_exit()
                stop.set()
                return
            if stop.wait(period_s):
                return
    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread
