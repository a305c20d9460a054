"""Reader of the public registered design/AFM pairs (Neural_Lithography ``printed_data`` layout).

Folder layout: ``mask/FOV{ab}{c}.tif`` (height levels of 0.1 µm, some stored as 3-channel
8-bit with equal channels), ``afm/FOV{ab}{c}.tif`` (8-bit), and ``src_max_dict.txt`` (a Python
dict literal: tile file name -> AFM height in metres of value 255).
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

import numpy as np

from labflow.errors import InputError
from labflow.io.bitmap import read_gray_image

LEVEL_HEIGHT_M = 1e-7
PITCH_M = 1e-7
FOV42_MIN_M = 2.1e-8  # the FOV42 tiles were min-max normalised; the raw scan's minimum (data README)


def load_litho_pairs(folder: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The registered pairs as ``(scan name, layout height m, AFM height m)``, float32, 0.1 µm pitch.

    Layout height = pixel level × 0.1 µm. AFM height = value / 255 × ``src_max[name]``, except for
    the tiles of FOV42, which were min–max normalised: value / 255 × (max − min) + min.
    """
    folder = Path(folder)
    try:
        src_max = ast.literal_eval((folder / "src_max_dict.txt").read_text())
    except (OSError, ValueError, SyntaxError) as e:
        raise InputError(f"{folder}/src_max_dict.txt is missing or not a dict literal ({e})") from e
    pairs = []
    for mask in sorted((folder / "mask").glob("FOV*.tif")):
        scan, top = mask.stem[:-1], src_max[mask.name]
        low = FOV42_MIN_M if scan == "FOV42" else 0.0
        afm = low + read_gray_image(folder / "afm" / mask.name).astype(np.float64) / 255.0 * (top - low)
        layout = (read_gray_image(mask) * LEVEL_HEIGHT_M).astype(np.float32)
        pairs.append((scan, layout, afm.astype(np.float32)))
    if not pairs:
        raise InputError(f"{folder} holds no mask/FOV*.tif tiles")
    return pairs


def folder_sha256(folder: Path) -> str:
    """SHA-256 over every file below ``folder``, in sorted path order, each as its name then its bytes.

    Names one version of an imported folder: any changed byte, renamed or added file changes it.
    """
    digest = hashlib.sha256()
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file():
            digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()
