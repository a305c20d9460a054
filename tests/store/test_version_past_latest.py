"""A reference to a version past the latest names the latest one."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.errors import NotFoundError
from labflow.store import Array, Store


def test_a_version_past_the_latest_names_the_latest(tmp_path):
    store = Store.create(tmp_path / "labstore")
    source = {"filename": "ring.png", "sha256": "0" * 64, "format": "png"}
    for value in (1.0, 0.5):
        store.put("target", "ring", {"description": "a ring", "source": source},
                  {"intensity": Array(np.full((4, 4), value, np.float32), "1")})
    for ref in ("target:ring@99", "ring@3"):
        with pytest.raises(NotFoundError, match="the latest version is target:ring@2"):
            store.resolve(ref)
    assert store.get("target:ring@2").version == 2
    with pytest.raises(NotFoundError, match="did you mean"):
        store.resolve("target:rink@1")
