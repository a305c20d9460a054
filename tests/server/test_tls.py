"""TLS as the README sets it up: its nginx server block, with a self-signed certificate for localhost,
in front of a server; push and pull go through it, and a certificate not trusted is one line."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Store
from tests.server.conftest import lineage

README = Path(__file__).resolve().parents[2] / "README.md"


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _need(tool: str) -> str:
    path = shutil.which(tool) or (f"/usr/sbin/{tool}" if Path(f"/usr/sbin/{tool}").exists() else None)
    if path:
        return path
    if os.environ.get("CI") == "true":
        pytest.fail(f"{tool} is not installed; .ci/run installs it (apt-get install -y nginx openssl)")
    pytest.skip(f"{tool} is not installed (apt-get install -y nginx openssl); required in CI")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _readme_server_block(cert: Path, key: Path, port: int, upstream: int) -> str:
    """The README's nginx block, with this test's certificate, ports and host name."""
    block = re.search(r"```nginx\n(.*?)```", README.read_text(), re.S)
    assert block, "README.md shows no nginx configuration"
    text = block.group(1)
    for old, new in ((r"listen 443 ssl;", f"listen 127.0.0.1:{port} ssl;"),
                     (r"server_name \S+;", "server_name localhost;"),
                     (r"ssl_certificate \s*\S+;", f"ssl_certificate {cert};"),
                     (r"ssl_certificate_key \S+;", f"ssl_certificate_key {key};"),
                     (r"proxy_pass http://127\.0\.0\.1:8765;", f"proxy_pass http://127.0.0.1:{upstream};")):
        text, n = re.subn(old, new, text)
        assert n == 1, f"the README's nginx block has no line {old!r}"
    return text


@pytest.mark.slow  # ~5 s: nginx, a certificate, a push and a pull
def test_push_and_pull_through_the_readmes_nginx_with_a_self_signed_certificate(tmp_path, served, store,
                                                                                 keys, monkeypatch):
    nginx, openssl = _need("nginx"), _need("openssl")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run([openssl, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj",
                    "/CN=localhost", "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    server = served(store)
    port = _free_port()
    prefix = tmp_path / "nginx"
    (prefix / "logs").mkdir(parents=True)
    (prefix / "nginx.conf").write_text(
        ("user root;\n" if os.geteuid() == 0 else "")
        + f"daemon off;\nworker_processes 1;\npid {prefix}/nginx.pid;\nerror_log {prefix}/logs/error.log;\n"
        f"events {{ worker_connections 64; }}\nhttp {{\naccess_log off;\n"
        + "".join(f"{t}_temp_path {prefix}/{t};\n" for t in ("client_body", "proxy", "fastcgi", "uwsgi",
                                                                 "scgi"))
        + _readme_server_block(cert, key, port, server.port) + "}\n")
    proxy = subprocess.Popen([nginx, "-p", str(prefix), "-c", str(prefix / "nginx.conf")],
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert proxy.poll() is None, proxy.stderr.read() if proxy.stderr else ""
                assert time.monotonic() < deadline, "nginx did not start"
                time.sleep(0.05)
        instrument = Store.create(tmp_path / "instrument")
        a, lay, _ = lineage(instrument)
        (tmp_path / "w.token").write_text(keys["write"])
        url = f"https://localhost:{port}"
        assert invoke("remote", "add", "lab", url, "--token-file", tmp_path / "w.token",
                      "--store", instrument.root).exit_code == 0

        r = invoke("push", lay.ref, "--store", instrument.root)  # the certificate is not trusted yet
        assert r.exit_code == 2 and "TLS failed" in r.stderr and "SSL_CERT_FILE" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and store.log() == []

        monkeypatch.setenv("SSL_CERT_FILE", str(cert))
        r = invoke("push", lay.ref, "--store", instrument.root)
        assert r.exit_code == 0, r.output
        assert {x.id for x in store.log()} == {a.id, lay.id}
        desk = Store.create(tmp_path / "desk")
        assert invoke("remote", "add", "lab", url, "--token-file", tmp_path / "w.token",
                      "--store", desk.root).exit_code == 0
        r = invoke("pull", lay.ref, "--store", desk.root)
        assert r.exit_code == 0, r.output
        np.testing.assert_array_equal(desk.get(a.id).read("height"), a.read("height"))
        assert invoke("verify", "--store", desk.root).exit_code == 0
        assert invoke("verify", "--store", store.root).exit_code == 0
    finally:
        proxy.terminate()
        proxy.wait(timeout=30)
        if proxy.stderr:
            proxy.stderr.close()
