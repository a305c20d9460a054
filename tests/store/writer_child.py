"""A writer process for the crash and two-writer tests: puts records and prints each committed id.

Usage: python writer_child.py STORE TAG COUNT [LOCK_TIMEOUT_S]
Record i of tag T holds deterministic data (seeded by T and i), so the parent can check contents.
"""

from __future__ import annotations

import sys
import zlib

import jsonschema  # noqa: F401  (with the writer below: loaded before "ready", as in a writer at work)
import numpy as np

from labflow.store import Array, Store
from labflow.store import writer as _writer  # noqa: F401  (h5py, hdf5plugin)


def content(tag: str, i: int) -> np.ndarray:
    """The height map record ``i`` of writer ``tag`` stores (sizes vary to land kills anywhere)."""
    rng = np.random.default_rng([zlib.crc32(tag.encode()), i])
    side = int(rng.choice([4, 64, 256, 700]))
    return rng.random((side, side + 3)) * 1e-6


def main() -> None:
    root, tag, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
    timeout = float(sys.argv[4]) if len(sys.argv) > 4 else 60.0
    store = Store.open(root, lock_timeout_s=timeout)
    print("ready", flush=True)
    for i in range(count):
        meta = {"pitch_m": [1e-6, 1e-6], "wavelengths_m": [550e-9], "polarity": "height",
                "description": f"{tag}-{i}"}
        rec = store.put("design", "shared-name", meta, {"height": Array(content(tag, i), "m")})
        print(f"committed {rec.id} {tag} {i}", flush=True)


if __name__ == "__main__":
    main()
