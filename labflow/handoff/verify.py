"""Read a handoff package back and prove it writes the layout: pixels, geometry rules, checksums.

Each file is re-read by a reader other than the one that wrote it (gdstk for GDS and OASIS,
tifffile for TIFF, OpenCV for PNG and BMP), rasterised back onto the pitch grid and compared with
the layout: with the layout itself where the caller can supply it (the store record), and always
with the layout's content hash in the manifest. The vector files must also keep the Heidelberg
DWL 66 conversion rules: no doubled consecutive vertices, no self-crossing, no polygon over or
inside another on any layer (every pixel covered at most once), at most 8,192 cell definitions and
references, reference depth at most 16, coordinates within ±2000 mm, at most 8,190 vertices.
"""

from __future__ import annotations

import json
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import InputError
from labflow.handoff.grid import MAX_EXTENT_M, Grid
from labflow.handoff.package import MANIFEST, MAX_CELLS_AND_REFS, LayoutSource, sha256_file
from labflow.handoff.raster import Polygons, crossing_edges, doubled_vertices, rasterise
from labflow.validate import check_pitch

MAX_VERTICES = 8190
MAX_PIXELS = 1 << 36  # a manifest claiming more pixels than a 2 m layout at 10 nm is not trusted
MAX_REF_DEPTH = 16


@dataclass
class FileReport:
    """What was found in one file of the package."""

    path: str
    format: str
    identical: bool = False
    polygons: int | None = None
    vertices: int | None = None
    per_level: dict[int, list[int]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, "format": self.format, "identical": self.identical,
                "polygons": self.polygons, "vertices": self.vertices}


@dataclass
class PackageReport:
    """The verdict on a package; falsy when any check failed."""

    folder: str
    files: list[FileReport] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    layout: str = ""
    against: str = "manifest hash"

    @property
    def ok(self) -> bool:
        return not self.problems and all(not f.problems and f.identical for f in self.files)

    def __bool__(self) -> bool:
        return self.ok

    @property
    def verdict(self) -> str:
        """One line: the first problem, or what was proved."""
        for p in self.problems:
            return f"{self.folder}: {p}"
        for f in self.files:
            if f.problems:
                return f"{self.folder}: {f.path}: {f.problems[0]}"
        vec = [f for f in self.files if f.polygons is not None]
        rules = (f"; {max(f.polygons or 0 for f in vec)} polygons, no overlaps, DWL 66 rules hold"
                 if vec else "")
        return (f"{self.folder}: OK, {len(self.files)} file(s) ({', '.join(f.format for f in self.files)}) "
                f"pixel-identical to {self.layout} (checked against the {self.against}){rules}")

    def summary(self) -> dict[str, Any]:
        """What goes into the manifest: the verdict and per-file, per-level counts."""
        return {"ok": self.ok, "verdict": self.verdict, "against": self.against,
                "files": [{**f.to_json(), "per_level": {str(k): v for k, v in f.per_level.items()}}
                          for f in self.files]}

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "files": [f.to_json() for f in self.files]}


def _digest(gray: np.ndarray, dtype: str) -> str:
    import hashlib

    a = np.ascontiguousarray(gray.astype(np.dtype(dtype).newbyteorder("<")))
    return hashlib.sha256(a.reshape(-1).view(np.uint8).data).hexdigest()


def _structure(path: Path, fmt: str, rep: FileReport):
    """The file as gdstk reads it, with the structure rules (units, one top cell, cells and
    references, depth) checked into ``rep.problems``; ``None`` where it cannot be used."""
    from labflow.io.gds import read_vector

    try:
        vf = read_vector(path, fmt)
    except InputError as e:
        rep.problems.append(str(e).split(": ", 1)[-1])
        return None
    if fmt == "gds" and not (np.isclose(vf.unit_m, 1e-6) and np.isclose(vf.precision_m, 1e-9)):
        rep.problems.append(f"units are {vf.unit_m:g} m user / {vf.precision_m:g} m database; the manifest "
                            f"says 1 µm / 1 nm")
    if fmt == "oasis" and not np.isclose(vf.precision_m, 1e-9):
        rep.problems.append(f"database unit is {vf.precision_m:g} m, not 1 nm")
    if len(vf.top_cells) != 1:
        rep.problems.append(f"has {len(vf.top_cells)} top cells; a writer needs exactly one")
        return None
    if vf.cells + vf.references > MAX_CELLS_AND_REFS:
        rep.problems.append(f"{vf.cells} cells and {vf.references} references exceed the DWL 66 limit "
                            f"of {MAX_CELLS_AND_REFS}")
    if vf.undefined:
        rep.problems.append(f"references undefined cell {vf.undefined[0]!r}")
    if vf.depth - 1 > MAX_REF_DEPTH:
        rep.problems.append(f"reference depth exceeds {MAX_REF_DEPTH}")
    return vf


def _chunk_polygons(chunk, table: dict[tuple[int, int], int], rep: FileReport) -> Polygons | None:
    """One chunk of polygons in integer nm with their gray levels, and the per-polygon DWL rules."""
    raw, sizes, layer, datatype = chunk
    pts = np.rint(raw).astype(np.int64)
    if np.abs(raw - pts).max() > 1e-3:
        i = int(np.argmax(np.abs(raw - pts).max(1)))
        rep.problems.append(f"vertex ({raw[i, 0]:g}, {raw[i, 1]:g}) nm is not on the 1 nm grid")
        return None
    keys = sorted(table)
    lut = np.array([a * 65536 + b for a, b in keys], np.int64)
    key = layer * 65536 + datatype
    pos = np.clip(np.searchsorted(lut, key), 0, max(len(keys) - 1, 0))
    known = (lut[pos] == key) if len(keys) else np.zeros(key.size, bool)
    if not known.all():
        i = int(np.argmax(~known))
        rep.problems.append(f"polygon on layer {layer[i]}/{datatype[i]}, which the manifest's level table "
                            f"does not list")
        return None
    grays = np.array([table[k] for k in keys], np.int64)
    polys = Polygons(pts, np.r_[0, np.cumsum(sizes)].astype(np.int64), grays[pos])
    if sizes.max() > MAX_VERTICES:
        rep.problems.append(f"a polygon has {int(sizes.max())} vertices, over the GDSII limit of "
                            f"{MAX_VERTICES}")
    if np.abs(pts).max() > MAX_EXTENT_M * 1e9:
        rep.problems.append("coordinates beyond ±2000 mm of the origin")
    k = doubled_vertices(polys)
    if k >= 0:
        rep.problems.append(f"a polygon of gray {polys.level[k]} has two equal consecutive vertices")
    k = crossing_edges(polys)
    if k >= 0:
        rep.problems.append(f"a polygon of gray {polys.level[k]} crosses itself or has no area")
    return polys


def _check_vector(path: Path, fmt: str, manifest: dict, grid: Grid, rep: FileReport) -> np.ndarray | None:
    """Rasterise a GDS/OASIS file reference by reference into one count and one gray image.

    Memory: the two images plus one reference's polygons (for GDS; OASIS is read whole).
    """
    table = {(r["layer"], r["datatype"]): r["gray"] for r in manifest["level_table"] if "layer" in r}
    h, w = grid.shape
    count = np.zeros((h, w), np.int16)
    gray = np.zeros((h, w), np.int32)
    py, px = grid.pitch
    lo, hi = np.full(2, np.iinfo(np.int64).max), np.full(2, np.iinfo(np.int64).min)
    per_level = np.zeros((max(grays for grays in table.values()) + 1 if table else 1, 2), np.int64)
    known = len(rep.problems)
    vf = _structure(path, fmt, rep)
    if vf is None or len(rep.problems) > known:
        return None
    for chunk in vf.chunks():
        polys = _chunk_polygons(chunk, table, rep)
        if polys is None or len(rep.problems) > known:
            return None
        nv = polys.n_vertices
        n_lv = len(per_level)
        per_level[:, 0] += np.bincount(polys.level, minlength=n_lv)
        per_level[:, 1] += np.bincount(polys.level, nv, minlength=n_lv).astype(np.int64)
        a, b = polys.points.min(0), polys.points.max(0)
        lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        window = (int(h - -(-b[1] // py)), int(h - a[1] // py), int(a[0] // px), int(-(-b[0] // px)))
        window = (max(window[0], 0), min(window[1], h), max(window[2], 0), min(window[3], w))
        try:
            raster = rasterise(polys, grid, path.name, window=window)
        except InputError as e:
            rep.problems.append(str(e).split(": ", 1)[-1])
            return None
        r0, r1, c0, c1 = window
        count[r0:r1, c0:c1] += raster.count.astype(np.int16)
        gray[r0:r1, c0:c1] += raster.gray.astype(np.int32)
    used = np.flatnonzero(per_level[:, 0])
    rep.per_level = {int(g): [int(per_level[g, 0]), int(per_level[g, 1])] for g in used}
    rep.polygons, rep.vertices = int(per_level[:, 0].sum()), int(per_level[:, 1].sum())
    want = manifest.get("bbox_m")
    if want is not None and rep.polygons:
        wnm = np.rint(np.array(want) * 1e9).astype(np.int64)
        if not (np.array_equal(lo, wnm[0]) and np.array_equal(hi, wnm[1])):
            rep.problems.append(f"bounding box ({lo[0]}, {lo[1]})..({hi[0]}, {hi[1]}) nm differs from the "
                                f"manifest's ({wnm[0][0]}, {wnm[0][1]})..({wnm[1][0]}, {wnm[1][1]}) nm")
    over = count > 1
    if over.any():
        r, c = np.argwhere(over)[0]
        rep.problems.append(f"{int(over.sum())} pixel(s) covered by more than one polygon, first at "
                            f"(row {r}, col {c}): overlapping or nested polygons")
        return None
    if manifest.get("written_levels") == "all" and (count == 0).any():
        r, c = np.argwhere(count == 0)[0]
        rep.problems.append(f"pixel (row {r}, col {c}) is covered by no polygon")
        return None
    return gray


def _read_bitmap(path: Path, fmt: str, rep: FileReport) -> np.ndarray | None:
    want = np.uint8 if fmt == "bmp" else np.uint16
    image: np.ndarray | None
    try:
        if fmt == "tiff":
            import tifffile

            image = tifffile.imread(path)
        else:
            import cv2

            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except Exception as e:  # noqa: BLE001  (readers raise many kinds for damaged files)
        rep.problems.append(f"cannot be read as {fmt.upper()}: {e}")
        return None
    if image is None:
        rep.problems.append(f"cannot be read as {fmt.upper()}")
        return None
    if fmt == "bmp":
        from labflow.io.bitmap import bmp_palette_is_identity

        if not bmp_palette_is_identity(path):
            rep.problems.append("BMP palette is not the identity gray ramp (index i -> gray i)")
    if image.ndim != 2 or image.dtype != want:
        rep.problems.append(f"holds {image.dtype} of shape {image.shape}; expected single-channel "
                            f"{np.dtype(want).name}")
        return None
    return image


def _first_difference(image: np.ndarray, ref: LayoutSource) -> tuple[int, int, int, int] | None:
    for (ri, ci), block in ref.tiles((1024, max(ref.shape[1], 1))):
        diff = image[ri, ci] != block
        if diff.any():
            r, c = np.argwhere(diff)[0]
            return ri.start + int(r), ci.start + int(c), int(image[ri, ci][r, c]), int(block[r, c])
    return None


def _load_manifest(folder: Path) -> dict[str, Any]:
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{folder} has no readable {MANIFEST} ({e}); is it a handoff package?") from e
    need = ("layout", "pitch_m", "size_px", "levels", "files", "level_table")
    missing = [k for k in need if k not in manifest]
    if missing or manifest.get("format") != "labflow-handoff":
        raise InputError(f"{folder / MANIFEST} is not a labflow handoff manifest (missing "
                         f"{', '.join(missing) or 'format'})")
    size, pitch, lay = manifest["size_px"], manifest["pitch_m"], manifest["layout"]
    ok = (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v >= 1 for v in size)
          and isinstance(pitch, list) and len(pitch) == 2
          and isinstance(lay, dict) and isinstance(lay.get("dtype"), str)
          and isinstance(lay.get("sha256"), str)
          and isinstance(manifest["files"], list) and isinstance(manifest["level_table"], list))
    if not ok or size[0] * size[1] > MAX_PIXELS:
        raise InputError(f"{folder / MANIFEST} has malformed or implausible size_px {size!r}, pitch_m "
                         f"{pitch!r} or layout, files or level table entries; the package is damaged")
    check_pitch(pitch, f"{folder / MANIFEST} pitch_m", "the package is damaged")
    try:
        np.dtype(lay["dtype"])
        for row in manifest["level_table"]:
            int(row["gray"]), int(row.get("layer", 0)), int(row.get("datatype", 0))
    except (TypeError, ValueError, KeyError) as e:
        raise InputError(f"{folder / MANIFEST}: malformed layout dtype or level table ({e})") from e
    return manifest


def verify_package(folder: Path | str, reference: LayoutSource | None = None) -> PackageReport:
    """Check every file of the package at ``folder`` (a folder or a ``.zip``) against the layout.

    Parameters
    ----------
    reference
        The layout itself (e.g. from the store); without it the files are compared with the
        manifest's content hash, and a mismatch is located against a file that does match it.

    Raises
    ------
    InputError
        When ``folder`` is not a package at all (no readable manifest).
    """
    folder = Path(folder)
    if folder.is_file() and zipfile.is_zipfile(folder):
        with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(folder) as z:
            for info in z.infolist():
                if "/" in info.filename or "\\" in info.filename or info.filename.startswith("."):
                    raise InputError(f"{folder}: zip entry {info.filename!r} is not a plain file name")
                z.extract(info, tmp)
            report = verify_package(Path(tmp), reference)
        report.folder = str(folder)
        return report
    if not folder.is_dir():
        raise InputError(f"{folder} is not a package folder or zip")
    manifest = _load_manifest(folder)
    h, w = (int(v) for v in manifest["size_px"])
    lay = manifest["layout"]
    report = PackageReport(str(folder), layout=str(lay.get("ref") or lay.get("id")),
                           against="layout record" if reference is not None else "manifest hash")
    if reference is not None and (tuple(reference.shape) != (h, w) or reference.sha256 != lay.get("sha256")):
        report.problems.append(f"the manifest describes a {h} x {w} layout with hash "
                               f"{str(lay.get('sha256'))[:12]}, not the given {reference.shape[0]} x "
                               f"{reference.shape[1]} layout {reference.sha256[:12]}")
        return report
    grid = None
    images: dict[str, np.ndarray] = {}
    for entry in manifest["files"]:
        name, fmt = str(entry.get("path", "")), str(entry.get("format", ""))
        rep = FileReport(name, fmt)
        report.files.append(rep)
        path = folder / name
        if not name or Path(name).name != name or name.startswith("."):
            rep.problems.append("the manifest names it with a path; package files are plain names")
            continue
        if not path.is_file():
            rep.problems.append("is missing from the package")
            continue
        if path.stat().st_size != entry.get("bytes") or sha256_file(path) != entry.get("sha256"):
            rep.problems.append("size or sha256 differs from the manifest: the file changed after export")
        if fmt in ("gds", "oasis"):
            grid = grid or Grid.from_layout((h, w), tuple(manifest["pitch_m"]))
            image = _check_vector(path, fmt, manifest, grid, rep)
        elif fmt in ("tiff", "png", "bmp"):
            image = _read_bitmap(path, fmt, rep)
        else:
            rep.problems.append(f"unknown format {fmt!r}")
            continue
        if image is None:
            continue
        if image.shape != (h, w):
            rep.problems.append(f"is {image.shape[0]} x {image.shape[1]} px; the layout is {h} x {w}")
            continue
        rep.identical = _digest(image, lay["dtype"]) == lay.get("sha256")
        images[name] = image
    good = next((images[f.path] for f in report.files if f.identical), None)
    for rep in report.files:
        if rep.path not in images or rep.identical and reference is None:
            continue
        first = (_first_difference(images[rep.path], reference) if reference is not None else
                 None if good is None else _first_difference(images[rep.path], _array_source(good)))
        if first is None and reference is not None:
            continue  # identical to the record itself
        if first is None:
            rep.problems.append("rasterises to content that differs from the manifest's layout hash")
        else:
            r, c, got, want = first
            rep.problems.insert(0, f"first mismatching pixel (row {r}, col {c}): gray {got} in the file, "
                                f"{want} in the layout (level {want})")
        rep.identical = False
    return report


def _array_source(gray: np.ndarray) -> LayoutSource:
    def tiles(t):
        for i in range(0, gray.shape[0], t[0]):
            yield (slice(i, i + t[0]), slice(0, gray.shape[1])), gray[i:i + t[0]]

    return LayoutSource(gray.shape, (1.0, 1.0), 0, str(gray.dtype), "", tiles)
