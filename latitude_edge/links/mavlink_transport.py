"""Byte transports behind MAVLink connection strings: ``udpout``, ``udpin``, ``tcp``, ``serial``.

- ``udpout:HOST:PORT``: send datagrams to the autopilot at HOST:PORT from an ephemeral port and
  read its replies there (the usual companion -> ArduPilot/PX4/mavlink-router setup).
- ``udpin:HOST:PORT``: listen on HOST:PORT; send to whoever sent the last datagram (nothing
  can be sent before a peer has been heard).
- ``tcp:HOST:PORT``: TCP client (e.g. SITL on tcp:127.0.0.1:5760).
- ``serial:DEVICE[:BAUD]``: a UART in raw mode (termios; no pyserial needed).

Transports are deliberately small: the link manager (:mod:`.mavlink_out`) selects on
``fileno()``, calls ``read()`` when readable, and treats :class:`LinkDown` from ``read`` or
``write`` as "close and reconnect".
"""

from __future__ import annotations

import errno
import os
import select
import socket
import termios
import time
import tty
from dataclasses import dataclass
from typing import Protocol

_KINDS = ("udpout", "udpin", "tcp", "serial")
_MAX_DATAGRAM = 65535


class LinkDown(Exception):
    """The transport is gone (EOF, reset, device unplugged); reopen it."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: ``kind`` plus ``host``/``port`` (network) or ``device``/``baud``."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_connection(text: str, baud: int = 921600) -> Endpoint:
    """Parse ``udpout:H:P``, ``udpin:H:P``, ``tcp:H:P`` or ``serial:DEV[:BAUD]`` (``baud`` default)."""
    kind, _, rest = text.partition(":")
    where = f"[mavlink] connection {text!r}"
    if kind not in _KINDS or not rest:
        raise ValueError(f"{where}: expected udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or serial:DEVICE[:BAUD]")
    if kind == "serial":
        device, _, baud_text = rest.partition(":")
        if baud_text:
            if not baud_text.isdigit():
                raise ValueError(f"{where}: baud must be an integer, got {baud_text!r}")
            baud = int(baud_text)
        if not device or not hasattr(termios, f"B{baud}"):
            raise ValueError(f"{where}: expected a device path and a standard baud rate, got {device!r} at {baud}")
        return Endpoint("serial", device=device, baud=baud)
    host, _, port_text = rest.rpartition(":")
    if not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"{where}: expected HOST:PORT with a port in 1..65535")
    return Endpoint(kind, host=host, port=int(port_text))


class Transport(Protocol):
    """What the link manager needs from a transport."""

    def fileno(self) -> int:
        """Descriptor to select on for readability."""

    def read(self) -> bytes:
        """Bytes now available (b"" if none); raises :class:`LinkDown`."""

    def write(self, data: bytes) -> bool:
        """Send ``data`` whole; False when there is nobody to send to yet; raises :class:`LinkDown`."""

    def close(self) -> None:
        """Release the descriptor."""


class _Udp:
    def __init__(self, ep: Endpoint) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        if ep.kind == "udpin":
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((ep.host, ep.port))
            self._peer: tuple[str, int] | None = None
        else:
            self._peer = (ep.host, ep.port)
        self._learn_peer = ep.kind == "udpin"

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> bytes:
        chunks = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                return b"".join(chunks)
            except OSError as e:
                raise LinkDown(f"udp receive failed: {e}") from None
            if self._learn_peer:
                self._peer = addr
            chunks.append(data)

    def write(self, data: bytes) -> bool:
        if self._peer is None:
            return False
        try:
            self._sock.sendto(data, self._peer)
        except (BlockingIOError, ConnectionRefusedError):
            return False
        except OSError as e:
            raise LinkDown(f"udp send failed: {e}") from None
        return True

    def close(self) -> None:
        self._sock.close()


class _Tcp:
    def __init__(self, ep: Endpoint, timeout_s: float) -> None:
        try:
            self._sock = socket.create_connection((ep.host, ep.port), timeout=timeout_s)
        except OSError as e:
            raise LinkDown(f"tcp connect to {ep.host}:{ep.port} failed: {e}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(timeout_s)

    def fileno(self) -> int:
        return self._sock.fileno()

    def read(self) -> bytes:
        try:
            data = self._sock.recv(_MAX_DATAGRAM, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return b""
        except OSError as e:
            raise LinkDown(f"tcp receive failed: {e}") from None
        if not data:
            raise LinkDown("tcp connection closed by the peer")
        return data

    def write(self, data: bytes) -> bool:
        try:
            self._sock.sendall(data)
        except OSError as e:
            raise LinkDown(f"tcp send failed: {e}") from None
        return True

    def close(self) -> None:
        self._sock.close()


class _Serial:
    def __init__(self, ep: Endpoint, timeout_s: float) -> None:
        try:
            self._fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            raise LinkDown(f"cannot open {ep.device}: {e.strerror}") from None
        try:
            tty.setraw(self._fd)
            attrs = termios.tcgetattr(self._fd)
            speed = getattr(termios, f"B{ep.baud}")
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        except termios.error as e:
            os.close(self._fd)
            raise LinkDown(f"cannot configure {ep.device}: {e}") from None
        self._timeout_s = timeout_s

    def fileno(self) -> int:
        return self._fd

    def read(self) -> bytes:
        try:
            return os.read(self._fd, 4096)
        except BlockingIOError:
            return b""
        except OSError as e:
            raise LinkDown(f"serial read failed: {e.strerror}") from None

    def write(self, data: bytes) -> bool:
        view = memoryview(data)
        deadline = time.monotonic() + self._timeout_s
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                n = 0
            except OSError as e:
                raise LinkDown(f"serial write failed: {e.strerror}") from None
            view = view[n:]
            if view:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkDown(f"serial write timed out with {len(view)} bytes left")
                select.select([], [self._fd], [], left)
        return True

    def close(self) -> None:
        try:
            os.close(self._fd)
        except OSError as e:
            if e.errno != errno.EBADF:
                raise


def open_transport(ep: Endpoint, timeout_s: float = 0.5) -> Transport:
    """Open ``ep``; raises :class:`LinkDown` when the peer or device is not there (yet).

    ``timeout_s`` bounds TCP connects and blocking writes (TCP, serial).
    """
    if ep.kind in ("udpout", "udpin"):
        try:
            return _Udp(ep)
        except OSError as e:
            raise LinkDown(f"cannot open {ep}: {e}") from None
    if ep.kind == "tcp":
        return _Tcp(ep, timeout_s)
    return _Serial(ep, timeout_s)
