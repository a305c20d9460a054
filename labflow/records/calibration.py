"""``calibration``: fitted parameters of the lab's processes; a contrast curve and a material are two."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from labflow.errors import InputError
from labflow.records.base import RecordKind, to_json
from labflow.records.common import frame_sources
from labflow.store.record import Record

if TYPE_CHECKING:
    from labflow.capture.raw import RawFrame
    from labflow.litho.contrast_curve import ContrastCurve as Curve
    from labflow.optics.materials import Material as Dispersion

C = TypeVar("C", bound="Calibration")


@dataclass(frozen=True)
class Calibration(RecordKind):
    """A calibration of any type.

    Attributes
    ----------
    calibration_type
        ``contrast_curve``, ``white_reference``, ``dark_reference``, ``colour_matrix`` or ``dispersion``.
    params
        The fitted parameters, SI units (their form is the type's: see the subclasses).
    description, quality, extra
        A note, fit residuals and counts, free-form notes.
    """

    KIND: ClassVar[str] = "calibration"
    TYPE: ClassVar[str | None] = None
    WHAT: ClassVar[str] = "calibration"

    calibration_type: str
    params: Mapping[str, Any]
    description: str | None = None
    quality: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] | None = None

    @classmethod
    def from_record(cls: type[C], rec: Record) -> C:
        """The calibration of a stored record; a subclass refuses a calibration of another type.

        Raises
        ------
        InputError
            For a calibration of another type than the subclass reads.
        """
        obj = super().from_record(rec)
        if cls.TYPE is not None and obj.calibration_type != cls.TYPE:
            raise InputError(f"{rec.ref} is a {obj.calibration_type} calibration, not {cls.WHAT}")
        return obj

    @classmethod
    def of_frames(cls, calibration_type: str, description: str, frame: RawFrame,
                  frames: Sequence[RawFrame], quality: Mapping[str, Any], clipped_pixels: int) -> Calibration:
        """A dark or white reference of a RAW ``frame`` averaged from ``frames``; :meth:`frame` gives it back.

        Parameters
        ----------
        calibration_type
            ``dark_reference`` or ``white_reference``.
        description
            What the reference is, for a reader of the record.
        frame
            The mean frame (:func:`labflow.capture.raw.average_frames`); its fields are the ``params``.
        frames
            The RAW frames averaged, in order; each is named in ``extra["sources"]``.
        quality
            What the reference's check found (:func:`labflow.capture.linear.dark_reference`,
            :func:`~labflow.capture.linear.white_reference`).
        clipped_pixels
            Saturated mosaic samples (:func:`labflow.capture.raw.clipped_count`), added to ``quality``.
        """
        from labflow.capture.raw import frame_metadata

        return cls(calibration_type=calibration_type, params=frame_metadata(frame), description=description,
                   quality={**quality, "clipped_pixels": clipped_pixels},
                   extra={"sources": to_json(frame_sources(frames))})

    def frame(self) -> RawFrame:
        """The RAW frame of a dark or white reference (its ``params`` and array ``image``).

        Raises
        ------
        InputError
            For another type of calibration.
        """
        from labflow.capture.raw import frame_from_metadata

        if self.calibration_type not in ("dark_reference", "white_reference"):
            raise InputError(f"{self.record.ref} is not a RAW capture or a dark/white reference")
        return frame_from_metadata(self.params, self.array("image").read())


@dataclass(frozen=True)
class ContrastCurve(Calibration):
    """A ``contrast_curve`` calibration: depth written against gray level (:meth:`curve`)."""

    TYPE: ClassVar[str | None] = "contrast_curve"
    WHAT: ClassVar[str] = "a contrast curve"

    def curve(self) -> Curve:
        """The curve as the library's :class:`labflow.litho.contrast_curve.ContrastCurve`."""
        from labflow.litho.contrast_curve import ContrastCurve as Curve

        return Curve.from_dict(dict(self.params))


@dataclass(frozen=True)
class Material(Calibration):
    """A ``dispersion`` calibration: a material's refractive index n(λ) (:meth:`material`)."""

    TYPE: ClassVar[str | None] = "dispersion"
    WHAT: ClassVar[str] = "a material dispersion"

    def material(self) -> Dispersion:
        """The Cauchy or Sellmeier model (:func:`labflow.optics.materials.material_from_dict`)."""
        from labflow.optics.materials import material_from_dict

        return material_from_dict(dict(self.params))
