"""A live server on 127.0.0.1 (uvicorn in a thread, on a socket bound to a free port), and requests to it."""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from labflow.store import Array, Store
from tests.conftest import design_meta


@dataclass
class Reply:
    status: int
    headers: dict[str, str]
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body)


class Running:
    """A server of ``settings`` running in a thread until :meth:`stop`."""

    def __init__(self, settings, wrap=None) -> None:
        """``wrap(app)``, when given, is served instead of the app itself (a test's own middleware)."""
        import uvicorn

        from labflow.server.app import create_app

        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        web = create_app(settings)
        config = uvicorn.Config(web if wrap is None else wrap(web), log_level="error", lifespan="off")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the test server did not start")
            time.sleep(0.02)

    def request(self, method: str, path: str, token: str | None = None, body: bytes | None = None,
                headers: dict[str, str] | None = None) -> Reply:
        """Send ``path`` exactly as given (no normalisation, no re-encoding)."""
        con = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60)
        try:
            hdrs = dict(headers or {})
            if token is not None:
                hdrs["Authorization"] = f"Bearer {token}"
            con.request(method, path, body=body, headers=hdrs)
            r = con.getresponse()
            return Reply(r.status, {k.lower(): v for k, v in r.getheaders()}, r.read())
        finally:
            con.close()

    def post_json(self, path: str, data: Any, token: str | None) -> Reply:
        return self.request("POST", path, token, json.dumps(data).encode(),
                            {"Content-Type": "application/json"})

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(20)
        self.sock.close()


def lineage(store: Store) -> tuple:
    """A design (2-D height with its pitch, 1-D loss), a layout made from it, and an unrelated design."""
    height = np.random.default_rng(0).random((300, 200)) * 1e-6
    a = store.put("design", "lens", design_meta(), {
        "height": Array(height, "m", pitch=(2e-6, 2e-6)),
        "loss": Array(np.linspace(1.0, 0.1, 50), "1")})
    lay = store.put("layout", "lens", {"pitch_m": [2e-6, 2e-6], "levels": 1024, "polarity": "depth"},
                    {"gray": Array(np.arange(20, dtype=np.uint16).reshape(4, 5), "1",
                                   pitch=(2e-6, 2e-6))}, parents=[a.id])
    other = store.put("design", "unrelated", design_meta(), {"height": Array(np.zeros((2, 2)), "m")})
    return a, lay, other


@pytest.fixture()
def served(tmp_path: Path):
    """``start(store, wrap=None, **settings)`` runs a server of ``store``; each is stopped after the test."""
    from labflow.server.app import Settings

    running: list[Running] = []

    def start(store: Store, wrap=None, **settings: Any) -> Running:
        r = Running(Settings(store.root, **settings), wrap)
        running.append(r)
        return r

    yield start
    for r in running:
        r.stop()


@pytest.fixture()
def keys(store: Store) -> dict[str, str]:
    """A read and a write token of ``store``: their secrets by access."""
    from labflow.server import tokens

    return {access: tokens.create(store.root, access, f"{access}-test")[1] for access in ("read", "write")}
