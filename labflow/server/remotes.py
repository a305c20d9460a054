"""The client's side: named remotes of a store, and push / pull of records through a server.

A store's remotes are listed in ``remotes.json`` in its folder (name, URL, and the file that holds
the token, never the token itself). Push and pull move a record and its ancestors, and only the
records the other side lacks: the sender learns which content ids the receiver holds, and leaves
those out. What is sent travels in pieces of whole records (:func:`labflow.server.transfer.units`),
one bundle each, which the receiver imports with :func:`labflow.store.bundle.import_bundle`, all or
nothing; so a transfer cut short (a lost connection, a killed client) keeps the pieces that arrived,
and the next one resumes with what is still lacking.
"""

from __future__ import annotations

import functools
import http.client
import json
import os
import re
import ssl
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from labflow.errors import InputError, LabflowError, NotFoundError, StoreError, reason
from labflow.server import transfer
from labflow.store import h5layout
from labflow.store.bundle import export_bundle, import_bundle
from labflow.store.store import Store

REMOTES_FILE = "remotes.json"
TIMEOUT_S = 600.0
BLOCK = 1 << 20
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_SHOWN = re.compile(r"[\w.:@+-]{1,200}", re.ASCII)  # a remote's name of a record, safe to show
_URL = re.compile(r"^https?://[^/?#\s]+(/[^?#\s]*)?$")

Progress = Callable[[str, float], None]


class Unreachable(StoreError):
    """No server answered at a remote's address."""


@dataclass(frozen=True)
class Remote:
    """A named server: its base URL and the file holding its token (``None``: no token sent)."""

    name: str
    url: str
    token_file: str | None


def load(root: Path) -> dict[str, Remote]:
    """The remotes of the store at ``root``, by name."""
    path = Path(root) / REMOTES_FILE
    try:
        data = json.loads(path.read_text())
        return {n: Remote(n, r["url"], r["token_file"]) for n, r in data["remotes"].items()}
    except FileNotFoundError:
        return {}
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as e:
        raise StoreError(f"{path} is not a list of remotes ({reason(e)}); remove it and add the "
                         f"remotes again with `labflow remote add`") from None


def _save(root: Path, remotes: dict[str, Remote]) -> None:
    path = Path(root) / REMOTES_FILE
    tmp = path.with_name(f".{REMOTES_FILE}.{os.getpid()}.tmp")
    data = {"remotes": {n: {"url": r.url, "token_file": r.token_file} for n, r in sorted(remotes.items())}}
    try:
        tmp.write_text(json.dumps(data, indent=2) + "\n")
        h5layout.fsync_file(tmp)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise StoreError(f"cannot write {path}: {reason(e)}; no remote was changed") from e


def add(root: Path, name: str, url: str, token_file: Path | None) -> Remote:
    """Add the remote ``name`` at ``url`` to the store at ``root``.

    Raises
    ------
    InputError
        For a malformed name or URL, a name in use, or a token file that cannot be read.
    """
    if not _NAME.match(name):
        raise InputError(f"remote name {name[:70]!r} must be 1-64 letters, digits, '.', '_' or '-'")
    if not _URL.match(url):
        raise InputError(f"remote URL {url[:100]!r} must be http://HOST[:PORT][/PATH] or https://...")
    remotes = load(root)
    if name in remotes:
        raise InputError(f"remote {name!r} exists ({remotes[name].url}); remove it first with "
                         f"`labflow remote remove {name}`")
    if token_file is not None:
        _read_token(str(token_file.resolve()), name)
    remote = Remote(name, url.rstrip("/"), None if token_file is None else str(token_file.resolve()))
    _save(root, {**remotes, name: remote})
    return remote


def remove(root: Path, name: str) -> None:
    remotes = load(root)
    if name not in remotes:
        raise NotFoundError(f"no remote named {name[:70]!r} (remotes: {', '.join(remotes) or 'none'})")
    _save(root, {n: r for n, r in remotes.items() if n != name})


def pick(root: Path, name: str | None) -> Remote:
    """The remote ``name``, or the only remote when ``name`` is ``None``."""
    remotes = load(root)
    if name is None:
        if len(remotes) == 1:
            return next(iter(remotes.values()))
        raise InputError(f"store {root} has {len(remotes)} remotes ({', '.join(remotes) or 'none'}); "
                         f"name one (--to / --from), or add one with `labflow remote add NAME URL`")
    if name not in remotes:
        raise NotFoundError(f"no remote named {name[:70]!r} in store {root} "
                            f"(remotes: {', '.join(remotes) or 'none'}); add it with `labflow remote add`")
    return remotes[name]


def _read_token(path: str, name: str) -> str:
    try:
        secret = Path(path).read_text().strip()
    except OSError as e:
        raise InputError(f"token file {path} of remote {name} is unreadable: {reason(e)}") from None
    if not re.fullmatch(r"[0-9a-f]{64}", secret):
        raise InputError(f"token file {path} of remote {name} does not hold a token (64 hex digits, "
                         f"as `labflow serve token create` prints)")
    return secret


class _Closing(http.client.HTTPConnection):
    """A connection closed at once when sending a request fails in any way (an error, Ctrl-C), so
    that the server sees the end of a body sent halfway and drops it, whoever still holds this."""

    def request(self, *args: Any, **kwargs: Any) -> None:
        try:
            super().request(*args, **kwargs)
        except BaseException:
            self.close()
            raise


class _ClosingTLS(_Closing, http.client.HTTPSConnection):
    pass


class _HTTP(urllib.request.HTTPHandler):
    """Plain HTTP sending request bodies in :data:`BLOCK` pieces (http.client's default is 8 KiB)."""

    def http_open(self, req: urllib.request.Request) -> Any:
        return self.do_open(functools.partial(_Closing, blocksize=BLOCK), req)


class _HTTPS(urllib.request.HTTPSHandler):
    """HTTPS (the system's trusted certificates, or ``SSL_CERT_FILE``), bodies in :data:`BLOCK` pieces."""

    def https_open(self, req: urllib.request.Request) -> Any:
        return self.do_open(functools.partial(_ClosingTLS, blocksize=BLOCK,
                                              context=ssl.create_default_context()), req)


_OPENER = urllib.request.build_opener(_HTTP(), _HTTPS())


class _Counting:
    """A file read by urllib in blocks, reporting the fraction sent."""

    def __init__(self, f: IO[bytes], total: int, progress: Progress) -> None:
        self.f, self.total, self.sent, self.progress = f, total, 0, progress

    def read(self, n: int = -1) -> bytes:
        block = self.f.read(BLOCK if n is None or n < 0 else n)
        self.sent += len(block)
        self.progress("sending", self.sent / self.total if self.total else 1.0)
        return block


class Client:
    """Requests to one remote's server, with its token; every failure becomes one :class:`LabflowError`."""

    def __init__(self, remote: Remote) -> None:
        self.remote = remote

    def _open(self, path: str, body: Any = None, content_type: str = "", length: int = 0) -> Any:
        headers = {"Content-Type": content_type, "Content-Length": str(length)} if body is not None else {}
        if self.remote.token_file:
            headers["Authorization"] = f"Bearer {_read_token(self.remote.token_file, self.remote.name)}"
        request = urllib.request.Request(self.remote.url + path, data=body, headers=headers,
                                         method="GET" if body is None else "POST")
        where = f"remote {self.remote.name} ({self.remote.url})"
        try:
            return _OPENER.open(request, timeout=TIMEOUT_S)
        except urllib.error.HTTPError as e:
            try:
                message = json.loads(e.read()).get("error", "")
            except (ValueError, AttributeError):
                message = ""
            error = NotFoundError if e.code == 404 else InputError if e.code in (400, 401, 403, 413) \
                else StoreError
            raise error(f"{where} refused the request ({e.code}): {message or e.reason}") from None
        except (BrokenPipeError, ConnectionResetError):
            raise StoreError(f"{where} closed the connection before the request was sent whole (it refuses "
                             f"a request it cannot take before reading it: a revoked token, a bundle over "
                             f"its limit); nothing was imported there") from None
        except (urllib.error.URLError, OSError) as e:
            cause = e.reason if isinstance(e, urllib.error.URLError) else e
            if isinstance(cause, ssl.SSLError):
                raise StoreError(f"{where}: TLS failed ({getattr(cause, 'verify_message', None) or cause}); "
                                 f"for a certificate of the lab's own CA give it with SSL_CERT_FILE=ca.pem") \
                    from None
            raise Unreachable(f"cannot reach {where}: {cause}; is `labflow serve` running there?") from None

    def ask(self, path: str, data: dict[str, Any] | None = None) -> dict[str, Any]:
        """The JSON reply to a GET of ``path`` (``data`` ``None``) or a POST of ``data`` to it."""
        body = None if data is None else json.dumps(data).encode()
        with self._open(path, body, "application/json", len(body or b"")) as response:
            try:
                reply = json.loads(response.read())
            except ValueError:
                raise StoreError(f"remote {self.remote.name} answered {path} with something not JSON; "
                                 f"is {self.remote.url} a labflow server?") from None
        if not isinstance(reply, dict):
            raise StoreError(f"remote {self.remote.name} answered {path} with an unexpected reply")
        return reply

    def upload(self, bundle: Path, progress: Progress) -> dict[str, Any]:
        """Push a bundle file; first asks whether this token may push it (the server refuses a push it
        cannot take before reading it, which the sender sees only as a closed connection)."""
        size = bundle.stat().st_size
        info = self.ask("/api/access")
        where = f"remote {self.remote.name} ({self.remote.url})"
        if info.get("access") != "write":
            raise InputError(f"{where} takes pushes only with a write token, and this remote's token "
                             f"{'may only read' if info.get('access') else 'is none'}; ask its keeper for "
                             f"one (`labflow serve token create --write`) and give it with --token-file")
        limit = info.get("max_push_bytes")
        if isinstance(limit, int) and size > limit:
            raise InputError(f"the bundle is {size} bytes, over the push limit of {where} ({limit} bytes); "
                             f"push fewer records at a time, or serve with a larger --max-push-gib")
        with open(bundle, "rb") as f:
            body = _Counting(f, size, progress)
            with self._open("/api/bundles", body, "application/x-hdf5", size) as response:
                return dict(json.loads(response.read()))

    def download(self, data: dict[str, Any], dest: Path, progress: Progress) -> None:
        body = json.dumps(data).encode()
        with self._open("/api/bundle", body, "application/json", len(body)) as response, \
                open(dest, "wb") as f:
            total = int(response.headers.get("Content-Length") or 0)
            got = 0
            while block := response.read(BLOCK):
                f.write(block)
                got += len(block)
                progress("receiving", got / total if total else 0.0)
            if total and got != total:
                raise StoreError(f"remote {self.remote.name} sent {got} of {total} bytes; "
                                 f"nothing was imported; retry")


def check(remote: Remote, wait_s: float = 0.0) -> str | None:
    """The access the remote's server grants this remote's token (``"read"``, ``"write"`` or ``None``
    for public reading), waiting up to ``wait_s`` seconds for a server that is not up yet."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            access = Client(remote).ask("/api/access").get("access")
            return access if access in ("read", "write") else None
        except Unreachable:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.2)


@dataclass(frozen=True)
class Moved:
    """What a push or pull did: the ids of the records asked for with their ancestors, those sent
    (the ones the other side lacked) and those the receiver stored."""

    wanted: list[str]
    sent: list[str]
    imported: list[str]


def _none(message: str, fraction: float) -> None:
    pass


def _per_record(progress: Progress, done: int, piece: list[str], total: int, name: str) -> Progress:
    """``progress`` of a transfer of ``total`` records, from that of the piece after ``done`` records."""
    span = f"{done + 1}" if len(piece) == 1 else f"{done + 1}-{done + len(piece)}"

    def update(message: str, fraction: float) -> None:
        progress(f"record {span} of {total}, {name} ({message})", (done + fraction * len(piece)) / total)

    return update


def _cut_short(e: LabflowError, verb: str, done: int, total: int) -> LabflowError:
    """``e`` with what of a transfer arrived before it (that stays; the next one sends only the rest)."""
    if not done:
        return e
    return type(e)(f"{e} ({done} of {total} record(s) had arrived before and stay there; "
                   f"{verb} again to send only the rest)")


def push(store: Store, remote: Remote, refs: Sequence[str], progress: Progress = _none) -> Moved:
    """Send the records ``refs`` name, with the ancestors the remote lacks, to the remote's store.

    They travel in pieces (:func:`labflow.server.transfer.units`, mostly one record each), each one
    bundle that the server stores whole or not at all; a push cut short keeps the pieces that
    arrived, and the next push sends only what the remote still lacks.
    """
    client = Client(remote)
    wanted = transfer.closure(store, refs)
    absent = set(transfer.id_list(client.ask("/api/missing", {"ids": wanted}).get("missing"),
                                  f"remote {remote.name}'s reply"))
    lacking = [i for i in wanted if i in absent]
    sent: list[str] = []
    imported: list[str] = []
    for piece in transfer.units(store, lacking):
        path = store.scratch_path()
        step = _per_record(progress, len(sent), piece, len(lacking), store.get(piece[-1]).ref)
        try:
            export_bundle(store, piece, path, force=True, have=transfer.outside_parents(store, piece))
            reply = client.upload(path, step)
        except LabflowError as e:
            raise _cut_short(e, "push", len(sent), len(lacking)) from e
        finally:
            path.unlink(missing_ok=True)
        sent += piece
        imported += [i for i in reply.get("imported", []) if isinstance(i, str)]
    return Moved(wanted, sent, imported)


def _pieces(reply: dict[str, Any], where: str) -> tuple[list[str], list[list[str]], dict[str, str]]:
    """The ids, pieces and names of a server's ``/api/closure`` reply, checked: the pieces, in order,
    are the ids; a name (only shown, on a terminal) is ``kind:name@version`` in plain characters, or
    the id's first digits stand for it."""
    ids = transfer.id_list(reply.get("ids"), f"{where}'s reply")
    pieces = reply.get("units")
    if not isinstance(pieces, list) or not all(isinstance(p, list) and p for p in pieces) \
            or [i for p in pieces for i in p] != ids:
        raise StoreError(f"{where} answered with pieces that are not its list of records; "
                         f"is it a labflow server of this version?")
    refs = reply.get("refs")
    if not isinstance(refs, list) or len(refs) != len(ids):
        refs = [None] * len(ids)
    names = {i: r if isinstance(r, str) and _SHOWN.fullmatch(r) else i[:12] for i, r in zip(ids, refs)}
    return ids, pieces, names


def pull(store: Store, remote: Remote, refs: Sequence[str], progress: Progress = _none) -> Moved:
    """Fetch the records ``refs`` name on the remote, with the ancestors this store lacks, into ``store``.

    Piece by piece as :func:`push` sends them: a pull cut short keeps what arrived whole.
    """
    store._require_writable("pull records into it")
    client = Client(remote)
    wanted, pieces, names = _pieces(client.ask("/api/closure", {"refs": list(refs)}),
                                    f"remote {remote.name}")
    lacking = set(transfer.missing(store, wanted))
    todo = [kept for p in pieces if (kept := [i for i in p if i in lacking])]
    total = sum(len(p) for p in todo)
    sent: list[str] = []
    imported: list[str] = []
    for piece in todo:
        path = store.scratch_path()
        step = _per_record(progress, len(sent), piece, total, names[piece[-1]])
        try:
            client.download({"only": piece}, path, step)
            got, _ = import_bundle(store, path)
        except LabflowError as e:
            raise _cut_short(e, "pull", len(sent), total) from e
        finally:
            path.unlink(missing_ok=True)
        sent += piece
        imported += got
    return Moved(wanted, sent, imported)
