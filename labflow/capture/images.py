"""Edge and scene images from files: camera RAW through B.4, or ordinary TIFF/PNG/BMP images."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labflow.errors import InputError

RAW_SUFFIXES = {".dng", ".cr2", ".cr3", ".nef", ".arw", ".orf", ".rw2", ".raf", ".pef", ".srw", ".raw"}


def read_image(path: str | Path) -> np.ndarray:
    """An image as float64 (rows, columns) or (rows, columns, 3) RGB.

    RAW files become linear RGB in [0, 1] (:func:`labflow.capture.linear.linear_rgb`); other images
    keep their stored values (8- or 16-bit, gray or RGB; an alpha channel is dropped).
    """
    return read_image_limits(path)[0]


def read_image_limits(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """An image as :func:`read_image` gives it, with maps of its pixels at the limits of its format.

    Returns
    -------
    (image, saturated, floored)
        Boolean maps of ``image``'s shape: for a RAW file the pixels drawing on a raw sample at the
        white level and at or below the black level (:func:`labflow.capture.linear.clipped`,
        :func:`~labflow.capture.linear.floored`); for an integer image the values at the type's
        largest value and at 0; ``None`` for a floating-point image (no known limits).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"image file {path} does not exist")
    if path.suffix.lower() in RAW_SUFFIXES:
        from labflow.capture.linear import clipped, floored, linear_rgb
        from labflow.capture.raw import read_raw

        frame = read_raw(path)
        return (np.moveaxis(linear_rgb(frame), 0, -1).astype(np.float64),
                np.moveaxis(clipped(frame), 0, -1), np.moveaxis(floored(frame), 0, -1))
    stored = _read_stored(path)
    if np.issubdtype(stored.dtype, np.integer):
        return stored.astype(np.float64), stored == np.iinfo(stored.dtype).max, stored == 0
    return stored.astype(np.float64), None, None


def _read_stored(path: Path) -> np.ndarray:
    """A TIFF/PNG/BMP/JPEG image in its stored type, RGB order, alpha dropped."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path} is not an image OpenCV can read (TIFF, PNG, BMP, JPEG) nor a RAW file")
    if image.ndim == 3:
        if image.shape[2] not in (3, 4):
            raise InputError(f"{path} has {image.shape[2]} channels; expected gray or RGB")
        image = image[..., 2::-1]  # BGR(A) -> RGB
    return image
