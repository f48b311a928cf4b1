"""JSON-RPC 2.0 over a real Unix socket: framing, errors, permissions, peer credentials."""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
from pathlib import Path
from typing import Any

import pytest

from laserfold.controller.rpc import (
    BAD_INPUT,
    INTERNAL_ERROR,
    INVALID_PARAMS,
    INVALID_REQUEST,
    METHOD_NOT_FOUND,
    PARSE_ERROR,
    Peer,
    RpcClient,
    RpcError,
    RpcFault,
    RpcServer,
    RpcUnavailable,
)


@pytest.fixture
def server(tmp_path: Path):
    seen: list[Peer] = []

    def echo(params: dict[str, Any], peer: Peer) -> Any:
        seen.append(peer)
        return {"params": params, "uid": peer.uid}

    def refuse(params: dict[str, Any], peer: Peer) -> Any:
        raise RpcFault(BAD_INPUT, "plan.json: not a plan file")

    def crash(params: dict[str, Any], peer: Peer) -> Any:
        raise ZeroDivisionError

    srv = RpcServer(
        tmp_path / "run" / "control.sock", {"echo": echo, "refuse": refuse, "crash": crash}
    )
    srv.start()
    srv.seen = seen  # type: ignore[attr-defined]
    yield srv
    srv.close()


def test_socket_mode_is_0660_and_peer_uid_is_passed(server: RpcServer) -> None:
    assert stat.S_IMODE(server.path.stat().st_mode) == 0o660
    with RpcClient(server.path) as c:
        result = c.call("echo", job=3)
    assert result == {"params": {"job": 3}, "uid": os.getuid()}
    assert server.seen[0].pid == os.getpid()  # type: ignore[attr-defined]


def test_errors_are_json_rpc_errors_and_the_server_keeps_serving(server: RpcServer) -> None:
    with RpcClient(server.path) as c:
        with pytest.raises(RpcError) as e:
            c.call("nope")
        assert e.value.code == METHOD_NOT_FOUND
        with pytest.raises(RpcError, match="not a plan file") as e:
            c.call("refuse")
        assert e.value.code == BAD_INPUT
        with pytest.raises(RpcError, match="internal error") as e:
            c.call("crash")
        assert e.value.code == INTERNAL_ERROR
        assert (
            c.raw(b'{"jsonrpc": "2.0", "id": 1, "method": "echo", "par')["error"]["code"]
            == PARSE_ERROR
        )
        assert c.raw(b"[]")["error"]["code"] == INVALID_REQUEST
        assert c.raw(b'"hello"')["error"]["code"] == INVALID_REQUEST
        assert (
            c.raw(b'{"jsonrpc": "1.0", "id": 2, "method": "echo"}')["error"]["code"]
            == INVALID_REQUEST
        )
        assert (
            c.raw(b'{"jsonrpc": "2.0", "id": true, "method": "echo"}')["error"]["code"]
            == INVALID_REQUEST
        )
        bad_params = c.raw(b'{"jsonrpc": "2.0", "id": 3, "method": "echo", "params": [1]}')
        assert bad_params == {
            "jsonrpc": "2.0",
            "id": 3,
            "error": {"code": INVALID_PARAMS, "message": "invalid params: pass parameters by name"},
        }
        assert c.raw(b"\xff\xfe")["error"]["code"] == PARSE_ERROR
        assert c.call("echo", still="alive")["params"] == {"still": "alive"}


def test_batch_and_notifications(server: RpcServer) -> None:
    with RpcClient(server.path) as c:
        batch = [
            {"jsonrpc": "2.0", "id": "a", "method": "echo", "params": {"n": 1}},
            {"jsonrpc": "2.0", "method": "echo", "params": {"n": 2}},  # notification: no reply
            {"jsonrpc": "2.0", "id": "b", "method": "nope"},
        ]
        replies = c.raw(json.dumps(batch).encode())
        assert [r["id"] for r in replies] == ["a", "b"]
        assert replies[0]["result"]["params"] == {"n": 1}
        assert replies[1]["error"]["code"] == METHOD_NOT_FOUND
        # a notification alone earns no reply: the next reply on the line answers the next call
        sock_reply = c.raw(
            b'{"jsonrpc": "2.0", "method": "echo"}\n{"jsonrpc": "2.0", "id": 9, "method": "echo"}'
        )
        assert sock_reply["id"] == 9


def test_several_clients_at_once(server: RpcServer) -> None:
    results: list[int] = []
    errors: list[BaseException] = []

    def client(n: int) -> None:
        try:
            with RpcClient(server.path) as c:
                for i in range(20):
                    results.append(c.call("echo", n=n, i=i)["params"]["n"])
        except BaseException as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=client, args=(n,)) for n in range(8)]
    for t in threads:
        t.start()
    # a client that connects and hangs up mid-request must not disturb the others
    raw = socket.socket(socket.AF_UNIX)
    raw.connect(str(server.path))
    raw.sendall(b'{"jsonrpc": "2.0", "id": 1, "meth')
    raw.close()
    for t in threads:
        t.join(10)
    assert not errors
    assert sorted(results) == sorted(n for n in range(8) for _ in range(20))


def test_client_without_daemon(tmp_path: Path) -> None:
    with pytest.raises(RpcUnavailable, match="no daemon at"):
        RpcClient(tmp_path / "missing.sock")
