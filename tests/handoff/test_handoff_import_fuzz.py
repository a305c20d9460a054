"""Seeded fuzz of `labflow layout import` over labflow's own GDS and OASIS exports (issue 22, item 8).

Each damaged copy must be refused in one line (exit 2, no traceback; a crash or hang of gdstk stays
in its child process and is reported in that line), or import as the identical layout (same gray
sha256, levels and origin), or change only a free field listed in :data:`FREE`. GDSII has no
checksum, so a flipped byte can only be caught by the format's structure and the writer's rules:
besides a random sample, the record type byte and a payload byte of every record type the file
holds are flipped.
A layer number is a gray level and a coordinate a position, so a flip that keeps them valid (on
the grid, Manhattan, no overlap) reads as another valid layout; those records are listed in
:data:`UNDETECTABLE`, and the record then keeps the damaged file's own sha256 (checked), so it
names the bytes it came from. The OASIS file here carries a CRC32 validation signature (gdstk
writes it from the exported GDS): any flip is refused or reads identically. (The handoff export's
own OASIS has no signature, so a flip in it can read as another layout, as in a GDS.)
"""

from __future__ import annotations

import hashlib
import json
import random
import struct

import gdstk
import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Array, Store

STRNAME, LAYER, XY = 0x06, 0x0D, 0x10
# GDSII record types whose bytes may change what is stored without changing the layout, with the
# metadata field they change: the top cell's name is kept as extra.top_cell
FREE = {STRNAME: {"top_cell"}}
# GDSII records whose valid values are all valid layouts: no reader can tell a flip in them
UNDETECTABLE = {LAYER: {"gray"}, XY: {"gray", "shape", "gds_origin_m"}}


def _invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A 12 x 16 layout of 5 levels exported as a tiled GDS (cells and references), and that GDS
    as an OASIS with a CRC32 signature."""
    root = tmp_path_factory.mktemp("fuzz")
    store = Store.create(root / "labstore")
    gray = np.random.default_rng(3).integers(1, 6, (12, 16)).astype(np.uint16)
    store.put("layout", "lens", {"pitch_m": [2e-6, 2e-6], "levels": 1024, "polarity": "depth"},
              {"gray": Array(gray, "1", pitch=(2e-6, 2e-6))})
    out = _invoke("handoff", "export", "layout:lens", "--format", "gds", "--tile-mm", "0.01", "-o",
                  root / "pkg", "--store", store.root)
    assert out.exit_code == 0, out.output
    pkg = root / "pkg"
    gdstk.read_gds(str(pkg / "lens.gds")).write_oas(str(pkg / "lens.oas"), validation="crc32")
    return store, pkg


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(start, end, record type) of each GDSII record, read from the declared lengths."""
    spans, i = [], 0
    while i + 4 <= len(data):
        n, rtype = struct.unpack(">HB", data[i:i + 3])
        if n < 4:
            break
        spans.append((i, i + n, rtype))
        i += n
    return spans


def _outcome(store, path, name):
    """("refused", message) or ("read", {gray sha256, levels, extra}) for one import."""
    out = _invoke("layout", "import", path, "--pitch", "2um", "--name", name, "--store", store.root, "--json")
    if out.exit_code:
        return out.exit_code, out.stderr
    rec = store.get(json.loads(out.stdout)["outputs"][0]["id"])
    gray = rec.read("gray")
    assert rec.metadata["source"]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    return 0, {"gray": hashlib.sha256(gray.tobytes()).hexdigest(), "shape": gray.shape,
               "levels": rec.metadata["levels"], **rec.metadata["extra"]}


def _flips(data: bytes, seed: int, n: int, fmt: str) -> list[tuple[int, int]]:
    """(offset, xor mask): ``n`` random ones and, for GDS, in the first record of each type, its
    record type byte (0x19: a BOUNDARY becomes an ENDEL, a LAYER an unknown type) and the middle
    of its payload."""
    rng = random.Random(seed)
    flips = [(rng.randrange(len(data)), rng.randrange(1, 256)) for _ in range(n)]
    if fmt == "gds":
        first: dict[int, tuple[int, int]] = {}
        for start, end, rtype in _records(data):
            first.setdefault(rtype, (start, end))
        for start, end in first.values():
            flips.append((start + 2, 0x19))
            if end - start > 4:
                flips.append((start + 4 + (end - start - 4) // 2, 0x01))
    return flips


@pytest.mark.slow
@pytest.mark.parametrize(("suffix", "n", "seed"), [(".gds", 8, 22), (".oas", 8, 23)])
def test_flipped_bytes_are_refused_in_one_line_or_read_identically(exported, tmp_path, suffix, n, seed):
    store, pkg = exported
    original = (pkg / f"lens{suffix}").read_bytes()
    code, baseline = _outcome(store, pkg / f"lens{suffix}", "base")
    assert code == 0, baseline
    records = _records(original) if suffix == ".gds" else []
    refused = 0
    for k, (offset, mask) in enumerate(_flips(original, seed, n, suffix[1:])):
        data = bytearray(original)
        data[offset] ^= mask
        path = tmp_path / f"flip{k}{suffix}"
        path.write_bytes(bytes(data))
        code, got = _outcome(store, path, f"flip{k}")
        where = f"byte {offset} ^ {mask:#04x} of lens{suffix}"
        if code:
            assert code == 2 and "Traceback" not in got, f"{where}: exit {code}: {got}"
            assert len(got.strip().splitlines()) == 1 and str(path) in got, f"{where}: {got}"
            refused += 1
            continue
        changed = {key for key in baseline if got[key] != baseline[key]}
        rtype = next((t for s, e, t in records if s <= offset < e), None)
        allowed = FREE.get(rtype, set()) | UNDETECTABLE.get(rtype, set())
        assert changed <= allowed, f"{where} (record {rtype}) imported changed: {changed}"
    assert refused > 0
