"""This machine's measured fp32 matmul rate: the practical FLOP ceiling the other benchmarks
are compared with.

``C = A B`` with ``A`` (m, k) and ``B`` (k, n) float32 costs ``2 m n k`` FLOPs (m n k
multiply-adds). Each measurement makes one warm-up call, then repeats the call (into a
preallocated ``C``) until ``min_seconds`` have passed and at least ``min_calls`` were made; the
rate is taken from the median call (``best_gflops`` from the fastest). Timings on a shared
machine are noisy (another process can cost 3-5x): compare rates measured in the same run.

Threads: torch's are set in-process with ``torch.set_num_threads`` (restored afterwards);
numpy's BLAS fixes its thread count when it loads, so a numpy measurement runs in a child
Python with ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` set.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from .timing import time_calls

LIBRARIES = ("numpy", "torch")
#: Named (m, n, k) of the products that matter here: one field layer on a 2^14-point chunk (the
#: MLP chunk size) for the edge (128 wide) and paper (256 wide) fields, and the tracker's 8 x 8
#: normal equations over 2048 points.
SIZES: dict[str, tuple[int, int, int]] = {
    "field layer 128 (2^14 x 128 x 128)": (1 << 14, 128, 128),
    "field layer 256 (2^14 x 256 x 256)": (1 << 14, 256, 256),
    "normal equations (8 x 8 x 2048)": (8, 8, 2048),
}
_CHILD_TIMEOUT_S = 300.0
_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def matmul_flops(m: int, n: int, k: int) -> int:
    """FLOPs of an (m, k) x (k, n) product: one multiply and one add per m n k term."""
    for name, v in (("m", m), ("n", n), ("k", k)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"matmul {name}: expected a positive integer, got {v!r}")
    return 2 * int(m) * int(n) * int(k)


@dataclass(frozen=True)
class MatmulRate:
    """One measurement: ``library`` at ``threads`` threads on (m, k) x (k, n) float32;
    ``calls`` timed, their ``median_s`` and ``best_s`` seconds."""

    library: str
    threads: int
    m: int
    n: int
    k: int
    calls: int
    median_s: float
    best_s: float

    @property
    def flops(self) -> int:
        """FLOPs of one call (:func:`matmul_flops`)."""
        return matmul_flops(self.m, self.n, self.k)

    @property
    def gflops(self) -> float:
        """GFLOP/s of the median call."""
        return self.flops / self.median_s * 1e-9

    @property
    def best_gflops(self) -> float:
        """GFLOP/s of the fastest call."""
        return self.flops / self.best_s * 1e-9

    def to_dict(self) -> dict:
        """JSON-ready form, with ``flops``, ``gflops`` and ``best_gflops``."""
        return {**asdict(self), "flops": self.flops, "gflops": self.gflops, "best_gflops": self.best_gflops}


def time_matmul(library: str, m: int, n: int, k: int, min_seconds: float = 0.2, min_calls: int = 3,
                seed: int = 0) -> list[float]:
    """Seconds of each timed (m, k) x (k, n) float32 product in this process (threads as set);
    seeded standard-normal operands, one untimed warm-up call."""
    if library not in LIBRARIES:
        raise ValueError(f"matmul library: expected one of {list(LIBRARIES)}, got {library!r}")
    matmul_flops(m, n, k)
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((m, k), dtype=np.float32)
    b = rng.standard_normal((k, n), dtype=np.float32)
    c = np.empty((m, n), np.float32)
    if library == "torch":
        import torch

        ta, tb, tc = torch.from_numpy(a), torch.from_numpy(b), torch.from_numpy(c)
        call = lambda: torch.mm(ta, tb, out=tc)  # noqa: E731
    else:
        call = lambda: np.matmul(a, b, out=c)  # noqa: E731
    return time_calls(call, min_calls, min_seconds)


def measure_matmul(library: str, m: int, n: int, k: int, threads: int, min_seconds: float = 0.2,
                   min_calls: int = 3, seed: int = 0) -> MatmulRate:
    """Measure one product at ``threads`` threads (see the module docstring for how)."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"matmul threads: expected a positive integer, got {threads!r}")
    if library == "torch":
        import torch

        before = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            times = time_matmul(library, m, n, k, min_seconds, min_calls, seed)
        finally:
            torch.set_num_threads(before)
    else:
        times = _time_in_child(library, m, n, k, threads, min_seconds, min_calls, seed)
    return MatmulRate(library, threads, m, n, k, len(times), float(np.median(times)), float(min(times)))


def _time_in_child(library: str, m: int, n: int, k: int, threads: int, min_seconds: float, min_calls: int,
                   seed: int) -> list[float]:
    code = ("import json, sys; from latitude_edge.benchmark.matmul import time_matmul; "
            "print(json.dumps(time_matmul(*json.loads(sys.argv[1]))))")
    env = dict(os.environ, **{v: str(threads) for v in _THREAD_VARIABLES})
    args = json.dumps([library, m, n, k, min_seconds, min_calls, seed])
    out = subprocess.run([sys.executable, "-c", code, args], env=env, capture_output=True, text=True,
                         timeout=_CHILD_TIMEOUT_S)
    if out.returncode != 0:
        raise RuntimeError(f"matmul benchmark child ({library}, {threads} threads) failed: {out.stderr.strip()[-2000:]}")
    return [float(t) for t in json.loads(out.stdout.strip().splitlines()[-1])]


def measure_rates(sizes: Sequence[tuple[int, int, int]] = tuple(SIZES.values()), threads: Sequence[int] = (1, 2),
                  libraries: Sequence[str] = LIBRARIES, min_seconds: float = 0.2, min_calls: int = 3) -> list[MatmulRate]:
    """Every (library, threads, size) combination, libraries outermost."""
    return [measure_matmul(lib, m, n, k, t, min_seconds, min_calls) for lib in libraries for t in threads for m, n, k in sizes]


def peak(rates: Sequence[MatmulRate], threads: int, library: str | None = None) -> MatmulRate:
    """The highest median rate among ``rates`` at ``threads`` threads (of ``library`` if given)."""
    pool = [r for r in rates if r.threads == threads and (library is None or r.library == library)]
    if not pool:
        raise ValueError(f"matmul peak: no measurement at {threads} thread(s){'' if library is None else ' for ' + library}")
    return max(pool, key=lambda r: r.gflops)
