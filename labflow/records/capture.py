"""``psf_capture``: a camera frame (a Bayer mosaic or a developed image) and how it was taken."""

from __future__ import annotations

import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from labflow.records.base import RecordKind, StoredArray, from_fields, to_json
from labflow.records.common import Source, frame_sources

if TYPE_CHECKING:
    from labflow.capture.raw import RawFrame


@dataclass(frozen=True)
class Exposure:
    """Exposure metadata a camera file has (SI units)."""

    exposure_s: float | None = None
    iso: float | None = None
    f_number: float | None = None
    focal_length_m: float | None = None


@dataclass(frozen=True)
class PsfCapture(RecordKind):
    """A camera capture of a point source or a scene.

    Attributes
    ----------
    pixel_pitch_m
        Sensor pixel pitch (dy, dx), metres; also the pitch of the array ``image`` where it states
        one (checked equal on read).
    bayer_pattern, black_level, white_level, as_shot_wb, color_matrix, rgb_xyz_matrix
        The RAW file's colour filter array, levels (DN) and colour data.
    frames, clipped_pixels, white_balance_source
        Frames averaged, saturated mosaic samples, where the white balance came from.
    wavelengths_m, exposure_s, distance_m
        Illumination wavelengths, exposure time and object or sensor distance (SI).
    camera, exposure, source, sources, extra
        The camera, the file's exposure data, the file(s) it was read from, free-form notes.
    """

    KIND: ClassVar[str] = "psf_capture"
    GRIDS: ClassVar[Mapping[str, str]] = {"image": "pixel_pitch_m"}

    pixel_pitch_m: tuple[float, float]
    wavelengths_m: tuple[float, ...] | None = None
    exposure_s: float | None = None
    camera: str | None = None
    bayer_pattern: str | None = None
    black_level: tuple[float, ...] | None = None
    white_level: float | None = None
    distance_m: float | None = None
    source: Source | None = None
    as_shot_wb: tuple[float, ...] | None = None
    color_matrix: tuple[tuple[float, ...], ...] | None = None
    rgb_xyz_matrix: tuple[tuple[float, ...], ...] | None = None
    exposure: Exposure | None = None
    frames: int | None = None
    sources: tuple[Source, ...] | None = None
    clipped_pixels: int | None = None
    white_balance_source: str | None = None
    extra: Mapping[str, Any] | None = None

    @classmethod
    def of_frames(cls, frame: RawFrame, frames: Sequence[RawFrame], pixel_pitch_m: float,
                  clipped_pixels: int) -> PsfCapture:
        """The capture of a RAW ``frame`` averaged from ``frames``; its :meth:`frame` gives the fields back.

        Parameters
        ----------
        frame
            The mean frame (:func:`labflow.capture.raw.average_frames`).
        frames
            The RAW frames averaged, in order; each becomes one of :attr:`sources`.
        pixel_pitch_m
            Sensor pixel pitch, metres (square pixels), which RAW files do not record.
        clipped_pixels
            Saturated mosaic samples (:func:`labflow.capture.raw.clipped_count`).
        """
        from labflow.capture.raw import frame_metadata

        return typing.cast(PsfCapture, from_fields(cls, {
            **frame_metadata(frame), "pixel_pitch_m": (pixel_pitch_m, pixel_pitch_m),
            "sources": to_json(frame_sources(frames)), "clipped_pixels": clipped_pixels,
            "exposure_s": frame.exposure.get("exposure_s")}))

    @property
    def image(self) -> StoredArray:
        """The mosaic (DN) or developed image (``"1"``)."""
        return self.array("image")

    def frame(self) -> RawFrame:
        """The :class:`~labflow.capture.raw.RawFrame` of a RAW capture (fields and mosaic).

        Raises
        ------
        InputError
            When the capture lacks the RAW fields (it was not stored from a Bayer RAW file).
        """
        from labflow.capture.raw import frame_from_metadata

        fields = {k: v for k, v in to_json(self).items() if k != "pixel_pitch_m"}
        return frame_from_metadata(fields, self.image.read())
