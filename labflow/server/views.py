"""What the record pages show, gathered from the store: metadata with units, lineage, the run, images.

Each function returns plain values for a template; none writes anything.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labflow.records import Handoff, Run
from labflow.server import images
from labflow.store.record import ArrayInfo, Record
from labflow.store.store import Store

THUMB_SIDE = 512
MAX_CHILDREN = 200  # children listed on a record's page; the rest are counted
MIN_SIDE = 256  # images smaller than this are shown enlarged by a whole factor
PROFILE_POINTS = 1000
# units of metadata values, by the suffix of their key (pitch_m, wall_time_s, ...)
_SUFFIX_UNITS = {"m": "m", "s": "s", "rad": "rad", "db": "dB", "bytes": "B", "hz": "Hz", "k": "K",
                 "deg": "°", "w": "W", "j": "J", "m2": "m²", "per_m": "1/m", "px": "px", "nm": "nm",
                 "um": "µm"}


def unit_of(key: str) -> str:
    """The unit a metadata key's suffix names (``"pitch_m"`` → ``"m"``), or ``""``."""
    parts = key.lower().split("_")
    for n in (2, 1):
        if len(parts) > n and "_".join(parts[-n:]) in _SUFFIX_UNITS:
            return _SUFFIX_UNITS["_".join(parts[-n:])]
    return ""


def metadata_rows(metadata: dict[str, Any], prefix: str = "", unit: str = "") -> list[tuple[str, str, str]]:
    """``(key path, value as JSON, unit)`` for every leaf of the metadata, nested keys joined by ``.``."""
    rows: list[tuple[str, str, str]] = []
    for key, value in metadata.items():
        path = f"{prefix}{key}"
        here = unit_of(key) or unit
        if isinstance(value, dict) and value:
            rows += metadata_rows(value, f"{path}.", here)
        else:
            rows.append((path, json.dumps(value), here))
    return rows


def size_text(n: int) -> str:
    """A byte count as ``"12.3 MB"`` (powers of 1000)."""
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000  # type: ignore[assignment]
    raise AssertionError("unreachable")


@dataclass(frozen=True)
class Image:
    """A 2-D view of an array ready to show: PNG data URI, range, scale bar and axis extents."""

    uri: str
    width: int
    height: int
    zoom: int
    low: float
    high: float
    units: str
    step: int
    window: tuple[int, int, int, int]
    plane_note: str
    scale_text: str = ""
    scale_px: int = 0
    extent_text: str = ""


def _as_real(block: np.ndarray) -> np.ndarray:
    if np.iscomplexobj(block):
        return np.abs(block)
    return np.asarray(block, dtype=np.float64)


def image(rec: Record, name: str, window: tuple[int, int, int, int] | None = None,
          max_side: int = THUMB_SIDE) -> Image:
    """The array ``name`` (2-D, or the first plane of more) as an :class:`Image` of ``window``.

    Only every ``step``-th sample of the window is read (:meth:`Record.region`), from the chunks
    that hold them. Complex arrays are shown as their magnitude.
    """
    info = rec.arrays[name]
    lead = (slice(0, 1),) * (len(info.shape) - 2)
    view = images.view_of((info.shape[-2], info.shape[-1]), window, max_side)
    block = _as_real(rec.region(name, lead + view.index))
    block = block.reshape(block.shape[-2:])
    low, high = images.value_range(block)
    data = base64.b64encode(images.png(images.colour(block, low, high))).decode("ascii")
    h, w = view.size
    zoom = max(1, min(8, MIN_SIDE // max(h, w)))  # small arrays drawn larger, pixel for pixel
    note = f"the first plane of {' × '.join(map(str, info.shape[:-2]))}" if lead else ""
    found = Image(f"data:image/png;base64,{data}", w * zoom, h * zoom, zoom, low, high,
                  "" if info.units == "1" else info.units, view.step,
                  (view.y0, view.y1, view.x0, view.x1), note)
    if info.pitch is None:
        return found
    (dy, dx), (oy, ox) = info.pitch, info.origin or (0.0, 0.0)
    length, px = images.scale_bar(dx * view.step / zoom, w * zoom)
    extent = (f"x {images.si_length(ox + view.x0 * dx)} to {images.si_length(ox + (view.x1 - 1) * dx)}, "
              f"y {images.si_length(oy + view.y0 * dy)} to {images.si_length(oy + (view.y1 - 1) * dy)}; "
              f"pitch {images.si_length(dy)} × {images.si_length(dx)}")
    return Image(**{**found.__dict__, "scale_text": images.si_length(length), "scale_px": px,
                    "extent_text": extent})


@dataclass(frozen=True)
class Profile:
    """A 1-D array as an SVG polyline: points in a 600 × 150 box, range and units."""

    points: str
    low: float
    high: float
    units: str
    count: int
    step: int


def profile(rec: Record, name: str) -> Profile:
    """The 1-D array ``name`` as a :class:`Profile`, at most :data:`PROFILE_POINTS` samples read."""
    info = rec.arrays[name]
    n = info.shape[0]
    step = max(1, math.ceil(n / PROFILE_POINTS))
    y = _as_real(rec.region(name, (slice(0, n, step),)))
    low, high = images.value_range(y)
    span = high - low or 1.0
    xs = np.linspace(0.0, 600.0, len(y)) if len(y) > 1 else np.zeros(len(y))
    ys = 150.0 - (np.nan_to_num(y, nan=low) - low) / span * 150.0
    units = "" if info.units == "1" else info.units
    return Profile(" ".join(f"{a:.1f},{b:.1f}" for a, b in zip(xs, ys)), low, high, units, n, step)


def shown(info: ArrayInfo) -> str:
    """How an array is drawn on its record's page: ``"image"``, ``"profile"`` or ``""`` (listed only)."""
    if 0 in info.shape or info.dtype.startswith(("|S", "<U", "|V", "O")):
        return ""
    if len(info.shape) >= 2:
        return "image"
    return "profile" if len(info.shape) == 1 else ""


def record_context(store: Store, rec: Record) -> dict[str, Any]:
    """Everything the record page shows (its images drawn at :data:`THUMB_SIDE` pixels at most)."""
    all_children = store.catalog.children(rec.id)
    children = all_children[:MAX_CHILDREN]
    kin = {r.id: r for r in store.catalog.query(
        f"id IN ({','.join('?' * len(rec.parents + tuple(children)))})", (*rec.parents, *children))} \
        if rec.parents or children else {}
    runs = store.produced_by(rec.id)
    arrays = []
    for name, info in rec.arrays.items():
        how = shown(info)
        arrays.append({"name": name, "info": info, "how": how,
                       "image": image(rec, name) if how == "image" else None,
                       "profile": profile(rec, name) if how == "profile" else None})
    return {"rec": rec, "size": size_text(rec.nbytes()),
            "metadata": metadata_rows(rec.metadata),
            "parents": [(p, kin.get(p)) for p in rec.parents],
            "children": [(c, kin.get(c)) for c in children],
            "more_children": len(all_children) - len(children),
            "runs": [{"rec": r, "run": run, "config": metadata_rows(dict(run.config))}
                     for r, run in ((r, Run.from_record(r)) for r in runs)],
            "arrays": arrays,
            "handoff": Handoff.from_record(rec) if rec.kind == Handoff.KIND else None}
