"""A handoff package's ``manifest.json``: its file names, the layout it describes, and its reading.

The names both the writer (:mod:`labflow.handoff.package`) and the reader
(:mod:`labflow.handoff.verify`) use live here, below both: ``MANIFEST``, ``PREVIEW``, the
:class:`LayoutSource` a package is exported from and checked against, :func:`sha256_file`,
:func:`manifest_sha256` and the preview's sampling (:func:`preview_of`).

The manifest is read as hostile input: every field typed and bounded, or refused.

Only the fields labflow writes are accepted, each of the type and range it writes; the free ones
(``created``, ``lineage``, ``timing_s``, ``verification``, extra level-table columns) are only
typed. What the values must equal (the layout record, or the package's own pixels) is checked by
:mod:`labflow.handoff.verify`.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args

import numpy as np

from labflow.choices import ExportFormat, Polarity
from labflow.errors import InputError
from labflow.handoff.grid import DBU_M, USER_UNIT_M
from labflow.validate import check_pitch

MANIFEST = "manifest.json"
PREVIEW = "preview.png"
PREVIEW_PX = 1024  # the preview's longest side, pixels at most
MAX_MANIFEST_BYTES = 32 << 20
MAX_LEVELS = 65536
MAX_LAYER = 32767
HEX64 = re.compile(r"^[0-9a-f]{64}$")
DTYPES = ("uint8", "uint16", "uint32", "uint64", "int8", "int16", "int32", "int64")
DTYPE_CODE = re.compile(r"^[<>=|]?[ui][1248]$")  # numpy's codes, as the store records them ("<u2")
ORIENTATION = ("bitmap pixel (0, 0) is the layout's top-left; in GDS/OASIS the layout's lower-left corner is "
               "at origin_m, so image row r spans y = (H-1-r)..(H-r) pitch")
WRITTEN_LEVELS = ("all", "gray 0 (unexposed) is not written in GDS/OASIS")
FILE_FORMATS = (*get_args(ExportFormat), "preview")
KEYS = {"format", "format_version", "created", "layout", "lineage", "pitch_m", "size_px", "origin_m",
        "bbox_m", "polarity", "levels", "writer", "orientation", "written_levels", "level_table", "files",
        "zip", "gds", "timing_s", "verification"}
REQUIRED = KEYS - {"gds", "timing_s", "verification"}


Tiles = Callable[[tuple[int, int]], Iterator[tuple[tuple[slice, slice], np.ndarray]]]


@dataclass(frozen=True)
class LayoutSource:
    """A layout to export, read through ``tiles`` (e.g. ``lambda t: record.tiles("gray", t)``).

    Attributes
    ----------
    shape : tuple of int
        (rows, columns); row 0 is the top edge as the writer sees it.
    pitch_m : tuple of float
        (dy, dx), metres.
    levels : int
        Gray levels ``L`` (values 0..L-1).
    dtype : str
        The stored dtype (the content hash is over these bytes).
    sha256 : str
        Digest of the gray array's bytes (C order, little-endian), as the store records it.
    info : dict
        Manifest fields from the record: ``id``, ``ref``, ``lineage``, ``polarity``, ``writer``.
    region : callable, optional
        ``region((rows, cols))``: one block read alone (only the chunks it overlaps), where the
        source can; ``None``: a block is found by reading the tiles in order.
    """

    shape: tuple[int, int]
    pitch_m: tuple[float, float]
    levels: int
    dtype: str
    sha256: str
    tiles: Tiles
    info: dict[str, Any] = field(default_factory=dict)
    region: Callable[[tuple[slice, slice]], Any] | None = None


def sha256_file(path: Path) -> str:
    """sha256 (hex) of a file, read in 4 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


def manifest_sha256(package: Path) -> str:
    """sha256 (hex) of the bytes of a package's ``manifest.json``, as a ``handoff`` record states it.

    Parameters
    ----------
    package : Path
        The package folder.
    """
    return sha256_file(package / MANIFEST)


def preview_of(gray: np.ndarray, levels: int) -> np.ndarray:
    """The 8-bit preview of a gray image: every ``step``-th pixel (at most 1024 a side), scaled to 0..255."""
    step = max(1, math.ceil(max(gray.shape) / PREVIEW_PX))
    return preview_bytes(np.asarray(gray[::step, ::step], np.int64), levels)


def preview_bytes(sample: np.ndarray, levels: int) -> np.ndarray:
    """Gray levels 0..levels-1 scaled to the preview's 8 bits, 0..255."""
    return np.rint(sample * (255 / max(levels - 1, 1))).astype(np.uint8)


class Bad(Exception):
    """One malformed field, worded for the refusal."""


def _int(v: Any, lo: int, hi: int, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise Bad(f"{what} {v!r} must be an integer in {lo}..{hi}")
    return v


def _num(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise Bad(f"{what} {v!r} must be a finite number")
    return float(v)


def _str(v: Any, what: str, none: bool = False) -> str | None:
    if v is None and none:
        return None
    if not isinstance(v, str):
        raise Bad(f"{what} {v!r} must be a string")
    return v


def _pair(v: Any, what: str) -> list:
    if not isinstance(v, list) or len(v) != 2:
        raise Bad(f"{what} {v!r} must be a list of two values")
    return v


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise Bad(f"key {next(k for k in keys if keys.count(k) > 1)!r} appears twice in one object")
    return dict(pairs)


def _layout(v: Any) -> None:
    if not isinstance(v, dict) or set(v) != {"id", "ref", "dtype", "sha256"}:
        raise Bad(f"layout must hold exactly id, ref, dtype and sha256, not {v!r:.80}")
    if v["id"] is not None and not (isinstance(v["id"], str) and HEX64.match(v["id"])):
        raise Bad(f"layout id {v['id']!r:.80} is not a record id (64 hex digits)")
    _str(v["ref"], "layout ref", none=True)
    if not isinstance(v["dtype"], str) or not (v["dtype"] in DTYPES or DTYPE_CODE.match(v["dtype"])):
        raise Bad(f"layout dtype {v['dtype']!r:.40} is not an integer dtype ({', '.join(DTYPES)})")
    if not (isinstance(v["sha256"], str) and HEX64.match(v["sha256"])):
        raise Bad(f"layout sha256 {v['sha256']!r:.80} is not 64 hex digits")


def _level_table(rows: Any, levels: int) -> None:
    if not isinstance(rows, list) or not rows:
        raise Bad("level_table must be a non-empty list")
    last, pairs = -1, set()
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or "gray" not in row or "pixels" not in row:
            raise Bad(f"level_table row {i} must be an object with gray and pixels")
        g = _int(row["gray"], 0, levels - 1, f"level_table row {i} gray")
        if g <= last:
            raise Bad(f"level_table grays must increase (row {i} has gray {g} after {last})")
        last = g
        _int(row["pixels"], 1, 1 << 62, f"level_table row {i} pixels")
        if ("layer" in row) != ("datatype" in row):
            raise Bad(f"level_table row {i} has a layer without a datatype or the reverse")
        if "layer" in row:
            pair = (_int(row["layer"], 0, MAX_LAYER, f"level_table row {i} layer"),
                    _int(row["datatype"], 0, MAX_LAYER, f"level_table row {i} datatype"))
            if pair in pairs:
                raise Bad(f"level_table row {i}: layer {pair[0]}/{pair[1]} is given to two grays")
            pairs.add(pair)
            if "polygons" in row:
                _int(row["polygons"], 0, 1 << 62, f"level_table row {i} polygons")
        for k, v in row.items():
            if k not in ("gray", "pixels", "layer", "datatype", "polygons") and v is not None:
                _num(v, f"level_table row {i} {k}")


def _files(entries: Any) -> None:
    if not isinstance(entries, list):
        raise Bad("files must be a list")
    paths: set[str] = set()
    formats: set[str] = set()
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or set(e) != {"path", "format", "bytes", "sha256"}:
            raise Bad(f"files entry {i} must hold exactly path, format, bytes and sha256, not {e!r:.80}")
        path = _str(e["path"], f"files entry {i} path") or ""
        if (not path or path != path.strip() or "/" in path or "\\" in path or path.startswith(".")
                or "\0" in path or path == "manifest.json" or len(path) > 255):
            raise Bad(f"files entry {i} path {path!r:.80} is not a plain file name of the package")
        if path in paths:
            raise Bad(f"files lists {path!r} twice")
        paths.add(path)
        if e["format"] not in FILE_FORMATS:
            raise Bad(f"files entry {i} format {e['format']!r:.40} is not one of {', '.join(FILE_FORMATS)}")
        if e["format"] in formats:
            raise Bad(f"files lists format {e['format']} twice")
        formats.add(e["format"])
        _int(e["bytes"], 0, 1 << 50, f"files entry {i} bytes")
        if not (isinstance(e["sha256"], str) and HEX64.match(e["sha256"])):
            raise Bad(f"files entry {i} sha256 is not 64 hex digits")
    if not formats - {"preview"}:
        raise Bad("files lists no layout file")
    if "preview" not in formats:
        raise Bad("files does not list the preview (preview.png)")
    if next(e["path"] for e in entries if e["format"] == "preview") != "preview.png":
        raise Bad("the preview must be preview.png")


def _gds(v: Any) -> None:
    keys = {"dbu_m", "user_unit_m", "layer_map", "top_cell", "tile_px", "cells", "references"}
    if not isinstance(v, dict) or set(v) != keys:
        raise Bad(f"gds must hold dbu_m, user_unit_m, layer_map, top_cell, tile_px, cells and references, "
                  f"not {v!r:.80}")
    if v["dbu_m"] != DBU_M or v["user_unit_m"] != USER_UNIT_M:
        raise Bad(f"gds units {v['dbu_m']!r:.20} / {v['user_unit_m']!r:.20} m are not the 1 nm / 1 µm "
                  f"labflow writes")
    _str(v["layer_map"], "gds layer_map")
    _str(v["top_cell"], "gds top_cell")
    if v["tile_px"] is not None:
        for t in _pair(v["tile_px"], "gds tile_px"):
            _int(t, 1, 1 << 40, "gds tile_px")
    _int(v["cells"], 1, 8192, "gds cells")
    _int(v["references"], 0, 8192, "gds references")


def _check(m: Any) -> None:
    if not isinstance(m, dict) or m.get("format") != "labflow-handoff":
        raise Bad("it is not a labflow handoff manifest (format is not labflow-handoff)")
    version = m.get("format_version")
    if version == 1:
        raise Bad("it was written by an earlier labflow (format_version 1: its preview is not a listed file "
                  "and its zip is not named); export the layout again")
    if version != 2 or isinstance(version, bool):
        raise Bad(f"format_version {version!r:.20} is not the 2 this labflow reads")
    unknown = sorted(set(m) - KEYS)
    missing = sorted(REQUIRED - set(m))
    if unknown or missing:
        raise Bad(f"key {(unknown or missing)[0]!r} is {'not one labflow writes' if unknown else 'missing'}")
    _str(m["created"], "created")
    _layout(m["layout"])
    if not isinstance(m["lineage"], dict):
        raise Bad("lineage must be an object")
    size = [_int(v, 1, 1 << 31, "size_px") for v in _pair(m["size_px"], "size_px")]
    try:
        check_pitch(_pair(m["pitch_m"], "pitch_m"), "pitch_m")
    except InputError as e:
        raise Bad(str(e)) from None
    if [_num(v, "origin_m") for v in _pair(m["origin_m"], "origin_m")] != [0.0, 0.0]:
        raise Bad(f"origin_m {m['origin_m']!r} is not the [0, 0] labflow writes")
    if m["bbox_m"] is not None:
        for corner in _pair(m["bbox_m"], "bbox_m"):
            for v in _pair(corner, "bbox_m corner"):
                _num(v, "bbox_m")
    if m["polarity"] is not None and m["polarity"] not in get_args(Polarity):
        raise Bad(f"polarity {m['polarity']!r:.40} is not one of {', '.join(get_args(Polarity))}")
    levels = _int(m["levels"], 1, MAX_LEVELS, "levels")
    if np.iinfo(np.dtype(m["layout"]["dtype"])).max < levels - 1:
        raise Bad(f"layout dtype {m['layout']['dtype']} cannot hold {levels} levels")
    _str(m["writer"], "writer", none=True)
    if m["orientation"] != ORIENTATION:
        raise Bad("orientation is not the text labflow writes")
    if m["written_levels"] not in WRITTEN_LEVELS:
        raise Bad(f"written_levels {m['written_levels']!r:.60} is not one labflow writes")
    _level_table(m["level_table"], levels)
    _files(m["files"])
    if m["zip"] is not None:
        z = _str(m["zip"], "zip") or ""
        if "/" in z or "\\" in z or not z.endswith(".zip") or z.startswith("."):
            raise Bad(f"zip {z!r:.80} is not a plain .zip file name")
    vector = {e["format"] for e in m["files"]} & {"gds", "oasis"}
    if vector and "gds" not in m:
        raise Bad("the package has GDS/OASIS files but no gds section")
    if "gds" in m:
        _gds(m["gds"])
    for k in ("timing_s", "verification"):
        if k in m and not isinstance(m[k], dict):
            raise Bad(f"{k} must be an object")
    if size[0] * size[1] > 1 << 36:
        raise Bad(f"implausible size_px {size} (over 2^36 pixels)")


def max_file_bytes(manifest: dict[str, Any]) -> int:
    """The most bytes one file of a package of this layout size may hold (a GDS rectangle per pixel)."""
    h, w = manifest["size_px"]
    return 128 * h * w + (1 << 20)


def _constant(name: str) -> float:
    raise Bad(f"{name} is not a number JSON allows; every number must be finite")


def parse_manifest(raw: bytes, where: str) -> dict[str, Any]:
    """The manifest in ``raw`` (the bytes of ``manifest.json``), every field checked.

    Raises
    ------
    InputError
        One line naming ``where`` and the first malformed field.
    """
    if len(raw) > MAX_MANIFEST_BYTES:
        raise InputError(f"{where} is {len(raw)} bytes, over the {MAX_MANIFEST_BYTES >> 20} MiB a manifest "
                         f"may hold; the package is damaged")
    try:
        m = json.loads(raw.decode("utf-8"), object_pairs_hook=_no_duplicate_keys,
                       parse_constant=_constant)
        _check(m)
    except (ValueError, RecursionError) as e:
        detail = "nested too deeply" if isinstance(e, RecursionError) else " ".join(str(e).split())[:120]
        raise InputError(f"{where} is not valid JSON ({detail}); the package is damaged") from None
    except Bad as e:
        raise InputError(f"{where}: {e}; the package is damaged or was not written by labflow") from None
    return m
