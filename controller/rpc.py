"""JSON-RPC 2.0 over a Unix domain socket: the daemon's control API, server and client.

Framing: one JSON text per line (``\\n``-terminated) each way; JSON itself never contains a raw
newline, so a line is a message. Batches and notifications follow the specification. The
socket file is created with mode 0660 (and optionally handed to a group), so access is decided
by the file system; each connection's peer uid comes from ``SO_PEERCRED`` and is passed to the
method (the daemon logs it with every state change and the journal records it in the reason),
so the record says who paused or aborted a job.

Methods are plain callables ``f(params: dict, peer: Peer) -> JSON value`` registered once; an
:class:`RpcFault` they raise becomes a JSON-RPC error object, anything else an internal error
that is logged while the server keeps serving.

Limits (each refusal is a JSON-RPC error line, then the connection closes): one request line
is at most :data:`MAX_MESSAGE_BYTES` (a whole plan file); at most :data:`MAX_CONNECTIONS`
connections are served at once; all connections together buffer at most
:data:`MAX_BUFFERED_BYTES` of unfinished request lines, so parallel huge requests cannot take
the daemon's memory. Numbers are held to the file formats' limits (``schema.load_json``): a
5000-digit integer is an invalid request as the ``id`` and invalid params elsewhere.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from laserfold.planner.errors import InputError
from laserfold.planner.schema import MAX_INT_DIGITS, JsonLimitError, load_json

log = logging.getLogger("laserfold.rpc")

PARSE_ERROR = -32700
INVALID_REQUEST = -32600
METHOD_NOT_FOUND = -32601
INVALID_PARAMS = -32602
INTERNAL_ERROR = -32603
#: application errors (the reserved server range)
BAD_INPUT = -32001
CONFLICT = -32002
NOT_FOUND = -32003

#: one request line may carry a whole plan file (the plan's own bound and JSON quoting)
MAX_MESSAGE_BYTES = 80 * 1024 * 1024
#: connections served at once; one more is told so and closed (the CLI opens one per command)
MAX_CONNECTIONS = 256
#: unfinished request bytes buffered over all connections (two whole plans at once)
MAX_BUFFERED_BYTES = 2 * MAX_MESSAGE_BYTES
#: pending connections the kernel queues before the accept thread takes them
LISTEN_BACKLOG = 512
#: bytes read from a connection at a time
_CHUNK = 256 * 1024


@dataclass(frozen=True)
class Peer:
    pid: int
    uid: int
    gid: int


class RpcFault(Exception):
    """Raised by a method: becomes the JSON-RPC error ``{code, message}``."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


class RpcError(RuntimeError):
    """The client's view of a JSON-RPC error response."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


class RpcUnavailable(ConnectionError):
    """No daemon answers on the socket."""


Method = Callable[[dict[str, Any], Peer], Any]


def _error(rid: Any, code: int, message: str) -> dict[str, Any]:
    return {"jsonrpc": "2.0", "id": rid, "error": {"code": code, "message": message}}


def peer_of(conn: socket.socket) -> Peer:
    raw = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", raw)
    return Peer(pid, uid, gid)


def _plain_id(line: bytes) -> Any:
    """The request's id when it is one we could answer to (for an error about another part)."""
    try:
        message = json.loads(line, parse_int=lambda s: int(s) if len(s) <= MAX_INT_DIGITS else None)
    except (ValueError, RecursionError):
        return None
    rid = message.get("id") if isinstance(message, dict) else None
    return rid if isinstance(rid, str | int) and not isinstance(rid, bool) else None


def dispatch(methods: dict[str, Method], line: bytes, peer: Peer) -> dict | list | None:
    """The response to one request line (None for notifications only)."""
    try:
        message = load_json(line)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        return _error(None, PARSE_ERROR, "parse error: not valid JSON")
    except JsonLimitError as e:
        if e.loc[-1:] == ("id",) and len(e.loc) <= 2:
            return _error(None, INVALID_REQUEST, f"invalid request: {e}")
        return _error(_plain_id(line), INVALID_PARAMS, f"invalid params: {e}")
    if isinstance(message, list):
        if not message:
            return _error(None, INVALID_REQUEST, "invalid request: empty batch")
        replies = [r for r in (_call(methods, m, peer) for m in message) if r is not None]
        return replies or None
    return _call(methods, message, peer)


def _call(methods: dict[str, Method], req: Any, peer: Peer) -> dict | None:
    if not isinstance(req, dict):
        return _error(None, INVALID_REQUEST, "invalid request: not an object")
    rid = req.get("id")
    notification = "id" not in req
    if req.get("jsonrpc") != "2.0" or not isinstance(req.get("method"), str):
        return _error(rid, INVALID_REQUEST, "invalid request: needs jsonrpc '2.0' and a method")
    if isinstance(rid, bool) or (rid is not None and not isinstance(rid, str | int)):
        return _error(None, INVALID_REQUEST, "invalid request: id must be a string or integer")
    params = req.get("params", {})
    if isinstance(params, list) and not params:
        params = {}
    if not isinstance(params, dict):
        return _error(rid, INVALID_PARAMS, "invalid params: pass parameters by name")
    method = methods.get(req["method"])
    if method is None:
        return None if notification else _error(rid, METHOD_NOT_FOUND, "method not found")
    log.debug("rpc %s from uid %d (pid %d)", req["method"], peer.uid, peer.pid)
    try:
        result = method(params, peer)
    except RpcFault as e:
        return None if notification else _error(rid, e.code, e.message)
    except Exception:
        log.exception("rpc %s failed", req["method"])
        return None if notification else _error(rid, INTERNAL_ERROR, "internal error")
    return None if notification else {"jsonrpc": "2.0", "id": rid, "result": result}


def _answers(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        probe.settimeout(1.0)
        try:
            probe.connect(str(path))
        except OSError:
            return False
    return True


class RpcServer:
    """Serves ``methods`` on a Unix socket at ``path``, one thread per connection."""

    def __init__(
        self, path: str | Path, methods: dict[str, Method], *, group_gid: int | None = None
    ) -> None:
        self.path = Path(path)
        self.methods = methods
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_socket():
            if _answers(self.path):
                raise InputError(f"{self.path}: another daemon is serving on this socket")
            self.path.unlink()  # left by a daemon that died
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        # bind under a tight umask so the socket is never reachable with wider permissions
        old = os.umask(0o117)
        try:
            self._sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        if group_gid is not None:
            os.chown(self.path, -1, group_gid)
        self._sock.listen(LISTEN_BACKLOG)
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="rpc-accept", daemon=True)
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self._budget_lock = threading.Lock()
        self._buffered = 0

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._closed.set()
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        if self.path.is_socket():
            self.path.unlink()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            if not self._slots.acquire(blocking=False):
                busy = f"server busy: more than {MAX_CONNECTIONS} connections"
                self._send(conn, _error(None, INTERNAL_ERROR, busy))
                conn.close()
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _reserve(self, n: int) -> bool:
        """Take ``n`` bytes of the shared buffer budget (negative: give them back)."""
        with self._budget_lock:
            if n > 0 and self._buffered + n > MAX_BUFFERED_BYTES:
                return False
            self._buffered += n
            return True

    def _serve(self, conn: socket.socket) -> None:
        pending = bytearray()
        scanned = 0  # pending[:scanned] holds no line end
        #: the rest of a refused line is read and dropped, so the connection stays usable
        discarding = False
        try:
            with conn:
                peer = peer_of(conn)
                while not self._closed.is_set():
                    end = -1 if discarding else pending.find(b"\n", scanned)
                    if end >= 0:
                        line = bytes(pending[:end])
                        self._reserve(-(end + 1))
                        del pending[: end + 1]
                        scanned = 0
                        if line.strip():
                            reply = dispatch(self.methods, line, peer)
                            del line
                            if reply is not None and not self._send(conn, reply):
                                return
                        continue
                    scanned = len(pending)
                    try:
                        chunk = conn.recv(_CHUNK)
                    except OSError:
                        return
                    if not chunk:
                        return
                    if discarding:
                        cut = chunk.find(b"\n")
                        if cut < 0:
                            continue
                        discarding, chunk = False, chunk[cut + 1 :]
                    refusal = None
                    if len(pending) + len(chunk) > MAX_MESSAGE_BYTES:
                        refusal = f"request larger than {MAX_MESSAGE_BYTES // 2**20} MB"
                    elif not self._reserve(len(chunk)):
                        refusal = "server busy: too many large requests at once, retry"
                    if refusal is None:
                        pending += chunk
                        continue
                    if not self._send(conn, _error(None, INVALID_REQUEST, refusal)):
                        return
                    self._reserve(-len(pending))
                    pending.clear()
                    scanned = 0
                    cut = chunk.find(b"\n")
                    discarding = cut < 0
                    if not discarding and self._reserve(len(chunk) - cut - 1):
                        pending += chunk[cut + 1 :]
        finally:
            self._reserve(-len(pending))
            self._slots.release()

    @staticmethod
    def _send(conn: socket.socket, reply: dict | list) -> bool:
        try:
            conn.sendall(json.dumps(reply).encode() + b"\n")
        except OSError:
            return False
        return True


class RpcClient:
    """A connection to the daemon; ``call`` returns the result or raises :class:`RpcError`."""

    def __init__(self, path: str | Path, timeout_s: float = 30.0) -> None:
        self.path = Path(path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(str(self.path))
        except OSError as e:
            self._sock.close()
            raise RpcUnavailable(f"no daemon at {self.path} ({e.strerror or e})") from e
        self._reader = self._sock.makefile("rb")
        self._next_id = 1

    def __enter__(self) -> RpcClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._reader.close()
        self._sock.close()

    def call(self, method: str, **params: Any) -> Any:
        rid = self._next_id
        self._next_id += 1
        request = {"jsonrpc": "2.0", "id": rid, "method": method, "params": params}
        reply = self.raw(json.dumps(request).encode())
        if not isinstance(reply, dict) or reply.get("id") not in (rid, None):
            raise RpcError(INTERNAL_ERROR, f"unexpected reply to {method}: {reply!r}")
        if isinstance(reply.get("error"), dict):  # also an error about the request as a whole
            raise RpcError(int(reply["error"]["code"]), str(reply["error"]["message"]))
        if reply.get("id") != rid:
            raise RpcError(INTERNAL_ERROR, f"unexpected reply to {method}: {reply!r}")
        return reply.get("result")

    def raw(self, line: bytes) -> Any:
        """Send one line as is and read one reply line (for tests of malformed requests)."""
        try:
            self._sock.sendall(line.rstrip(b"\n") + b"\n")
        except OSError as e:
            # a server that refuses the connection (too many) says why before it closes
            answer = self._readline()
            if not answer:
                raise RpcUnavailable(f"daemon at {self.path} stopped answering ({e})") from e
        else:
            answer = self._readline()
        if not answer:
            raise RpcUnavailable(f"daemon at {self.path} closed the connection")
        return json.loads(answer)

    def _readline(self) -> bytes:
        try:
            return self._reader.readline(MAX_MESSAGE_BYTES + 1)
        except OSError as e:
            raise RpcUnavailable(f"daemon at {self.path} stopped answering ({e})") from e
