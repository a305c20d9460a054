"""Record references as users type them: an id (or a prefix of one), or ``kind:name@version``."""

from __future__ import annotations

import re
from dataclasses import dataclass

from labflow.errors import NotFoundError

_ID = re.compile(r"^[0-9a-f]{6,64}$")
_NAMED = re.compile(r"^(?:(?P<kind>[a-z_]+):)?(?P<name>[A-Za-z0-9][A-Za-z0-9._+-]*)"
                    r"(?:@(?P<version>latest|\d+))?$")


@dataclass(frozen=True)
class Ref:
    """A parsed reference: either ``id_prefix`` or a name with optional kind and version."""

    text: str
    id_prefix: str | None = None
    kind: str | None = None
    name: str | None = None
    version: int | None = None  # None means @latest


def parse_ref(text: str) -> Ref:
    """Parse ``abc123…``, ``name``, ``name@3``, ``kind:name`` or ``kind:name@latest``.

    A string of 6 to 64 lowercase hex digits is taken as an id prefix.
    """
    text = text.strip()
    if _ID.match(text):
        return Ref(text, id_prefix=text)
    m = _NAMED.match(text)
    if not m:
        raise NotFoundError(f"'{text}' is not a record reference; use an id (6+ hex digits) or "
                            f"kind:name@version, e.g. design:cat-hologram@3 or design:cat-hologram@latest")
    version = m["version"]
    return Ref(text, kind=m["kind"], name=m["name"],
               version=None if version in (None, "latest") else int(version))
