"""Access tokens of a store's server, kept hashed in ``server-tokens.json`` in the store folder.

A token is 32 random bytes written as 64 hex digits; the file keeps only its SHA-256, its name, its
access (``read`` or ``write``) and when it was made. The secret is shown once, when it is created.
The file is replaced whole (written beside it, then renamed), so a reader sees the old or the new
list, never half of one; the server re-reads it whenever it changed, so a revoked token is refused
from the next request on. The store's own checks (``labflow verify``, ``store rebuild``) look only
at ``records/`` and ``tmp/`` and never see this file.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

from labflow.errors import InputError, NotFoundError, StoreError, reason
from labflow.store import h5layout
from labflow.store.lock import writer_lock
from labflow.store.store import now_utc

TOKENS_FILE = "server-tokens.json"
ACCESS = ("read", "write")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_SECRET = re.compile(r"^[0-9a-f]{64}$")


@dataclass(frozen=True)
class Token:
    """One stored token: its name, access (``read`` or ``write``), hash and creation time."""

    name: str
    access: str
    sha256: str
    created: str


def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode("ascii")).hexdigest()


def load(root: Path) -> list[Token]:
    """The tokens of the store at ``root`` (none where the file does not exist).

    Raises
    ------
    StoreError
        When the file is unreadable or not a token list (the server then refuses every token).
    """
    path = Path(root) / TOKENS_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return []
    except (OSError, ValueError) as e:
        raise StoreError(f"token file {path} is unreadable ({reason(e)}); "
                         f"recreate the tokens with `labflow serve token create`") from e
    try:
        tokens = [Token(t["name"], t["access"], t["sha256"], t["created"]) for t in data["tokens"]]
    except (TypeError, KeyError) as e:
        raise StoreError(f"token file {path} is not a labflow token list ({e}); "
                         f"recreate the tokens with `labflow serve token create`") from None
    if any(t.access not in ACCESS or not isinstance(t.sha256, str) for t in tokens):
        raise StoreError(f"token file {path} holds an entry with an unknown access; "
                         f"recreate the tokens with `labflow serve token create`")
    return tokens


def _save(root: Path, tokens: list[Token]) -> None:
    path = Path(root) / TOKENS_FILE
    tmp = path.with_name(f".{TOKENS_FILE}.{os.getpid()}.tmp")
    data = {"format": "labflow-server-tokens", "tokens": [t.__dict__ for t in tokens]}
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(data, indent=2) + "\n")
        h5layout.fsync_file(tmp)
        os.replace(tmp, path)
        h5layout.fsync_dir(path.parent)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise StoreError(f"cannot write the token file {path}: {reason(e)}; no token was changed") from e


def create(root: Path, access: str, name: str | None = None) -> tuple[Token, str]:
    """Make a new token; returns it and its secret (shown to the user once, never stored).

    Parameters
    ----------
    root
        The store folder.
    access
        ``"read"`` (browse, pull) or ``"write"`` (also push).
    name
        What to call it (letters, digits, ``.``, ``_``, ``-``); default ``<access>-<n>``.
    """
    if access not in ACCESS:
        raise InputError(f"token access {access!r} is neither read nor write")
    with writer_lock(Path(root) / "writer.lock"):
        tokens = load(root)
        if name is None:
            n = 1
            while any(t.name == f"{access}-{n}" for t in tokens):
                n += 1
            name = f"{access}-{n}"
        if not _NAME.match(name):
            raise InputError(f"token name {name[:70]!r} must be 1-64 letters, digits, '.', '_' or '-', "
                             f"starting with a letter or digit")
        if any(t.name == name for t in tokens):
            raise InputError(f"a token named {name!r} exists; choose another --name or revoke it first")
        secret = secrets.token_hex(32)
        token = Token(name, access, _digest(secret), now_utc())
        _save(root, [*tokens, token])
    return token, secret


def revoke(root: Path, name: str) -> Token:
    """Remove the token ``name``; the server refuses it from its next request on."""
    with writer_lock(Path(root) / "writer.lock"):
        tokens = load(root)
        gone = [t for t in tokens if t.name == name]
        if not gone:
            known = ", ".join(t.name for t in tokens) or "none"
            raise NotFoundError(f"no token named {name[:70]!r} in store {root} (tokens: {known})")
        _save(root, [t for t in tokens if t.name != name])
    return gone[0]


def match(tokens: list[Token], secret: str) -> Token | None:
    """The token whose hash is the secret's, compared in constant time; ``None`` for no match."""
    if not _SECRET.match(secret):
        return None
    digest = _digest(secret)
    found = None
    for t in tokens:
        if hmac.compare_digest(t.sha256, digest):
            found = t
    return found


class TokenFile:
    """The token list of a running server, re-read whenever the file changed (its inode, size or time)."""

    def __init__(self, root: Path) -> None:
        self.path = Path(root) / TOKENS_FILE
        self._stamp: tuple[int, int, int] | None = None
        self._tokens: list[Token] = []

    def current(self) -> list[Token]:
        try:
            st = os.stat(self.path)
            stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        except FileNotFoundError:
            self._stamp, self._tokens = None, []
            return []
        if stamp != self._stamp:
            self._tokens = load(self.path.parent)
            self._stamp = stamp
        return self._tokens
