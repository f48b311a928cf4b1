"""JSON-RPC 2.0 over a real Unix socket: framing, errors, permissions, peer credentials."""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from laserfold.controller import rpc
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


# --- limits (issue #12) ------------------------------------------------------------------------
LONG = b"9" * 5000


def test_a_5000_digit_id_or_param_gets_a_reply_not_a_closed_line(server: RpcServer) -> None:
    with RpcClient(server.path) as c:
        as_id = c.raw(b'{"jsonrpc": "2.0", "id": ' + LONG + b', "method": "echo"}')
        assert as_id["id"] is None and as_id["error"]["code"] == INVALID_REQUEST
        assert "id: an integer of 5000 digits" in as_id["error"]["message"]
        in_params = c.raw(
            b'{"jsonrpc": "2.0", "id": 7, "method": "echo", "params": {"job": ' + LONG + b"}}"
        )
        assert in_params["id"] == 7 and in_params["error"]["code"] == INVALID_PARAMS
        assert "params.job: an integer of 5000 digits" in in_params["error"]["message"]
        nan = c.raw(b'{"jsonrpc": "2.0", "id": 8, "method": "echo", "params": {"x": NaN}}')
        assert nan["id"] == 8 and nan["error"]["code"] == INVALID_PARAMS
        assert c.call("echo", still="alive")["params"] == {"still": "alive"}


def test_200_clients_connecting_at_once_are_all_served(server: RpcServer) -> None:
    clients = [RpcClient(server.path, timeout_s=10) for _ in range(200)]
    try:
        assert all(c.call("echo", n=i)["params"] == {"n": i} for i, c in enumerate(clients))
    finally:
        for c in clients:
            c.close()


def test_connections_past_the_bound_are_told_and_closed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rpc, "MAX_CONNECTIONS", 3)
    srv = RpcServer(tmp_path / "s.sock", {"echo": lambda p, peer: p})
    srv.start()
    try:
        held = [RpcClient(srv.path) for _ in range(3)]
        assert [c.call("echo", n=1) for c in held] == [{"n": 1}] * 3
        with RpcClient(srv.path) as extra:
            with pytest.raises(RpcError, match="server busy: more than 3 connections"):
                extra.call("echo")
        held[0].close()
        time.sleep(0.2)
        with RpcClient(srv.path) as again:
            assert again.call("echo", n=2) == {"n": 2}
        for c in held[1:]:
            c.close()
    finally:
        srv.close()


def test_parallel_huge_requests_share_a_bounded_buffer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rpc, "MAX_BUFFERED_BYTES", 3 * 2**20)
    monkeypatch.setattr(rpc, "MAX_MESSAGE_BYTES", 2 * 2**20)
    srv = RpcServer(tmp_path / "s.sock", {"echo": lambda p, peer: len(p.get("x", ""))})
    srv.start()
    try:
        socks, replies = [], []
        for _ in range(3):  # three unfinished 1.25 MB lines: the third does not fit
            s = socket.socket(socket.AF_UNIX)
            s.connect(str(srv.path))
            s.settimeout(1.0)
            try:
                s.sendall(b'{"jsonrpc": "2.0", "id": 1, "method": "echo", "params": {"x": "')
                s.sendall(b"a" * (5 * 2**18))
            except TimeoutError:
                pass  # cannot happen while the server reads or drops the line
            socks.append(s)
        for s in socks:
            try:
                replies.append(s.recv(4096))
            except TimeoutError:
                replies.append(b"")  # still being read: within the budget
        assert [b"server busy: too many large requests" in r for r in replies] == [
            False,
            False,
            True,
        ], replies
        for s in socks:
            s.close()
        time.sleep(0.2)
        assert srv._buffered == 0
        with RpcClient(srv.path) as c:  # the budget came back
            assert c.call("echo", x="a" * 2**20) == 2**20
        # a line over the per-request bound is refused by name, and the line stays usable
        with RpcClient(srv.path) as c:
            big = c.raw(b'{"x": "' + b"a" * (2 * 2**20 + 10) + b'"}')
            assert "request larger than 2 MB" in big["error"]["message"]
            assert c.call("echo", x="abc") == 3

    finally:
        srv.close()
