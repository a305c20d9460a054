"""Push and pull through a server: only what the other side lacks travels; hostile bundles are refused."""

from __future__ import annotations

import json

import h5py
import numpy as np
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Array, Store
from labflow.store.bundle import export_bundle, import_bundle
from tests.conftest import design_meta
from tests.server.conftest import lineage


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _state(store: Store) -> tuple:
    """What a refused push must leave as it was: catalog rows, record files, temporary files."""
    return ([r.id for r in store.log()], sorted(p.name for p in store.records_dir.rglob("*.h5")),
            sorted(p.name for p in store.tmp_dir.iterdir()))


def _damage_a_chunk(bundle, rid: str, array: str) -> None:
    """Flip one byte inside the first stored chunk of ``array`` of record ``rid`` in the bundle."""
    with h5py.File(bundle, "r") as b:
        info = b["records"][rid][array]["data"].id.get_chunk_info(0)
    with open(bundle, "r+b") as f:
        f.seek(info.byte_offset + info.size // 2)
        byte = f.read(1)
        f.seek(info.byte_offset + info.size // 2)
        f.write(bytes([byte[0] ^ 0x40]))


def test_push_then_pull_round_trip_keeps_ids_and_sends_only_what_is_lacking(tmp_path, served):
    instrument = Store.create(tmp_path / "instrument")
    server_store = Store.create(tmp_path / "server")
    a, lay, other = lineage(instrument)
    token = tmp_path / "w.token"
    r = invoke("serve", "token", "create", "--write", "--name", "afm-pc", "--store", server_store.root)
    assert r.exit_code == 0, r.output
    token.write_text(r.stdout)
    server = served(server_store)
    assert invoke("remote", "add", "lab", server.url, "--token-file", token,
                  "--store", instrument.root).exit_code == 0

    r = invoke("push", a.id, "--to", "lab", "--store", instrument.root, "--json")
    assert r.exit_code == 0, r.output
    assert '"sent": [\n    "' + a.id in r.stdout
    r = invoke("push", lay.ref, "--store", instrument.root, "--json")  # the only remote is the default
    assert r.exit_code == 0, r.output
    moved = json.loads(r.stdout)
    assert moved["records"] == [a.id, lay.id] and moved["sent"] == [lay.id]  # the design was there
    assert moved["imported"] == [lay.id]
    again = json.loads(invoke("push", lay.ref, "--store", instrument.root, "--json").stdout)
    assert again["sent"] == []
    assert [x.id for x in server_store.log()] == [a.id, lay.id]
    assert server_store.get(lay.id).created == lay.created

    desk = Store.create(tmp_path / "desk")
    reader = tmp_path / "r.token"
    reader.write_text(invoke("serve", "token", "create", "--read", "--store", server_store.root).stdout)
    r = invoke("remote", "add", "lab", server.url, "--token-file", reader, "--store", desk.root)
    assert r.exit_code == 0
    r = invoke("pull", "layout:lens@latest", "--from", "lab", "--store", desk.root, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["imported"] == [a.id, lay.id]
    np.testing.assert_array_equal(desk.get(a.id).read("height"), a.read("height"))
    assert json.loads(invoke("pull", lay.id, "--store", desk.root, "--json").stdout)["sent"] == []
    for s in (instrument, server_store, desk):
        assert invoke("verify", "--store", s.root).exit_code == 0
    assert invoke("store", "rebuild", "--store", server_store.root).exit_code == 0
    assert [x.id for x in Store.open(server_store.root).log()] == [a.id, lay.id]

    # the read token may pull but not push
    desk.put("design", "desk-only", design_meta(), {"height": Array(np.ones((3, 3)) * 1e-7, "m")})
    r = invoke("push", "design:desk-only", "--store", desk.root)
    assert r.exit_code == 2 and "may only read" in r.stderr and "write token" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_damaged_pushed_bundle_is_refused_and_the_store_is_unchanged(tmp_path, served, store, keys):
    source = Store.create(tmp_path / "source")
    a, lay, _ = lineage(source)
    import_bundle(store, _bundle(source, [a.id], tmp_path / "first.h5"))
    before = _state(store)
    bundle = _bundle(source, [lay.id], tmp_path / "b.h5")
    _damage_a_chunk(bundle, a.id, "height")
    server = served(store)
    r = server.request("POST", "/api/bundles", keys["write"], bundle.read_bytes())
    assert r.status == 400, r.body
    assert "nothing was imported" in r.json()["error"]
    assert _state(store) == before
    assert store.verify()
    # the same bundle intact goes in whole
    intact = _bundle(source, [lay.id], tmp_path / "c.h5").read_bytes()
    r = server.request("POST", "/api/bundles", keys["write"], intact)
    assert r.status == 200 and r.json() == {"imported": [lay.id], "already_present": [a.id]}


def test_pushed_garbage_and_empty_bodies_are_refused_in_one_line(store, served, keys):
    server = served(store)
    for body in (b"", b"not an HDF5 file at all", b"\x89HDF\r\n\x1a\n" + b"\0" * 4000):
        r = server.request("POST", "/api/bundles", keys["write"], body)
        assert r.status == 400 and "\n" not in r.json()["error"]
    assert store.log() == [] and not list(store.tmp_dir.iterdir())


def test_a_bundle_with_a_soft_link_is_refused_through_the_server(tmp_path, served, store, keys):
    source = Store.create(tmp_path / "source")
    a, _, _ = lineage(source)
    bundle = _bundle(source, [a.id], tmp_path / "b.h5")
    with h5py.File(bundle, "r+") as b:
        b["records"][a.id]["height"]["link"] = h5py.SoftLink("/records")
    r = served(store).request("POST", "/api/bundles", keys["write"], bundle.read_bytes())
    assert r.status == 400 and store.log() == []


def test_record_bundle_download_imports_with_the_same_ids(tmp_path, served, store, keys):
    a, lay, _ = lineage(store)
    r = served(store).request("GET", f"/records/{lay.id}/bundle", keys["read"])
    assert r.status == 200 and r.headers["x-labflow-records"] == "2"
    assert 'filename="layout-lens-v1.h5"' in r.headers["content-disposition"]
    (tmp_path / "got.h5").write_bytes(r.body)
    target = Store.create(tmp_path / "target")
    assert import_bundle(target, tmp_path / "got.h5") == ([a.id, lay.id], [])
    assert not list(store.tmp_dir.iterdir())  # the served file was removed


def test_remote_errors_are_one_line(tmp_path, store):
    r = invoke("remote", "add", "lab", "ftp://x", "--store", store.root)
    assert r.exit_code == 2 and "must be http" in r.stderr
    (tmp_path / "t").write_text("not a token")
    r = invoke("remote", "add", "lab", "http://127.0.0.1:9", "--token-file", tmp_path / "t",
               "--store", store.root)
    assert r.exit_code == 2 and "does not hold a token" in r.stderr
    assert invoke("remote", "add", "lab", "http://127.0.0.1:9", "--store", store.root).exit_code == 0
    a, _, _ = lineage(store)
    r = invoke("push", a.id, "--store", store.root)
    assert r.exit_code == 2 and "cannot reach remote lab" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = invoke("pull", a.id, "--from", "nowhere", "--store", store.root)
    assert r.exit_code == 2 and "no remote named" in r.stderr


def test_token_commands(store):
    r = invoke("serve", "token", "create", "--read", "--write", "--store", store.root)
    assert r.exit_code == 2 and "exactly one" in r.stderr
    r = invoke("serve", "token", "create", "--read", "--name", "bench", "--store", store.root)
    secret = r.stdout.strip()
    assert r.exit_code == 0 and len(secret) == 64
    listed = invoke("serve", "token", "list", "--store", store.root).stdout
    assert "bench  read" in listed and secret not in listed
    again = invoke("serve", "token", "create", "--read", "--name", "bench", "--store", store.root)
    assert again.exit_code == 2 and "exists" in again.stderr
    assert invoke("serve", "token", "revoke", "bench", "--store", store.root).exit_code == 0
    r = invoke("serve", "token", "revoke", "bench", "--store", store.root)
    assert r.exit_code == 2 and "no token named" in r.stderr
    assert invoke("verify", "--store", store.root).exit_code == 0


def _bundle(store: Store, refs, path):
    export_bundle(store, refs, path)
    return path


def test_push_over_the_servers_limit_is_refused_before_sending(tmp_path, served, store, keys):
    source = Store.create(tmp_path / "source")
    a, _, _ = lineage(source)
    (tmp_path / "w.token").write_text(keys["write"])
    server = served(store, max_push_bytes=1000)
    assert invoke("remote", "add", "lab", server.url, "--token-file", tmp_path / "w.token",
                  "--store", source.root).exit_code == 0
    r = invoke("push", a.id, "--store", source.root)
    assert r.exit_code == 2 and "over the push limit" in r.stderr and "1000 bytes" in r.stderr
    assert store.log() == [] and not list(source.tmp_dir.iterdir())


def test_labflow_serve_runs_as_a_command_and_one_server_serves_a_store(tmp_path, store, keys):
    """The command itself: it announces its address, serves, refuses a second server, stops on Ctrl-C."""
    import signal
    import subprocess
    import sys
    import urllib.request

    command = [sys.executable, "-m", "labflow.cli", "serve", "--store", str(store.root), "--port", "0"]
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        url = line.split(" at ")[1].split(" ")[0]
        request = urllib.request.Request(url + "records", headers={"Authorization": f"Bearer {keys['read']}"})
        with urllib.request.urlopen(request, timeout=30) as r:
            assert r.status == 200 and b"0 record(s)" in r.read()
        second = subprocess.run(command, capture_output=True, text=True, timeout=60)
        assert second.returncode == 2 and "served already" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
        assert "server stopped" in proc.stderr.read()
    finally:
        proc.kill()
        proc.wait()
        proc.stderr.close()


def test_a_client_gone_mid_push_leaves_nothing(tmp_path, served, store, keys):
    import socket
    import time

    source = Store.create(tmp_path / "source")
    _, lay, _ = lineage(source)
    data = _bundle(source, [lay.id], tmp_path / "b.h5").read_bytes()
    server = served(store)
    def wait_until(done) -> None:
        deadline = time.monotonic() + 30
        while not done() and time.monotonic() < deadline:
            time.sleep(0.02)

    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(f"POST /api/bundles HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {keys['write']}\r\n"
                     f"Content-Length: {len(data)}\r\n\r\n".encode() + data[:len(data) // 2])
        wait_until(lambda: list(store.tmp_dir.iterdir()))  # the server is receiving it
        assert list(store.tmp_dir.iterdir())
    wait_until(lambda: not list(store.tmp_dir.iterdir()))  # it notices the closed connection
    assert not list(store.tmp_dir.iterdir()) and store.log() == []
    r = server.request("POST", "/api/bundles", keys["write"], data)
    assert r.status == 200 and len(r.json()["imported"]) == 2 and store.verify()


def test_the_run_that_made_a_record_travels_with_it(tmp_path, served, store, keys):
    source = Store.create(tmp_path / "source")
    a, lay, _ = lineage(source)
    run = source.put("run", "layout.from-design", {
        "recipe": "layout.from-design", "config": {"levels": 1024}, "inputs": [a.id], "outputs": [lay.id],
        "labflow_version": "0.1.0", "git_commit": None, "host": "ws", "started": "2026-12-01T10:00:00+00:00",
        "ended": "2026-12-01T10:00:01+00:00", "wall_time_s": 1.0, "peak_memory_bytes": 1}, parents=[a.id])
    (tmp_path / "w.token").write_text(keys["write"])
    server = served(store)
    invoke("remote", "add", "lab", server.url, "--token-file", tmp_path / "w.token", "--store", source.root)
    r = invoke("remote", "check", "--store", source.root)
    assert r.exit_code == 0 and "this token may write" in r.stdout
    moved = json.loads(invoke("push", lay.ref, "--store", source.root, "--json").stdout)
    assert moved["sent"] == [a.id, lay.id, run.id]
    page = server.request("GET", f"/records/{lay.id}", keys["read"]).body.decode()
    assert f'Made by <a href="/records/{run.id}">run:layout.from-design@1</a>' in page
    (tmp_path / "w.token").write_text("0" * 64)  # a token the server does not know: refused at once
    r = invoke("remote", "check", "--wait", "30", "--store", source.root)
    assert r.exit_code == 2 and "401" in r.stderr


def test_a_download_abandoned_midway_leaves_no_file_behind(served, store, keys):
    import socket
    import time

    noise = np.random.default_rng(1).random((1500, 1500))  # 18 MB that do not compress
    rec = store.put("design", "noise", design_meta(), {"height": Array(noise * 1e-6, "m")})
    server = served(store)
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(f"GET /records/{rec.id}/bundle HTTP/1.1\r\nHost: x\r\n"
                     f"Authorization: Bearer {keys['read']}\r\n\r\n".encode())
        assert b"200 OK" in sock.recv(65536)  # the bundle is being sent; the client goes away
    deadline = time.monotonic() + 20
    while list(store.tmp_dir.iterdir()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not list(store.tmp_dir.iterdir())
