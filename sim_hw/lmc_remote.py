"""A simulated LMC board in its own process, reached over a Unix socket as over USB.

A real board outlives the host: when the controller is killed, the list it was given runs to its
end. To test that, ``laserfold simhw --kind lmc`` serves an :class:`LmcBoard` on a socket and
``sim-lmc://?connect=PATH`` hands the backend a :class:`RemoteLmcDevice`: the same pyusb-shaped
``write`` / ``read`` as the in-process board, each transfer one request and one answer on the
socket, and the board's failures come back as the same pyusb exceptions. A socket that closes
or breaks is an unplugged cable (``USBError`` errno 19).

Frames: request ``W`` + u16 length + bytes (a write) or ``R`` + u16 size (a read) or ``H``
(hello); answer ``K`` + u16 length + bytes, ``T`` (timed out) or ``N`` (no such device). The
hello answers the board's time scale as text, so the host's clock runs at the board's rate.
"""

from __future__ import annotations

import array
import errno
import os
import socket
import struct
import threading

import usb.core

from .lmc_device import LmcBoard


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    return data


def _answer(payload: bytes) -> bytes:
    return b"K" + struct.pack("<H", len(payload)) + payload


class BoardServer:
    """Serves ``board`` on a Unix socket at ``path``, one host connection at a time."""

    def __init__(self, board: LmcBoard, path: str) -> None:
        self.board = board
        self.path = path
        if os.path.exists(path):
            os.unlink(path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(path)
        self._sock.listen(1)
        self._thread = threading.Thread(target=self._accept, name="sim-lmc-serve", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            with conn:
                try:
                    self._serve(conn)
                except (ConnectionError, OSError):
                    continue  # the host went away; the board carries on

    def _serve(self, conn: socket.socket) -> None:
        while True:
            op = _recv_exact(conn, 1)
            try:
                if op == b"H":
                    conn.sendall(_answer(repr(self.board.clock.time_scale).encode()))
                elif op == b"W":
                    (n,) = struct.unpack("<H", _recv_exact(conn, 2))
                    self.board.usb.write(0x02, _recv_exact(conn, n))
                    conn.sendall(_answer(b""))
                elif op == b"R":
                    (size,) = struct.unpack("<H", _recv_exact(conn, 2))
                    reply = self.board.host_read()
                    conn.sendall(b"T" if reply is None else _answer(reply[:size]))
                else:
                    return
            except usb.core.USBTimeoutError:
                conn.sendall(b"T")
            except usb.core.USBError:
                conn.sendall(b"N")

    def close(self) -> None:
        self._sock.close()
        if os.path.exists(self.path):
            os.unlink(self.path)


class RemoteLmcDevice:
    """The host's end: a pyusb-shaped device whose transfers go to a :class:`BoardServer`."""

    def __init__(self, path: str) -> None:
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._sock.connect(path)
        except OSError as e:
            raise usb.core.USBError(
                f"no simulated board at {path} ({e})", -4, errno.ENODEV
            ) from None
        self.time_scale = float(self._call(b"H").decode())

    def _call(self, request: bytes) -> bytes:
        try:
            self._sock.sendall(request)
            kind = _recv_exact(self._sock, 1)
            if kind == b"T":
                raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)
            if kind == b"N":
                raise usb.core.USBError(
                    "No such device (it may have been disconnected)", -4, errno.ENODEV
                )
            (n,) = struct.unpack("<H", _recv_exact(self._sock, 2))
            return _recv_exact(self._sock, n)
        except (ConnectionError, OSError) as e:
            if isinstance(e, usb.core.USBError):
                raise
            raise usb.core.USBError(f"simulated board gone ({e})", -4, errno.ENODEV) from None

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        self._call(b"W" + struct.pack("<H", len(data)) + bytes(data))
        return len(data)

    def read(
        self, endpoint: int, size_or_buffer: int, timeout: int | None = None
    ) -> array.array[int]:
        return array.array("B", self._call(b"R" + struct.pack("<H", int(size_or_buffer))))

    def close(self) -> None:
        self._sock.close()
