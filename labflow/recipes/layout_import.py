"""Recipe ``layout.import``: a bitmap/TIFF of gray levels, or a GDSII/OASIS file, into a ``layout`` record."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from labflow.choices import Polarity
from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Layout, Source
from labflow.validate import warn_unusual_layout


@dataclass(frozen=True)
class Params:
    """Parameters (SI). ``levels`` 0: 256 for 8-bit images, else 1024 (the DWL 66+), or 65536 above.

    ``polarity``: ``depth`` when the levels are depths to write into the resist master, ``height``
    when they are heights of the finished part. GDS/OASIS files (``.gds``, ``.oas``) are rasterised
    onto ``pitch_m`` with layer = gray, or ``layer_map`` entries ``GRAY=LAYER[/DATATYPE]``; vertices
    off the pitch grid are refused unless ``snap``.
    """

    file: str
    pitch_m: float
    level_height_m: float = 0.0
    levels: int = 0
    polarity: Polarity = "depth"
    name: str = ""
    layer_map: tuple[str, ...] = ()
    snap: bool = False


VECTOR_SUFFIXES = (".gds", ".gds2", ".gdsii", ".oas", ".oasis")


def run(ctx: RunContext, p: Params) -> None:
    """Import a bitmap of gray levels as a layout on the given writer pitch."""
    import numpy as np

    from labflow.io.bitmap import read_gray_image

    path = Path(p.file)
    if not path.is_file():
        raise InputError(f"layout image {path} does not exist")
    extra = {}
    if path.suffix.lower() in VECTOR_SUFFIXES:
        from labflow.handoff.import_vector import rasterise_vector_file

        gray, levels, extra = rasterise_vector_file(path, p.pitch_m, p.levels, p.layer_map, p.snap)
        top = int(gray.max())
    else:
        if p.layer_map or p.snap:
            raise InputError(f"{path} is a bitmap; layer_map and snap apply to GDS/OASIS files only")
        gray = read_gray_image(path)
        top = int(gray.max())
        levels = p.levels or (256 if gray.dtype.itemsize == 1 else 1024 if top < 1024 else 65536)
    if top >= levels:
        raise InputError(f"{path} has gray level {top}, beyond the {levels} levels (0..{levels - 1}); "
                         f"raise levels")
    layout = Layout(pitch_m=(p.pitch_m, p.pitch_m), levels=levels, polarity=p.polarity,
                    description=f"imported from {path.name}", level_height_m=p.level_height_m or None,
                    source=Source(path.name, hashlib.sha256(path.read_bytes()).hexdigest(),
                                  path.suffix.lstrip(".").lower()),
                    extra=extra or None)
    dtype = np.uint16 if levels <= 65536 else np.uint32
    warn_unusual_layout(f"layout {p.name or path.name.split('.')[0]}", gray.shape, p.pitch_m)
    ctx.put("layout", p.name or path.name.split(".")[0], layout.to_metadata(),
            {"gray": layout.grid_array("gray", gray.astype(dtype), "1")})
