"""Migrations of stored metadata to newer schema versions, by ``(kind, old version)``.

Each takes the metadata of one version and returns that of the next; :class:`SchemaRegistry` applies
them in turn when an older record is read (the stored file never changes). Each one states what the
older version implied.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def psf_capture_v1_to_v2(v1: dict[str, Any]) -> dict[str, Any]:
    """v2 adds optional white balance, colour matrices, exposure, sources and a frame count (1)."""
    out = {**v1, "frames": v1.get("frames", 1)}
    if "source" in v1 and "sources" not in v1:
        out["sources"] = [v1["source"]]
    return out


def afm_scan_v1_to_v2(v1: dict[str, Any]) -> dict[str, Any]:
    """afm_scan v1 kept every channel in an array named ``height``; v2 names what it measures.

    The quantity comes from the vendor's channel name (``AmplitudeRetrace`` → amplitude), as the
    readers give it now; a name that says nothing else keeps v1's claim of ``height``.
    """
    from labflow.io.afm.quantity import quantity_of

    quantity = quantity_of(str(v1.get("channel", "")))
    return {**v1, "quantity": "height" if quantity in ("other", "unknown") else quantity}


MIGRATIONS: dict[tuple[str, int], Callable[[dict[str, Any]], dict[str, Any]]] = {
    ("psf_capture", 1): psf_capture_v1_to_v2,
    ("afm_scan", 1): afm_scan_v1_to_v2,
}
