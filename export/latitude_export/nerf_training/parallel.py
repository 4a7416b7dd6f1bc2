"""Several cells trained at once, one worker process per group of cells.

Two-core numbers (seed-0 survey, 2x2 edge cells, 512 rays x 16 samples, bf16, December 2026):
one process with two torch threads trained 27.5 steps/s; two processes with one thread each
21.5 steps/s each, 1.56x the steps per second, because one cell's batch of 8192 samples does
not keep two threads busy. Each worker builds its own rays at one thread (53 s against 38 s
for the one process). Workers are spawned (not forked: the parent's OpenMP pool does not survive a fork), each
loads the dataset and builds the same rays (:func:`~.trainer.build_cell_rays` is deterministic),
then trains its cells (``c = k, k + N, ...`` for worker k of N) with :func:`~.trainer.train_cell`,
which writes only that cell's files. Progress, log lines and each finished cell's record come
back over a queue; a worker's exception or death stops the others and is raised here. A worker
whose trainer dies without stopping it (SIGTERM or SIGKILL skips the clean-up) exits on its own
(:func:`~latitude_edge.parent_watch.watch_parent`), so no orphan keeps training.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_module
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from latitude_edge.dataset import Dataset, load_dataset
from latitude_edge.maps.description import MapDescription
from latitude_edge.parent_watch import watch_parent

from .trainer import SectionTimer, TrainSettings, build_cell_rays, status_line, train_cell

#: Seconds between checks that every worker is still alive while no message arrives.
_POLL_S = 0.5
#: Exit status of a worker that found its trainer gone.
ORPHANED_EXIT = 3


def train_in_workers(dataset: Dataset, description: MapDescription, out_dir: Path, settings: TrainSettings,
                     cells: list[int], workers: int, log: Callable[[str], None]
                     ) -> tuple[dict[int, dict[str, Any]], dict[str, float]]:
    """Train ``cells`` of ``description`` in ``workers`` processes (worker k takes every
    ``workers``-th cell of the list from the k-th).

    Returns ``(records by cell, ray-building seconds per section summed over the workers)``.
    Raises ``RuntimeError`` naming the cell when a worker fails (its traceback in the message)
    or dies without a word (e.g. killed for memory).
    """
    n_cells = len(cells)
    workers = max(1, min(workers, n_cells))
    threads = max(1, torch.get_num_threads() // workers)
    ctx = mp.get_context("spawn")
    messages = ctx.Queue()
    procs = [ctx.Process(target=_worker_main, name=f"train-cells-{k}",
                         args=(k, str(dataset.root), description.to_dict(), settings, cells[k::workers],
                               str(out_dir), threads, messages, os.getpid()))
             for k in range(workers)]
    log(f"training {n_cells} cells in {workers} worker processes, {threads} torch thread(s) each")
    records: dict[int, dict[str, Any]] = {}
    build_s: dict[str, float] = {}
    status: dict[int, tuple[int, float]] = {}
    finished: set[int] = set()
    t0, steps0 = time.perf_counter(), None
    silent_exit = False
    try:
        for p in procs:
            p.start()
        while len(finished) < workers:
            try:
                message = messages.get(timeout=_POLL_S)
            except queue_module.Empty:
                # A worker's last messages can reach the pipe just after a get timed out: one more
                # wait before calling an exit without "finished" a failure.
                failure = _early_exit(procs, finished)
                if failure is not None and silent_exit:
                    raise RuntimeError(failure)
                silent_exit = failure is not None
                continue
            kind = message[0]
            if kind == "step":
                _, c, step, _loss, train_psnr = message
                status[c] = (step, train_psnr)
                done_steps = sum(s for s, _ in status.values()) + settings.iterations * len(records)
                if steps0 is None:
                    t0, steps0 = time.perf_counter(), done_steps
                rate = (done_steps - steps0) / max(time.perf_counter() - t0, 1e-9)
                left = settings.iterations * n_cells - done_steps
                running = "  ".join(f"cell {c + 1} {s}/{settings.iterations} {db:.1f} dB" for c, (s, db) in sorted(status.items()))
                status_line(f"{len(records)}/{n_cells} cells done  {running}  {rate:.1f} it/s  ETA {left / max(rate, 1e-9) / 60:.1f} min")
            elif kind == "log":
                print(file=sys.stderr)
                log(message[1])
            elif kind == "cell":
                _, c, record = message
                records[c] = record
                status.pop(c, None)
            elif kind == "built":
                for name, seconds in message[1].items():
                    build_s[name] = build_s.get(name, 0.0) + seconds
            elif kind == "finished":
                finished.add(message[1])
            elif kind == "error":
                _, k, cell, text = message
                raise RuntimeError(f"training worker {k} failed on cell {cell}:\n{text}")
        for p in procs:
            p.join()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join()
    print(file=sys.stderr)
    return records, build_s


def _early_exit(procs: list[mp.Process], finished: set[int]) -> str | None:
    """What went wrong with the first worker that exited without finishing, or ``None``."""
    for k, p in enumerate(procs):
        if k not in finished and p.exitcode is not None:
            how = (f"was killed by signal {-p.exitcode} (out of memory? each worker holds its own copy of the rays)"
                   if p.exitcode < 0 else f"exited with status {p.exitcode} (its error is printed above)")
            return f"training worker {k} {how} before finishing its cells"
    return None


def _worker_main(k: int, root: str, description: dict[str, Any], settings: TrainSettings, cells: list[int], out_dir: str,
                 threads: int, messages: Any, trainer_pid: int) -> None:
    """Entry point of worker ``k``: rays, then its cells; every outcome goes onto ``messages``.
    Exits at once with :data:`ORPHANED_EXIT` when process ``trainer_pid`` stops being its parent."""
    watch_parent(threading.Event(), lambda: os._exit(ORPHANED_EXIT), parent=trainer_pid)
    cell = None
    try:
        torch.set_num_threads(threads)
        desc = MapDescription.from_dict(description, "map")
        timer = SectionTimer()
        dataset = load_dataset(Path(root), appearance_groups=desc.appearance_groups)
        rays = build_cell_rays(dataset, desc, settings, timer, log=lambda m: None, show=False)
        messages.put(("built", dict(timer.seconds)))
        for cell in cells:
            record = train_cell(cell, rays, desc, settings, Path(out_dir),
                                lambda c, s, loss, p: messages.put(("step", c, s, loss, p)),
                                lambda m: messages.put(("log", m)))
            messages.put(("cell", cell, record))
        messages.put(("finished", k))
    except BaseException:  # reported to the parent, which stops the run
        messages.put(("error", k, cell, traceback.format_exc()))
