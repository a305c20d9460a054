"""Uploads over the limits: refused with 413 early, the connection closed, nothing stored.

The bodies are zeros made as they are sent (never held whole); the test stops sending once the
server has answered and closed, so a server that read all of a body would show as a sent count in
gigabytes (and a long test), not a small one.
"""

from __future__ import annotations

import json
import select
import socket

import pytest

from tests.server.test_transfer import _state

BLOCK = b"\0" * (1 << 16)
FAR = 64 << 20  # what a refusing server may let through its socket buffers, at most, bytes


def _zeros(total: int, chunked: bool):
    """``total`` bytes of zeros in 64 KiB blocks, framed as chunks of HTTP/1.1 when ``chunked``."""
    sent = 0
    while sent < total:
        sent += len(BLOCK)
        yield f"{len(BLOCK):x}\r\n".encode() + BLOCK + b"\r\n" if chunked else BLOCK


def _reply(sock: socket.socket) -> bytes:
    """One HTTP reply, whole (its head and the body its Content-Length declares)."""
    reply = b""
    while b"\r\n\r\n" not in reply:
        reply += sock.recv(65536)
    head, _, body = reply.partition(b"\r\n\r\n")
    length = int(next(line.split(b":")[1] for line in head.lower().split(b"\r\n")
                      if line.startswith(b"content-length:")))
    while len(body) < length:
        body += sock.recv(65536)
    return head + b"\r\n\r\n" + body


def _upload(port: int, token: str, declared: int | None, total: int) -> tuple[bytes, int, int]:
    """Send a push of ``total`` zero bytes (declaring ``declared``, or chunked when ``None``) until the
    server answers; then go on sending until it closes. The reply, and the bytes sent before and
    after it."""
    sock = socket.create_connection(("127.0.0.1", port))
    length = "Transfer-Encoding: chunked" if declared is None else f"Content-Length: {declared}"
    sock.sendall(f"POST /api/bundles HTTP/1.1\r\nHost: lab\r\nAuthorization: Bearer {token}\r\n"
                 f"{length}\r\n\r\n".encode())
    before = after = 0
    reply = b""
    body = _zeros(total, declared is None)
    try:
        for block in body:
            if select.select([sock], [], [], 0)[0]:
                break
            sock.sendall(block)
            before += len(BLOCK)
    except (BrokenPipeError, ConnectionResetError):
        pass  # closed by the server: its reply came first
    try:
        reply = _reply(sock)
        for block in body:  # the rest, if the server would read it
            sock.sendall(block)
            after += len(BLOCK)
            if after > FAR:
                break
    except (BrokenPipeError, ConnectionResetError):
        pass
    finally:
        sock.close()
    return reply, before, after


@pytest.mark.parametrize("limit", [None, 1 << 30])  # the default (4 GiB), and 1 GiB
def test_a_2_gb_upload_over_the_limit_is_refused_before_it_is_read(store, served, keys, limit):
    """A push declaring 2 GB against a limit of 1 GiB, and 5 GiB against the default of 4 GiB."""
    server = served(store, **({} if limit is None else {"max_push_bytes": limit}))
    before = _state(store)
    declared = (5 << 30) if limit is None else 2 * 10**9
    reply, sent, after = _upload(server.port, keys["write"], declared, declared)
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 413 ") and b"connection: close" in head.lower(), head
    assert "nothing was read" in json.loads(body)["error"]
    assert sent + after < FAR  # refused and closed well before the 2 GB were sent
    assert _state(store) == before and not list(store.tmp_dir.iterdir())


def test_an_undeclared_upload_is_cut_off_at_the_limit(store, served, keys):
    """Chunked, so no length is declared: the server reads up to its limit (1 MiB here) and no further."""
    server = served(store, max_push_bytes=1 << 20)
    reply, sent, after = _upload(server.port, keys["write"], None, 2 * 10**9)
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 413 ") and b"connection: close" in head.lower(), head
    assert "exceeds the push limit of 1048576 bytes" in json.loads(body)["error"]
    assert (1 << 20) < sent + after < FAR
    assert store.log() == [] and not list(store.tmp_dir.iterdir())
