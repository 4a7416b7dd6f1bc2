"""Resumable trial log: ``trials.jsonl`` in the report directory, one finished trial per line.

The first line holds the run's plan settings (``{"plan": {...}}``); a later run into the same
directory resumes (reuses the logged trials) only when its settings are equal, and refuses
otherwise, naming the first differing key. A line cut short by an interrupted write is dropped.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .records import TrialRecord

JOURNAL_FILE = "trials.jsonl"


class TrialJournal:
    """Append-only log of :class:`TrialRecord` under ``out_dir`` for a run with ``plan`` settings
    (JSON-ready; equal settings mean the same trials with the same results)."""

    def __init__(self, out_dir: Path, plan: dict[str, Any]) -> None:
        self.path = Path(out_dir) / JOURNAL_FILE
        self.plan = json.loads(json.dumps(plan))
        self.done: dict[str, TrialRecord] = {}
        if self.path.is_file() and self.path.stat().st_size > 0:
            self._read()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps({"plan": self.plan}) + "\n")

    def _read(self) -> None:
        lines = self.path.read_text().splitlines()
        try:
            head = json.loads(lines[0])["plan"]
        except (json.JSONDecodeError, KeyError, TypeError):
            raise ValueError(f"{self.path}: line 1: expected {{\"plan\": {{...}}}} (a trial log of latitude-edge eval)") from None
        for key in sorted(set(head) | set(self.plan)):
            if head.get(key) != self.plan.get(key):
                raise ValueError(f"{self.path}: holds trials of another run (plan key {key!r}: {head.get(key)!r} there, "
                                 f"{self.plan.get(key)!r} now); use another --out or delete that file")
        for n, line in enumerate(lines[1:], 2):
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                if n == len(lines):  # an interrupted last write: drop it so that appends start on a new line
                    self.path.write_text("\n".join(lines[:-1]) + "\n")
                    continue
                raise ValueError(f"{self.path}: line {n}: not valid JSON") from None
            record = TrialRecord.from_dict(d, f"{self.path}: line {n}")
            self.done[record.spec.key] = record

    def append(self, record: TrialRecord) -> None:
        """Log one finished trial (flushed at once)."""
        with self.path.open("a") as f:
            f.write(json.dumps(record.to_dict()) + "\n")
        self.done[record.spec.key] = record
