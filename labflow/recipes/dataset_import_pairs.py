"""Recipe ``dataset.import-pairs``: an outside set of already registered (layout, AFM) tiles."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. ``folder``: ``mask/``, ``afm/`` and ``src_max_dict.txt`` as in the public
    Neural_Lithography ``printed_data`` (see :mod:`labflow.io.litho_pairs`); 0.1 µm pitch, r = 1.
    ``scans``: a shell pattern on the scan ids (e.g. ``"FOV[1-4]*"``) to import only the scans of
    one process condition; default all."""

    folder: str
    name: str = "litho-pairs"
    scans: str = "*"


def run(ctx: RunContext, p: Params) -> None:
    """Import registered tile pairs into a ``dataset`` record; each tile keeps the scan it came from."""
    import fnmatch

    import numpy as np

    from labflow.io.litho_pairs import PITCH_M, folder_sha256, load_litho_pairs

    folder = Path(p.folder)
    if not (folder / "mask").is_dir():
        raise InputError(f"{folder} has no mask/ folder; expected mask/, afm/ and src_max_dict.txt")
    every = load_litho_pairs(folder)
    pairs = [pair for pair in every if fnmatch.fnmatchcase(pair[0], p.scans)]
    if not pairs:
        known = sorted({scan for scan, _, _ in every})
        raise InputError(f"no scan in {folder} matches scans={p.scans!r}; its scans are {', '.join(known)}")
    ctx.put("dataset", p.name, {
        "input_pitch_m": [PITCH_M] * 2, "output_pitch_m": [PITCH_M] * 2,
        "pairs": [{"scan": scan, "layout": f"{scan}-tile-{i}"} for i, (scan, _, _) in enumerate(pairs)],
        "extra": {"upsample_ratio": 1, "source_folder": str(folder), "source_sha256": folder_sha256(folder),
                  "scans": p.scans,
                  "heights": "layout = level x 0.1 um; AFM = value/255 x src_max (FOV42: min-max)"}},
        {"inputs": Array(np.stack([x for _, x, _ in pairs]), "m", pitch=(PITCH_M, PITCH_M)),
         "targets": Array(np.stack([y for _, _, y in pairs]), "m", pitch=(PITCH_M, PITCH_M))})
