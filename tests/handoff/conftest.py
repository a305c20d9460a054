"""Layouts for the handoff tests, as in-memory sources, and an independent KLayout reader.

Every OASIS file labflow's writer makes in these tests is read by KLayout when its test ends
(:func:`klayout_reads_every_oasis_file_written`): the files are found under the session's temporary
folder by the sha256 of the bytes the writer streamed, so a file a test damaged on purpose (other
bytes) is left out, and a sound one KLayout cannot read fails the test that wrote it.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np
import pytest

from labflow.handoff.package import LayoutSource
from labflow.handoff.raster import Polygons
from labflow.store.hashing import array_digest

RNG = np.random.default_rng(11)
LAYOUTS = {  # name: (gray, levels)
    "odd-2-levels": (RNG.integers(0, 2, (37, 23)).astype(np.uint16), 2),
    "odd-1024-levels": (RNG.integers(0, 1024, (29, 41)).astype(np.uint16), 1024),
    "single-pixel": (np.array([[5]], np.uint16), 8),
    "one-level": (np.full((9, 7), 3, np.uint16), 4),
    "checkerboard": ((np.indices((16, 17)).sum(0) % 2 * 200).astype(np.uint16), 256),
}


_STREAMED: set[str] = set()  # sha256 of every OASIS stream the writer finished in this session
_CHECKED: set[tuple[str, str]] = set()


class _Hashing:
    """A binary file whose writes are also hashed."""

    def __init__(self, file) -> None:
        self.file, self.sha = file, hashlib.sha256()

    def write(self, data) -> int:
        self.sha.update(data)
        return self.file.write(data)


@pytest.fixture(scope="session", autouse=True)
def _oasis_streams_hashed():
    from labflow.io import oasis

    init, close = oasis.OasisWriter.__init__, oasis.OasisWriter.close

    def hashing_init(self, file, *args, **kwargs) -> None:
        init(self, _Hashing(file), *args, **kwargs)

    def hashing_close(self) -> None:
        close(self)
        _STREAMED.add(self.file.sha.hexdigest())

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(oasis.OasisWriter, "__init__", hashing_init)
        patch.setattr(oasis.OasisWriter, "close", hashing_close)
        yield


@pytest.fixture(autouse=True)
def klayout_reads_every_oasis_file_written(tmp_path_factory, _oasis_streams_hashed):
    """After each test: every ``.oas`` file under the session's temporary folder, changed since the
    test began and holding the bytes the writer streamed, is read by KLayout (one top cell, 1 nm)."""
    began = time.time() - 1.0
    yield
    import klayout.db as kdb

    for path in tmp_path_factory.getbasetemp().rglob("*.oas"):
        try:
            if path.stat().st_mtime < began:
                continue
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError:  # removed meanwhile
            continue
        if digest not in _STREAMED or (str(path), digest) in _CHECKED:
            continue
        _CHECKED.add((str(path), digest))
        ly = kdb.Layout()
        try:
            ly.read(str(path))
        except RuntimeError as e:
            pytest.fail(f"KLayout cannot read {path}, written by labflow's OASIS writer: {e}")
        assert len(ly.top_cells()) == 1 and abs(ly.dbu - 1e-3) < 1e-12, path


def source(gray: np.ndarray, levels: int, pitch_m=(1e-6, 1e-6), ref: str = "layout:test@1") -> LayoutSource:
    """A :class:`LayoutSource` over an in-memory array, tiled like a store record."""
    def tiles(t):
        for i in range(0, gray.shape[0], t[0]):
            for j in range(0, gray.shape[1], t[1]):
                yield ((slice(i, min(i + t[0], gray.shape[0])), slice(j, min(j + t[1], gray.shape[1]))),
                       gray[i:i + t[0], j:j + t[1]])

    return LayoutSource(gray.shape, pitch_m, levels, str(gray.dtype), array_digest(gray), tiles,
                        {"id": "0" * 64, "ref": ref, "polarity": "depth"})


def klayout_polygons(path: Path) -> tuple[Polygons, np.ndarray]:
    """Every polygon of the top cell, flattened by KLayout, in nm, with its layer (gray)."""
    import klayout.db as kdb

    ly = kdb.Layout()
    ly.read(str(path))
    assert abs(ly.dbu - 1e-3) < 1e-12  # 1 nm in µm
    top = ly.top_cell()
    pts, sizes, layers = [], [], []
    for li in ly.layer_indexes():
        it = top.begin_shapes_rec(li)
        while not it.at_end():
            poly = it.shape().polygon.transformed(it.trans())
            hull = [(p.x, p.y) for p in poly.each_point_hull()]
            assert poly.holes() == 0
            pts += hull
            sizes.append(len(hull))
            layers.append(ly.get_info(li).layer)
            it.next()
    layers = np.array(layers, np.int64)
    return Polygons(np.array(pts, np.int64).reshape(-1, 2), np.r_[0, np.cumsum(sizes)].astype(np.int64),
                    layers), layers
