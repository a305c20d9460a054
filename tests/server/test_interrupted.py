"""Transfers cut short: a client SIGKILLed mid-push, a push or pull interrupted; what arrived stays whole,
the store verifies, and the next transfer sends only what the other side still lacks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError, StoreError
from labflow.server import remotes, tokens, transfer
from labflow.store import Array, Store
from tests.conftest import design_meta
from tests.server.conftest import lineage

# pieces of ~700 kB: [design, layout, run] [noise-0, noise-1] [noise-2, unrelated]
PIECE = 700_000
# the real CLI in a child process, with pieces of PIECE bytes (the test's records are small)
CHILD = (f"import sys; from labflow.server import transfer; transfer.PIECE_BYTES = {PIECE}; "
         "from labflow.console import main; sys.argv[0] = 'labflow'; main()")


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _source(root) -> tuple[Store, list[str], list[str]]:
    """A store with a design, a layout its run made, three noisy designs (~320 kB each) made from the
    layout, and an unrelated design; the references to push, and every id a push of them carries."""
    source = Store.create(root)
    a, lay, other = lineage(source)
    source.put("run", "layout.from-design", {
        "recipe": "layout.from-design", "config": {"levels": 1024}, "inputs": [a.id], "outputs": [lay.id],
        "labflow_version": "0.1.0", "git_commit": None, "host": "ws", "started": "2026-12-01T10:00:00+00:00",
        "ended": "2026-12-01T10:00:01+00:00", "wall_time_s": 1.0, "peak_memory_bytes": 1}, parents=[a.id])
    rng = np.random.default_rng(7)
    refs = [source.put("design", f"noise-{k}", design_meta(),
                       {"height": Array(rng.random((200, 200)) * 1e-6, "m")}, parents=[lay.id]).ref
            for k in range(3)] + [other.ref]
    return source, refs, transfer.closure(source, refs)


class KillAt:
    """ASGI middleware of a test: SIGKILLs process ``pid`` once ``at`` bytes of pushed bundles have
    arrived (counted over all the pushes it sees; ``at`` ``None``: only counts); ``ends`` are the
    counts at which each push's body ended."""

    def __init__(self, web, at: int | None) -> None:
        self.web, self.at, self.seen, self.pid, self.ends = web, at, 0, None, []

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["path"] != "/api/bundles":
            return await self.web(scope, receive, send)

        async def counted():
            message = await receive()
            self.seen += len(message.get("body", b""))
            if message["type"] == "http.request" and not message.get("more_body"):
                self.ends.append(self.seen)
            if self.at is not None and self.seen >= self.at and self.pid is not None:
                os.kill(self.pid, signal.SIGKILL)
                self.pid = None
            return message

        return await self.web(scope, counted, send)


def _wait_until(done, seconds: float = 60.0) -> None:
    deadline = time.monotonic() + seconds
    while not done() and time.monotonic() < deadline:
        time.sleep(0.02)


def _check_whole(server: Store, pieces: list[list[str]]) -> set[str]:
    """The server's store verifies, holds each piece whole or not at all, every record with its parents,
    one file per catalogued record and no temporary file; the ids it holds."""
    assert invoke("verify", "--store", server.root).exit_code == 0
    held = {r.id for r in server.log()}
    assert all(set(p) <= held or not set(p) & held for p in pieces), (pieces, held)
    assert all(set(r.parents) <= held for r in server.log())
    assert len(list(server.records_dir.rglob("*.h5"))) == len(held)
    assert not list(server.tmp_dir.iterdir())
    return held


@pytest.mark.slow  # ~20 s: ten clients in child processes, some twenty bundles imported
def test_a_client_killed_mid_push_at_ten_random_moments(tmp_path, served, monkeypatch):
    monkeypatch.setattr(transfer, "PIECE_BYTES", PIECE)
    source, refs, wanted = _source(tmp_path / "source")
    refs = refs[:1]  # noise-0 and its ancestors: two pieces
    wanted = transfer.closure(source, refs)
    pieces = transfer.units(source, wanted)
    assert [len(p) for p in pieces] == [3, 1]

    def server_of(n: int, at: int | None):
        store = Store.create(tmp_path / f"server{n}")
        (tmp_path / f"{n}.token").write_text(tokens.create(store.root, "write", "pc")[1])
        killer: list[KillAt] = []
        running = served(store, wrap=lambda web: killer.append(KillAt(web, at)) or killer[0])
        r = invoke("remote", "add", f"lab{n}", running.url, "--token-file", tmp_path / f"{n}.token",
                   "--store", source.root)
        assert r.exit_code == 0, r.output
        return store, killer[0]

    _, counter = server_of(0, None)  # a whole push, to learn how many bytes one sends
    assert invoke("push", *refs, "--to", "lab0", "--store", source.root).exit_code == 0
    total, ends = counter.seen, counter.ends
    assert len(ends) == len(pieces)
    moments = np.random.default_rng(26).integers(1, total, 10)
    killed = []
    for n, at in enumerate(moments, start=1):
        store, killer = server_of(n, int(at))
        child = subprocess.Popen([sys.executable, "-c", CHILD, "push", *refs, "--to", f"lab{n}",
                                  "--store", str(source.root)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        killer.pid = child.pid
        killed.append(child.pid)
        assert child.wait(timeout=120) == -signal.SIGKILL, at  # killed while sending
        _wait_until(lambda: not list(store.tmp_dir.iterdir()))  # noqa: B023 - the server noticed
        held = _check_whole(store, pieces)
        # the pieces sent whole before the moment are there; the one it cut is there only if the
        # moment fell in its last block (then the server had it all); none after it was sent
        cut = next(k for k, end in enumerate(ends) if end >= at)
        before = {i for p in pieces[:cut] for i in p}
        assert held in (before, before | set(pieces[cut])), (at, cut)
        r = invoke("push", *refs, "--to", f"lab{n}", "--store", source.root, "--json")
        assert r.exit_code == 0, r.output
        assert json.loads(r.stdout)["sent"] == [i for i in wanted if i not in held]  # only the rest
        assert _check_whole(store, pieces) == set(wanted)
    # a killed client's scratch bundles are left to the next writer of its store, which removes them
    assert {p.name.split("-")[0] for p in source.tmp_dir.iterdir()} <= {str(c) for c in killed}


def _interrupt_at(piece: int, verb: str):
    """A progress callback that stops a transfer halfway through its piece number ``piece`` (from 1)."""

    def progress(message: str, fraction: float) -> None:
        if message.startswith(f"record {piece}") and f"({verb}" in message:
            raise InputError("the line went down")

    return progress


def test_an_interrupted_push_and_pull_resume_sending_only_what_is_lacking(tmp_path, served, monkeypatch):
    monkeypatch.setattr(transfer, "PIECE_BYTES", PIECE)
    source, refs, wanted = _source(tmp_path / "source")
    server_store = Store.create(tmp_path / "server")
    (tmp_path / "w.token").write_text(tokens.create(server_store.root, "write", "pc")[1])
    server = served(server_store)
    remote = remotes.Remote("lab", server.url, str(tmp_path / "w.token"))

    with pytest.raises(InputError) as e:
        remotes.push(source, remote, refs, _interrupt_at(4, "sending"))  # the second piece
    assert "line went down (3 of 7 record(s) had arrived before and stay there; push again" in str(e.value)
    _wait_until(lambda: not list(server_store.tmp_dir.iterdir()))
    assert _check_whole(server_store, transfer.units(source, wanted)) == set(wanted[:3])
    seen: list[tuple[str, float]] = []
    moved = remotes.push(source, remote, refs, lambda m, f: seen.append((m, f)))
    assert moved.sent == moved.imported == wanted[3:]
    assert seen[0][0].startswith("record 1-2 of 4, design:noise-1@1 (sending")
    assert seen[-1] == (f"record 3-4 of 4, {source.get(wanted[-1]).ref} (sending)", 1.0)
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions)

    desk = Store.create(tmp_path / "desk")
    with pytest.raises(InputError, match=r"\(3 of 7 record\(s\) had arrived before and stay there; pull"):
        remotes.pull(desk, remote, refs, _interrupt_at(4, "receiving"))
    assert {r.id for r in desk.log()} == set(wanted[:3]) and not list(desk.tmp_dir.iterdir())
    assert desk.verify()
    seen.clear()
    moved = remotes.pull(desk, remote, refs, lambda m, f: seen.append((m, f)))
    assert moved.sent == moved.imported == wanted[3:] and desk.verify()
    assert seen[0][0].startswith("record 1-2 of 4, design:noise-1@1 (receiving")  # named by the server
    assert remotes.pull(desk, remote, refs).sent == []
    reader = tokens.create(server_store.root, "read")[1]
    for only, status in ((["../../etc/passwd"], 400), ("x" * 64, 400), ([7], 400), (["0" * 64], 404)):
        r = server.post_json("/api/bundle", {"only": only}, reader)
        assert r.status == status and "\n" not in r.json()["error"], (only, r.body)
    _wait_until(lambda: not list(server_store.tmp_dir.iterdir()))
    assert not list(server_store.tmp_dir.iterdir())


def test_pieces_keep_a_run_with_its_outputs_and_gather_small_records(tmp_path):
    source, refs, wanted = _source(tmp_path / "source")
    assert transfer.units(source, wanted) == [wanted]  # all together well under PIECE_BYTES
    assert transfer.units(source, wanted, 1) == [[wanted[0]], wanted[1:3], *([i] for i in wanted[3:])]
    noise = source.get(refs[0]).nbytes()
    assert transfer.units(source, wanted, 2 * noise) == [wanted[:3], wanted[3:5], wanted[5:]]
    assert transfer.units(source, []) == []


@pytest.mark.slow  # a CLI in a child process
def test_the_progress_bar_is_drawn_on_a_terminal(tmp_path, served, store, keys):
    from tests.terminal import on_a_terminal

    source, refs, wanted = _source(tmp_path / "source")
    (tmp_path / "w.token").write_text(keys["write"])
    invoke("remote", "add", "lab", served(store).url, "--token-file", tmp_path / "w.token",
           "--store", source.root)
    code, stdout, drawn = on_a_terminal([sys.executable, "-c", CHILD, "push", *refs, "--store",
                                         str(source.root)], 120)
    assert code == 0, (drawn, stdout)
    assert "sent 7 of 7 record(s); 7 imported" in stdout
    assert "push: record 1-3 of 7, " in drawn.decode(errors="replace") and "━" in drawn.decode()
    assert {r.id for r in store.log()} == set(wanted)


def test_no_progress_is_drawn_with_json(tmp_path, served, store, keys, monkeypatch):
    import contextlib

    from labflow.cli import remote as remote_cli

    bars: list[str] = []

    @contextlib.contextmanager
    def recorded(description):
        bars.append(description)
        yield lambda message, fraction: bars.append(message)

    monkeypatch.setattr(remote_cli, "progress_bar", recorded)
    source, refs, wanted = _source(tmp_path / "source")
    (tmp_path / "w.token").write_text(keys["write"])
    invoke("remote", "add", "lab", served(store).url, "--token-file", tmp_path / "w.token",
           "--store", source.root)
    r = invoke("push", refs[0], "--store", source.root, "--json")
    assert r.exit_code == 0 and bars == []
    r = invoke("push", *refs, "--store", source.root)
    assert r.exit_code == 0 and bars[0] == "push" and bars[1].startswith("record 1-3 of 3, design:unrelated")


def test_a_servers_closure_reply_is_checked_and_its_names_shown_only_when_plain():
    a, b = "a" * 64, "b" * 64
    reply = {"ids": [a, b], "units": [[a], [b]], "refs": ["design:lens@1", "[link=http://x]\x1b[2Jhi"]}
    assert remotes._pieces(reply, "remote lab") == ([a, b], [[a], [b]], {a: "design:lens@1", b: b[:12]})
    assert remotes._pieces({**reply, "refs": None}, "lab")[2] == {a: a[:12], b: b[:12]}
    for units in ([[a]], [[b], [a]], [[a, b], []], [a, b], None, [[a], [b, b]]):
        with pytest.raises(StoreError, match="pieces that are not its list of records"):
            remotes._pieces({**reply, "units": units}, "remote lab")
