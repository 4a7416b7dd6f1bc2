"""Keyframe rays rendered in a separate process, so that the daemon thread's tracking does not
share the Python interpreter lock with the renders.

A keyframe render is a few hundred small torch calls driven from Python; on the keyframe
worker *thread* it holds the interpreter lock between them, and the daemon thread's tracking
(many small numpy calls) waits for it. Measured on the 2-vCPU development machine: one
alignment took 11.2 ms (median) alone, 22.0 ms while a render ran on a thread, 10.3 ms while
it ran in a process; in demo flights the worker thread's renders took 1.4-2.0 times their
CPU time in wall clock.

:class:`RenderProcess` starts a Python interpreter running this module's server with the tile
pack and the keyframe samples (``python -c`` calling :func:`main`) and talks to it over its
stdin / stdout, one request at a time: a render (tiles, camera, metric DRB c2w (3, 4), pixels
``uv`` (N, 2), appearance, field precision; the reply: ``rgb`` (N, 3) and ``depth_m`` (N,)
float64, through :func:`~.keyframes.field_pixels` as in the daemon) or a load of tiles
(:meth:`RenderProcess.load`); a reply may be an error instead. The caller (the
keyframe worker) sends a keyframe chunk by chunk, so cancellation between chunks works as on
a thread. The process has its own tile cache of the same memory budget, and runs at a lower
priority (:data:`RENDER_NICENESS`): a keyframe can wait, a frame cannot.

Wire format, both ways, no pickle: an 8-byte little-endian header length, a UTF-8 JSON header,
then the payload bytes the header announces (``payload_bytes``: float64 little-endian arrays
back to back). Replies carry the server's cumulative CPU seconds (``cpu_s``). A tile that
cannot be loaded comes back as :class:`~latitude_edge.maps.manifest.TilePackError` with the
server's message; any other failure, a dead process or a broken pipe as
:class:`RenderProcessError`; after one the process is restarted on the next request.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..camera import PinholeCamera
from ..maps.manifest import TilePackError

#: Niceness the server adds to its own: under CPU contention the daemon thread's tracking (every
#: frame) goes first and keyframe renders take what is left (a render may wait; a frame may not).
RENDER_NICENESS = 5
#: Seconds the server may take to import torch and open the tile pack.
STARTUP_TIMEOUT_S = 120.0
_LENGTH = struct.Struct("<Q")
_MAX_HEADER = 1 << 20


class RenderProcessError(RuntimeError):
    """The render process failed, died or sent something malformed."""


@dataclass(frozen=True)
class RenderServerSettings:
    """What the server opens: the tile pack ``map_dir`` with a cache of ``tile_cache_bytes``,
    footprints capped at ``max_footprint_m``, keyframe ``samples`` (coarse, fine; ``None``: the
    map's), ``torch_threads`` intra-op threads."""

    map_dir: Path
    tile_cache_bytes: int
    max_footprint_m: float
    samples: tuple[int | None, int | None]
    torch_threads: int

    def argv(self) -> list[str]:
        coarse, fine = ("map" if s is None else str(s) for s in self.samples)
        # -c, not -m: the package imports this module, and runpy warns when it runs a module already imported.
        return [sys.executable, "-c", "from latitude_edge.pipeline.render_process import main; main()", "--map", str(self.map_dir),
                "--tile-cache-bytes", str(self.tile_cache_bytes), "--max-footprint-m", repr(self.max_footprint_m),
                "--samples", coarse, fine, "--torch-threads", str(self.torch_threads)]


def write_message(stream: BinaryIO, header: dict[str, Any], arrays: tuple[np.ndarray, ...] = ()) -> None:
    """One message: header (JSON) and ``arrays`` as float64 little-endian, back to back."""
    payload = b"".join(np.ascontiguousarray(a, dtype="<f8").tobytes() for a in arrays)
    text = json.dumps({**header, "payload_bytes": len(payload)}, separators=(",", ":")).encode()
    stream.write(_LENGTH.pack(len(text)) + text + payload)
    stream.flush()


def read_message(stream: BinaryIO) -> tuple[dict[str, Any], bytes] | None:
    """The next message's header and payload; ``None`` at a clean end of stream; ``RenderProcessError``
    for a truncated or malformed one."""
    raw = stream.read(_LENGTH.size)
    if not raw:
        return None
    if len(raw) != _LENGTH.size:
        raise RenderProcessError("render process: truncated message length")
    (length,) = _LENGTH.unpack(raw)
    if length > _MAX_HEADER:
        raise RenderProcessError(f"render process: header of {length} bytes (at most {_MAX_HEADER})")
    text = stream.read(length)
    if len(text) != length:
        raise RenderProcessError("render process: truncated message header")
    try:
        header = json.loads(text)
        size = int(header["payload_bytes"])
    except (ValueError, KeyError, TypeError) as e:
        raise RenderProcessError(f"render process: malformed header ({e})") from None
    payload = stream.read(size)
    if len(payload) != size:
        raise RenderProcessError("render process: truncated message payload")
    return header, payload


def _arrays(payload: bytes, shapes: list[tuple[int, ...]]) -> list[np.ndarray]:
    """Split ``payload`` into float64 arrays of ``shapes``; ``RenderProcessError`` on a size mismatch."""
    sizes = [int(np.prod(s)) for s in shapes]
    if len(payload) != 8 * sum(sizes):
        raise RenderProcessError(f"render process: payload of {len(payload)} bytes, expected {8 * sum(sizes)}")
    flat = np.frombuffer(payload, dtype="<f8")
    out, start = [], 0
    for shape, n in zip(shapes, sizes):
        out.append(flat[start:start + n].reshape(shape).astype(np.float64))
        start += n
    return out


class RenderProcess:
    """Client of one render server process (see the module docstring); thread-safe, one request at a time."""

    def __init__(self, settings: RenderServerSettings) -> None:
        self.settings = settings
        self._lock = threading.Lock()
        self._proc: subprocess.Popen[bytes] | None = None
        self._cpu_base = 0.0  # CPU seconds of servers that have exited
        self._cpu_s = 0.0
        self.restarts = 0
        self._start()

    @property
    def cpu_s(self) -> float:
        """CPU seconds the render servers have used so far (as of their last replies)."""
        return self._cpu_base + self._cpu_s

    def render_pixels(self, tiles: list[str], camera: PinholeCamera, c2w: np.ndarray, uv: np.ndarray,
                      appearance: Any, precision: str) -> tuple[np.ndarray, np.ndarray]:
        """``rgb`` (N, 3) and ``depth_m`` (N,) at pixels ``uv`` (N, 2) of ``camera`` at metric DRB ``c2w``
        (3, 4), through the keyframe renderer of ``tiles`` at field ``precision`` with ``appearance``
        (an embedding row, or a vector: torch or numpy)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if isinstance(appearance, (int, np.integer)):
            app: int | list[float] = int(appearance)
        else:  # a torch vector (the refinement's) or an array
            vector = appearance.detach().cpu().numpy() if hasattr(appearance, "detach") else appearance
            app = [float(v) for v in np.asarray(vector, dtype=np.float64).ravel()]
        header = {"op": "render", "tiles": list(tiles), "camera": [camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy],
                  "c2w": [float(v) for v in np.asarray(c2w, dtype=np.float64).ravel()], "appearance": app,
                  "precision": precision, "rays": len(uv)}
        rgb, depth = _arrays(self._exchange(header, (uv,)), [(len(uv), 3), (len(uv),)])
        return rgb, depth

    def load(self, tiles: list[str]) -> None:
        """Have the server load ``tiles`` (and build their renderer) ahead of the renders that need them."""
        self._exchange({"op": "load", "tiles": list(tiles)})

    def _exchange(self, header: dict[str, Any], arrays: tuple[np.ndarray, ...] = ()) -> bytes:
        """Send one request, return its reply's payload; raises the reply's error (see the module docstring)."""
        with self._lock:
            if self._proc is None or self._proc.poll() is not None:
                self._restart()
            try:
                write_message(self._proc.stdin, header, arrays)
                reply = read_message(self._proc.stdout)
            except (OSError, ValueError) as e:  # a broken pipe, or a closed stream
                self._fail(f"render process: {e}")
            except RenderProcessError as e:
                self._fail(str(e))
            if reply is None:
                self._fail(f"render process exited (code {self._proc.wait()})")
            head, payload = reply
            self._cpu_s = float(head.get("cpu_s", self._cpu_s))
        _raise_for(head, "render process")
        return payload

    def close(self) -> None:
        """End the server (closing its stdin), killing it if it does not exit within 5 s."""
        with self._lock:
            self._stop()

    def _start(self) -> None:
        env = {**os.environ, "OMP_NUM_THREADS": str(self.settings.torch_threads)}
        self._proc = subprocess.Popen(self.settings.argv(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self._cpu_s = 0.0
        ready = self._wait_ready()
        if ready is None or not ready[0].get("ok"):
            self._stop()
            _raise_for({"error": "exit", "message": "exited before it was ready"} if ready is None else ready[0],
                       f"render process for {self.settings.map_dir}")

    def _wait_ready(self) -> tuple[dict[str, Any], bytes] | None:
        result: list[tuple[dict[str, Any], bytes] | None | BaseException] = []
        reader = threading.Thread(target=lambda: result.append(_read_or_error(self._proc.stdout)), daemon=True)
        reader.start()
        reader.join(STARTUP_TIMEOUT_S)
        if not result:
            self._stop()
            raise RenderProcessError(f"render process: not ready within {STARTUP_TIMEOUT_S:.0f} s")
        if isinstance(result[0], BaseException):
            self._stop()
            raise RenderProcessError(str(result[0]))
        return result[0]

    def _restart(self) -> None:
        self._stop()
        self.restarts += 1
        self._start()

    def _fail(self, message: str) -> None:
        """Record a dead or confused server (restarted on the next request) and raise."""
        self._stop()
        raise RenderProcessError(message)

    def _stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        self._cpu_base += self._cpu_s
        self._cpu_s = 0.0
        try:
            proc.stdin.close()
        except OSError:
            pass
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()


def _raise_for(head: dict[str, Any], context: str) -> None:
    """Raise the error a reply header reports (``TilePackError`` as itself), if any."""
    if head.get("ok"):
        return
    message = str(head.get("message", "unknown error"))
    if head.get("error") == "TilePackError":
        raise TilePackError(message)
    raise RenderProcessError(f"{context}: {head.get('error')}: {message}")


def _reply(stream: BinaryIO, arrays: tuple[np.ndarray, ...] = (), error: Exception | None = None) -> None:
    """The server's reply: ok with ``arrays``, or ``error`` by type name and message; with its CPU seconds."""
    status = {"ok": True} if error is None else {"ok": False, "error": type(error).__name__, "message": str(error)}
    write_message(stream, {**status, "cpu_s": time.process_time()}, arrays)


def _read_or_error(stream: BinaryIO) -> tuple[dict[str, Any], bytes] | None | BaseException:
    try:
        return read_message(stream)
    except Exception as e:  # handed to the waiting thread
        return e


def serve(settings: RenderServerSettings, stdin: BinaryIO, stdout: BinaryIO) -> None:
    """The server loop: open the pack, say ready, answer requests until stdin ends."""
    import torch

    from ..maps.tile_pack import TileStore
    from .keyframes import field_pixels
    from .map_view import MapView

    torch.set_num_threads(settings.torch_threads)
    os.nice(RENDER_NICENESS)
    try:
        view = MapView(TileStore(settings.map_dir, settings.tile_cache_bytes), settings.max_footprint_m, settings.samples)
    except Exception as e:
        _reply(stdout, error=e)
        return
    _reply(stdout)
    while (message := read_message(stdin)) is not None:
        header, payload = message
        try:
            _, renderer = view.renderers(list(header["tiles"]))
            if header["op"] == "load":
                _reply(stdout)
                continue
            (uv,) = _arrays(payload, [(int(header["rays"]), 2)])
            w, h, fx, fy, cx, cy = header["camera"]
            camera = PinholeCamera(int(w), int(h), float(fx), float(fy), float(cx), float(cy))
            c2w = np.asarray(header["c2w"], dtype=np.float64).reshape(3, 4)
            app = header["appearance"]
            appearance = app if isinstance(app, int) else torch.tensor(app, dtype=torch.float32)
            _reply(stdout, field_pixels(renderer, camera, c2w, appearance, str(header["precision"]))(uv))
        except Exception as e:  # reported to the client, which raises it; the server goes on
            _reply(stdout, error=e)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="latitude-edge keyframe render server (started by the daemon)")
    parser.add_argument("--map", type=Path, required=True)
    parser.add_argument("--tile-cache-bytes", type=int, required=True)
    parser.add_argument("--max-footprint-m", type=float, required=True)
    parser.add_argument("--samples", nargs=2, required=True, metavar=("COARSE", "FINE"))
    parser.add_argument("--torch-threads", type=int, default=1)
    args = parser.parse_args(argv)
    samples = tuple(None if s == "map" else int(s) for s in args.samples)
    settings = RenderServerSettings(args.map, args.tile_cache_bytes, args.max_footprint_m, samples, args.torch_threads)
    # The protocol owns the real stdout; anything printed (a library's message) goes to stderr.
    protocol = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    serve(settings, sys.stdin.buffer, protocol)
