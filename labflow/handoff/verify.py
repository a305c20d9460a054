"""Read a handoff package back as an adversary would and prove it writes the layout: pixels, values, rules.

What is checked, and against what:

- ``manifest.json``: every field typed and bounded (:mod:`labflow.handoff.manifest`); with the
  layout record (from the store, or the layout being exported), every value the writer uses
  (layout id, ref, dtype and sha256, ``size_px``, ``pitch_m``, ``levels``, ``polarity``, ``writer``,
  lineage) must equal the record's; without one only the manifest's own layout sha256 can be
  checked, and the verdict says so and what stayed unchecked. Where the store holds handoff
  records of the layout, the manifest's sha256 must be one of theirs (the manifest labflow wrote).
- The files: every file of the folder (or member of the zip, :mod:`labflow.handoff.package_zip`)
  listed in the manifest, every listed file present, exactly once, with its size and sha256. With
  more than one job a layout file's sha256 is taken by another thread while its pixels are read;
  where it then differs, the file is checked again as a changed file, so the verdict is the same.
- The pixels: each layout file re-read by a reader other than the one that wrote it (a GDS of
  rectangles, and every OASIS, in bulk with numpy and band by band, :mod:`labflow.handoff.band_check`
  over :mod:`labflow.io.gds_bulk` and :mod:`labflow.io.oasis_bulk`; any other GDS by gdstk in a
  child process, :mod:`labflow.handoff.vector_check`; tifffile for
  TIFF, OpenCV for PNG and BMP, :mod:`labflow.handoff.bitmap_check`), rasterised back onto the
  pitch grid and compared with the layout record pixel for pixel where there is one, and always
  with the layout's content hash. The level table (grays and pixel counts), ``bbox_m`` and the preview
  (its every pixel) must follow from those pixels.
- The vector files must also keep the Heidelberg DWL 66 conversion rules: no doubled consecutive
  vertices, no self-crossing, no polygon over or inside another on any layer (every pixel covered at
  most once), at most 8,192 cell definitions and references, reference depth at most 16,
  coordinates within ±2000 mm, at most 8,190 vertices; the manifest's ``gds`` counts must match.
- The folder and its zip must hold the same manifest (:mod:`labflow.handoff.swap`), and no export
  may be half-way through replacing them.

Memory: a GDS of rectangles or an OASIS takes one band of rows (:mod:`labflow.handoff.band_check`); the vector
child holds a count (int16) and a gray (int32) image of the layout; this process holds one uint16
image per bitmap or child-read file; a manifest whose size would need more than the machine's
available memory is refused before anything is read.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import zipfile
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import InputError
from labflow.handoff.band_check import BAND_PIXELS, Bands, Summary, bulk_vector, vector_bands
from labflow.handoff.bitmap_check import read_bitmap
from labflow.handoff.manifest import (
    MANIFEST,
    MAX_MANIFEST_BYTES,
    PREVIEW,
    LayoutSource,
    max_file_bytes,
    parse_manifest,
    preview_bytes,
    sha256_file,
)
from labflow.handoff.ordered import default_jobs
from labflow.handoff.swap import pending, zip_manifest_bytes

CHECKER = [sys.executable, "-m", "labflow.handoff.vector_check"]
BYTES_PER_PIXEL = 16  # the child's count and gray images, its saved copy, this process's image and masks
BAND_BYTES_PER_PIXEL = 48  # a GDS of rectangles read by band: difference grids, sums and the band's masks


@dataclass(frozen=True)
class Against:
    """What a package is checked against, as found from its manifest (e.g. in a store).

    Attributes
    ----------
    reference : LayoutSource or None
        The layout record.
    where : str
        Where it came from, for the verdict (``"store /lab/labstore"``); empty for the layout being exported.
    handoffs : dict
        Handoff record ref -> the ``manifest_sha256`` it keeps, for the manifest's layout.
    refusal : str or None
        Why the package cannot be of this store's layout (its ref names another record).
    note : str
        Why there is no layout record (``"layout id 1a2b… is not in store …"``).
    """

    reference: LayoutSource | None = None
    where: str = ""
    handoffs: dict[str, str] = field(default_factory=dict)
    refusal: str | None = None
    note: str = ""


Lookup = Callable[[dict[str, Any]], Against]
Progress = Callable[[str, float], None]
"""``progress(message, fraction done)``: how a verification tells how far it has come."""


def _silent(message: str, fraction: float) -> None:
    """The default :data:`Progress`: tell no one."""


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
    checked: str = ""
    handoff: str = ""

    @property
    def ok(self) -> bool:
        return (not self.problems and bool(self.files)
                and all(not f.problems and f.identical for f in self.files))

    def __bool__(self) -> bool:
        return self.ok

    @property
    def verdict(self) -> str:
        """One line: the first problem, or what was proved against what."""
        for p in self.problems:
            return f"{self.folder}: {p}"
        for f in self.files:
            if f.problems:
                return f"{self.folder}: {f.path}: {f.problems[0]}"
        if not self.files:
            return f"{self.folder}: no layout file was checked"
        for f in self.files:
            if not f.identical:
                return f"{self.folder}: {f.path}: was not proved identical to the layout"
        vec = [f for f in self.files if f.polygons is not None]
        rules = (f"; {max(f.polygons or 0 for f in vec)} polygons, no overlaps, DWL 66 rules hold"
                 if vec else "")
        formats = ", ".join(f.format for f in self.files)
        return (f"{self.folder}: OK, {len(self.files)} file(s) ({formats}) and the preview pixel-identical "
                f"to {self.layout} (checked against the {self.against}); "
                f"{self.checked}{self.handoff}{rules}")

    def summary(self) -> dict[str, Any]:
        """What goes into the manifest: the verdict and per-file, per-level counts."""
        return {"ok": self.ok, "verdict": self.verdict, "against": self.against,
                "files": [{**f.to_json(), "per_level": {str(k): v for k, v in f.per_level.items()}}
                          for f in self.files]}

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "verdict": self.verdict, "against": self.against,
                "files": [f.to_json() for f in self.files]}


def _available_bytes() -> int:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")


def _table(manifest: dict[str, Any]) -> list[list[int]]:
    return [[r["layer"], r["datatype"], r["gray"]] for r in manifest["level_table"] if "layer" in r]


def _take_reply(reply: dict[str, Any], fmt: str, manifest: dict[str, Any], rep: FileReport) -> None:
    """A vector reader's reply into ``rep``: its problems, counts, and the manifest's ``gds`` counts."""
    rep.problems += [str(p) for p in reply.get("problems", [])]
    rep.per_level = {int(k): v for k, v in reply.get("per_level", {}).items()}
    rep.polygons, rep.vertices = reply.get("polygons"), reply.get("vertices")
    gds = manifest.get("gds", {})
    for key in ("top_cell", "cells", "references"):
        if not rep.problems and fmt == "gds" and reply.get(key) != gds.get(key):
            rep.problems.append(f"has {key.replace('_', ' ')} {reply.get(key)!r}; the manifest says "
                                f"{gds.get(key)!r}")


def _bulk_vector(path: Path, fmt: str, manifest: dict[str, Any], rep: FileReport, summary: Summary,
                 jobs: int = 1, progress: Progress = _silent) -> bool:
    """A GDS or OASIS file of rectangles checked band by band into ``summary``
    (:mod:`labflow.handoff.band_check`, ``jobs`` threads); ``False`` where a GDS needs the general reader
    (an OASIS never does: what its bulk reader does not read is refused). ``progress(f"checking
    {name}", fraction of its rows checked)`` is told after each band but the file's last (whose end
    the next file or the verdict tells)."""
    table = {(int(a), int(b)): int(g) for a, b, g in _table(manifest)}
    reply: dict[str, Any] = {"problems": []}
    h = summary.shape[0]

    def told(rows: int) -> None:
        if rows < h:
            progress(f"checking {path.name}", rows / h)

    if not bulk_vector(path, fmt, manifest, table, summary, reply, jobs, told):
        return False
    _take_reply(reply, fmt, manifest, rep)
    return True


def child_timeout_s(path: Path, manifest: dict[str, Any]) -> float:
    """The vector child's time limit: that of a file of the manifest's polygons as 64-byte GDS elements
    (at most one per pixel), or of the file's own size if larger, so that a compressed OASIS of many
    rectangles gets the time its geometry needs, not the time its few bytes suggest."""
    from labflow.handoff.import_vector import read_timeout_s

    h, w = manifest["size_px"]
    polygons = min(sum(int(r.get("polygons", 0)) for r in manifest["level_table"]), h * w)
    return read_timeout_s(max(path.stat().st_size, 64 * polygons))


def _check_vector(path: Path, fmt: str, manifest: dict[str, Any], rep: FileReport) -> np.ndarray | None:
    """The file checked and rasterised in a child process (:mod:`labflow.handoff.vector_check`)."""
    from labflow.child_process import ask_child

    with tempfile.TemporaryDirectory(prefix="labflow-verify-") as tmp:
        out = Path(tmp) / "gray.npy"
        request = {"path": str(path.resolve()), "format": fmt, "size_px": manifest["size_px"],
                   "pitch_m": manifest["pitch_m"], "table": _table(manifest), "bbox_m": manifest["bbox_m"],
                   "written_levels": manifest["written_levels"], "out": str(out)}
        try:
            reply = ask_child(CHECKER, request, child_timeout_s(path, manifest),
                              f"{fmt.upper()} {path.name}", "gdstk", "the file is damaged")
        except InputError as e:
            rep.problems.append(str(e))
            return None
        _take_reply(reply, fmt, manifest, rep)
        if rep.problems or not reply.get("image"):
            return None
        try:
            image = np.load(out, allow_pickle=False)
        except (OSError, ValueError) as e:
            rep.problems.append(f"its rasterised image could not be read back ({e})")
            return None
    if image.dtype != np.uint16 or image.shape != tuple(manifest["size_px"]):
        rep.problems.append(f"rasterises to {image.dtype} of shape {image.shape}, not the layout's")
        return None
    return image


def _check_fields(manifest: dict[str, Any], ref: LayoutSource) -> str | None:
    """The first manifest value that differs from the layout record's, worded; ``None`` if all match."""
    lay = manifest["layout"]
    want = {"layout id": (lay["id"], ref.info.get("id")), "layout ref": (lay["ref"], ref.info.get("ref")),
            "layout dtype": (lay["dtype"], str(ref.dtype)), "layout sha256": (lay["sha256"], ref.sha256),
            "size_px": (manifest["size_px"], list(ref.shape)),
            "pitch_m": (manifest["pitch_m"], [float(v) for v in ref.pitch_m]),
            "levels": (manifest["levels"], ref.levels),
            "polarity": (manifest["polarity"], ref.info.get("polarity")),
            "writer": (manifest["writer"], ref.info.get("writer"))}
    if "lineage" in ref.info:
        want["lineage"] = (manifest["lineage"], {k: list(v) for k, v in ref.info["lineage"].items()})
    for name, (got, record) in want.items():
        if got != record:
            return f"manifest {name} {str(got)[:60]!r} differs from the layout record's {str(record)[:60]!r}"
    return None


def _check_derived(manifest: dict[str, Any], summary: Summary) -> str | None:
    """The first manifest value that does not follow from the verified pixels, worded."""
    levels = manifest["levels"]
    if summary.max >= levels:
        return f"gray {summary.max} in the files is beyond the manifest's {levels} levels"
    counts = summary.counts[:levels]
    used = np.flatnonzero(counts)
    table = manifest["level_table"]
    got = [(r["gray"], r["pixels"]) for r in table]
    want = [(int(g), int(counts[g])) for g in used]
    if got != want:
        i = next((i for i, (a, b) in enumerate(zip(got, want)) if a != b), min(len(got), len(want)))
        return (f"level_table row {i} says {got[i] if i < len(got) else 'nothing'}, the pixels give "
                f"(gray, pixels) {want[i] if i < len(want) else 'nothing'}")
    vector = any(e["format"] in ("gds", "oasis") for e in manifest["files"])
    for r in table:
        written = r["gray"] != 0 or manifest["written_levels"] == "all"
        if vector and written and "layer" not in r:
            return f"level_table gives gray {r['gray']} no layer, but the vector files write it"
        if (not vector or not written) and "layer" in r:
            return f"level_table gives gray {r['gray']} a layer, but no file writes it as polygons"
    h, w = summary.shape
    dy, dx = manifest["pitch_m"]
    bbox = None
    if summary.rows.any():
        rows, cols = np.flatnonzero(summary.rows), np.flatnonzero(summary.cols)
        bbox = [[cols[0] * dx, (h - rows[-1] - 1) * dy], [(cols[-1] + 1) * dx, (h - rows[0]) * dy]]
    have = manifest["bbox_m"]
    if bbox is not None:
        bbox = [[float(v) for v in corner] for corner in bbox]
    if have != bbox:
        return f"bbox_m {have!r} differs from the pixels' {bbox!r}"
    return None


def _check_preview(folder: Path, entry: dict[str, Any], manifest: dict[str, Any],
                   summary: Summary) -> str | None:
    path = folder / entry["path"]
    want = preview_bytes(summary.preview, manifest["levels"])
    got, problem = read_bitmap(path, "png", want.shape, bits=8)
    if problem:
        return f"{PREVIEW}: {problem}"
    assert got is not None
    if not np.array_equal(got, want):
        r, c = np.argwhere(got != want)[0]
        return f"{PREVIEW}: pixel (row {r}, col {c}) is {got[r, c]}, the layout's preview has {want[r, c]}"
    return None


def _list_folder(folder: Path, manifest: dict[str, Any]) -> str | None:
    """Where the folder's entries are not exactly ``manifest.json`` and the listed files."""
    listed = {e["path"] for e in manifest["files"]}
    for p in sorted(folder.iterdir()):
        if p.name == MANIFEST:
            continue
        if p.name not in listed:
            return f"holds {p.name!r}, which the manifest does not list"
        if p.is_symlink() or not p.is_file():
            return f"{p.name}: is not a plain file (a link or a folder)"
    lost = next((n for n in sorted(listed) if not (folder / n).is_file()), None)
    return None if lost is None else f"{lost}: is missing from the package"


def _pair(path: Path, raw: bytes, manifest: dict[str, Any], is_zip: bool) -> str | None:
    """Where the package's folder and zip (written together) hold different manifests."""
    if is_zip:
        if manifest["zip"] != path.name:
            return None  # renamed or copied on its own: not the pair of a folder beside it
        folder = path.with_suffix("")
        other = folder / MANIFEST
        if not other.is_file() or other.is_symlink() or other.stat().st_size > MAX_MANIFEST_BYTES:
            return None
        theirs: bytes | None = other.read_bytes()
        name = f"{folder.name}/"
    else:
        if manifest["zip"] != path.name + ".zip" or not (path.parent / manifest["zip"]).exists():
            return None  # renamed or copied on its own: not the pair of a zip beside it
        theirs = zip_manifest_bytes(path.parent / manifest["zip"])
        name = manifest["zip"]
    if theirs != raw:
        return (f"its manifest differs from that of {name} beside it, written with it: one of them is from "
                f"another export or was changed; export again with --force")
    return None


def verify_package(folder: Path | str, reference: LayoutSource | None = None,
                   lookup: Lookup | None = None, jobs: int = 0,
                   progress: Progress = _silent) -> PackageReport:
    """Check every file of the package at ``folder`` (a folder or a ``.zip``) against the layout.

    Parameters
    ----------
    reference
        The layout itself (e.g. the one being exported).
    lookup
        Called with the checked manifest; says what to check against (e.g. the store's layout
        record and handoff records, :func:`labflow.recipes.handoff_export.verify_against_store`).
        Without ``reference`` or ``lookup`` the files are compared with the manifest's content hash.
    jobs
        Threads reading a GDS of rectangles or an OASIS band by band (0: the cores available), at
        most as many as the available memory holds bands for; the verdict is the same for any number.
    progress
        ``progress(message, fraction done)``: told as each band of rows of a GDS or OASIS file read
        by band is checked (``"checking NAME"``, the fraction of the file's rows), but its last.

    Raises
    ------
    InputError
        When ``folder`` is not a package at all (no readable, valid manifest).
    """
    folder = Path(folder)
    busy = pending(folder)
    if busy:
        return PackageReport(str(folder), problems=[busy])
    if folder.is_file() and not folder.is_symlink() and zipfile.is_zipfile(folder):
        from labflow.handoff.package_zip import unpack

        with tempfile.TemporaryDirectory(prefix="labflow-verify-") as tmp:
            raw, manifest, problem = unpack(folder, Path(tmp))
            report = PackageReport(str(folder))
            if problem:
                report.problems.append(problem)
                return report
            report.problems += [p for p in [_pair(folder, raw, manifest, True)] if p]
            _verify_contents(Path(tmp), raw, manifest, reference, lookup, report, jobs, progress)
        return report
    if folder.is_symlink() or not folder.is_dir():
        raise InputError(f"{folder} is not a package folder or zip")
    path = folder / MANIFEST
    try:
        if path.is_symlink() or not path.is_file():
            raise OSError("no such plain file")
        if path.stat().st_size > MAX_MANIFEST_BYTES:
            raise OSError(f"{path.stat().st_size} bytes, over {MAX_MANIFEST_BYTES >> 20} MiB")
        raw = path.read_bytes()
    except OSError as e:
        raise InputError(f"{folder} has no readable {MANIFEST} ({e}); is it a handoff package?") from e
    manifest = parse_manifest(raw, str(path))
    report = PackageReport(str(folder))
    report.problems += [p for p in [_list_folder(folder, manifest), _pair(folder, raw, manifest, False)] if p]
    _verify_contents(folder, raw, manifest, reference, lookup, report, jobs, progress)
    return report


def _verify_contents(folder: Path, raw: bytes, manifest: dict[str, Any], reference: LayoutSource | None,
                     lookup: Lookup | None, report: PackageReport, jobs: int = 0,
                     progress: Progress = _silent) -> None:
    lay = manifest["layout"]
    against = lookup(manifest) if lookup is not None else Against(reference=reference)
    ref = against.reference
    report.layout = str(lay["ref"] or lay["id"] or "the layout")
    if ref is not None:
        where = f" in {against.where}" if against.where else ""
        report.against = f"layout record {ref.info.get('ref') or ref.info.get('id')}{where}"
        report.checked = "every manifest value the writer uses matches the layout record"
    else:
        report.layout = f"the layout sha256 {lay['sha256'][:12]} in its manifest"
        report.against = "manifest hash only" + (f": {against.note}" if against.note else "")
        report.checked = ("level table and bbox follow from the pixels; pitch_m, polarity and writer are "
                          "unchecked (no layout record)")
    if against.refusal:
        report.problems.append(against.refusal)
    if ref is not None:
        report.problems += [p for p in [_check_fields(manifest, ref)] if p]
    digest = hashlib.sha256(raw).hexdigest()
    if against.handoffs:
        match = next((r for r, d in against.handoffs.items() if d == digest), None)
        if match is None:
            refs = ", ".join(sorted(against.handoffs)[:3])
            report.problems.append(f"{MANIFEST} (sha256 {digest[:12]}) matches none of the "
                                   f"{len(against.handoffs)} handoff record(s) of this layout in "
                                   f"{against.where or 'the store'} ({refs}): it was changed after export "
                                   f"(or its export was cut short before the record was made)")
        else:
            report.handoff = f"; {MANIFEST} is the one handoff record {match} keeps"
    elif against.where:
        report.handoff = f"; {against.where} holds no handoff record of this layout to compare {MANIFEST} to"
    h, w = manifest["size_px"]
    whole = any(e["format"] not in ("gds", "oasis", "preview") for e in manifest["files"])
    need = BYTES_PER_PIXEL * h * w if whole else BAND_BYTES_PER_PIXEL * min(h * w, 4 * BAND_PIXELS)
    free = _available_bytes()
    if need > free:
        report.problems.append(f"verifying a {h} x {w} px layout needs about {need / 2**30:.1f} GiB, more "
                               f"than the {free / 2**30:.1f} GiB of memory available")
    if report.problems:
        return
    band = BAND_BYTES_PER_PIXEL * min(h * w, BAND_PIXELS)  # each further job paints one band more
    jobs = max(1, min(jobs or default_jobs(), 1 + (free - need) // band))
    limit = max_file_bytes(manifest)
    changed = set()
    hashing = ThreadPoolExecutor(max_workers=1) if jobs > 1 else None
    digests: dict[str, Future[str]] = {}  # layout files hashed while their pixels are checked
    bands: dict[str, Callable[[], Bands]] = {}  # how to read each file's pixels again, band by band
    summaries: dict[str, Summary] = {}
    preview = None
    try:
        for entry in manifest["files"]:  # sizes and checksums first: they cost little
            name = entry["path"]
            size = (folder / name).stat().st_size
            if size > limit:
                report.problems.append(f"{name}: holds {size} bytes, more than a {h} x {w} px layout may "
                                       f"need")
                return
            if size == entry["bytes"] and hashing is not None and entry["format"] != "preview":
                digests[name] = hashing.submit(sha256_file, folder / name)
            elif size != entry["bytes"] or sha256_file(folder / name) != entry["sha256"]:
                if entry["format"] == "preview":
                    report.problems.append(f"{name}: size or sha256 differs from the manifest: the file "
                                           f"changed after export")
                    return
                changed.add(name)
        for entry in manifest["files"]:
            name, fmt = entry["path"], entry["format"]
            if fmt == "preview":
                preview = entry
                continue
            path = folder / name
            rep, summary, again = _check_file(path, fmt, manifest, ref, jobs, progress, name in changed)
            if name in digests and digests[name].result() != entry["sha256"]:  # checked again, as changed
                rep, summary, again = _check_file(path, fmt, manifest, ref, jobs, progress, True)
            report.files.append(rep)
            if again is None:
                continue
            bands[name] = again
            rep.identical = summary.digest == lay["sha256"]
            summaries[name] = summary
    finally:
        if hashing is not None:
            hashing.shutdown(wait=True, cancel_futures=True)
    _compare(report, summaries, bands, ref)
    good = next((summaries[f.path] for f in report.files if f.identical and not f.problems), None)
    if good is not None and report.ok:
        derived = _check_derived(manifest, good)
        if derived is None and preview is not None:
            derived = _check_preview(folder, preview, manifest, good)
        if derived:
            report.problems.append(derived)


def _check_file(path: Path, fmt: str, manifest: dict[str, Any], ref: LayoutSource | None, jobs: int,
                progress: Progress, changed: bool) -> tuple[FileReport, Summary, Callable[[], Bands] | None]:
    """One layout file's pixels checked (``changed``: its size or sha256 differs from the manifest's):
    its report, the :class:`Summary` of its pixels and how to read them again band by band, or
    ``None`` where they could not all be read."""
    h, w = manifest["size_px"]
    rep = FileReport(path.name, fmt)
    if changed:
        rep.problems.append("size or sha256 differs from the manifest: the file changed after export")
    summary = Summary((h, w), manifest["levels"], manifest["layout"]["dtype"], ref)
    image = None
    if fmt in ("gds", "oasis") and not rep.problems and _bulk_vector(path, fmt, manifest, rep, summary, jobs,
                                                                     progress):
        if rep.problems or summary.rows_done != h:
            return rep, summary, None
        return rep, summary, _vector_bands(path, fmt, manifest, jobs)
    if fmt in ("gds", "oasis"):
        image = _check_vector(path, fmt, manifest, rep)
    else:
        image, trouble = read_bitmap(path, fmt, (h, w))
        if trouble:
            rep.problems.append(trouble)
    if image is None:
        return rep, summary, None
    summary.add_image(image)
    return rep, summary, _image_bands(image)


def _compare(report: PackageReport, summaries: dict[str, Summary], bands: dict[str, Callable[[], Bands]],
             ref: LayoutSource | None) -> None:
    """Locate the first differing pixel of each file against the record (found as its bands were
    read), or else against a file that matches the manifest's hash (both read again band by band)."""
    good = next((f.path for f in report.files if f.identical and f.path in bands), None)
    for rep in report.files:
        if rep.path not in summaries or rep.identical and ref is None:
            continue
        if ref is not None:
            first = summaries[rep.path].first_difference
        elif good is None:
            first = None
        else:
            s = summaries[rep.path]
            again = Summary(s.shape, s.levels, s.dtype, _band_source(s.shape, bands[good]))
            for row0, band in bands[rep.path]():
                again.add(row0, band)
            first = again.first_difference
        if first is None and ref is not None:
            if not rep.identical:
                rep.problems.append("its pixels match the layout record but not the manifest's layout hash")
            continue  # identical to the record itself
        if first is None:
            rep.problems.append("rasterises to content that differs from the manifest's layout hash")
        else:
            r, c, got, want = first
            rep.problems.insert(0, f"first mismatching pixel (row {r}, col {c}): gray {got} in the file, "
                                f"{want} in the layout (level {want})")
        rep.identical = False


def _band_source(shape: tuple[int, int], bands: Callable[[], Bands]) -> LayoutSource:
    """A layout read from a file's bands (in whatever band height they come)."""
    def tiles(_):
        for row0, band in bands():
            yield (slice(row0, row0 + band.shape[0]), slice(0, shape[1])), band

    return LayoutSource(shape, (1.0, 1.0), 0, "uint16", "", tiles)


def _image_bands(image: np.ndarray) -> Callable[[], Bands]:
    return lambda: ((i, image[i:i + 1024]) for i in range(0, image.shape[0], 1024))


def _vector_bands(path: Path, fmt: str, manifest: dict[str, Any], jobs: int) -> Callable[[], Bands]:
    table = {(int(a), int(b)): int(g) for a, b, g in _table(manifest)}
    return lambda: vector_bands(path, fmt, manifest, table, [], {}, jobs)
