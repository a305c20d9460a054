"""``calibration``: fitted parameters of the lab's processes; a contrast curve and a material are two."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from labflow.errors import InputError, SchemaError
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

    def __post_init__(self) -> None:
        if self.TYPE is not None and self.calibration_type != self.TYPE:
            raise SchemaError(f"{self.WHAT} has calibration_type {self.TYPE!r}, not "
                              f"{self.calibration_type!r}")

    @classmethod
    def from_record(cls: type[C], rec: Record) -> C:
        """The calibration of a stored record; a subclass refuses a calibration of another type.

        Raises
        ------
        InputError
            For a calibration of another type than the subclass reads.
        """
        if cls.TYPE is not None:
            found = Calibration.from_record(rec).calibration_type
            if found != cls.TYPE:
                raise InputError(f"{rec.ref} is a {found} calibration, not {cls.WHAT}")
        return super().from_record(rec)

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
    """A ``contrast_curve`` calibration: depth written against gray level (:meth:`curve`).

    ``params`` is the curve's :meth:`labflow.litho.contrast_curve.ContrastCurve.to_dict` (depths in
    metres); ``calibration_type`` is ``contrast_curve``, given or not.
    """

    TYPE: ClassVar[str | None] = "contrast_curve"
    WHAT: ClassVar[str] = "a contrast curve"

    calibration_type: str = field(default="contrast_curve", kw_only=True)

    def curve(self) -> Curve:
        """The curve as the library's :class:`labflow.litho.contrast_curve.ContrastCurve`."""
        from labflow.litho.contrast_curve import ContrastCurve as Curve

        return Curve.from_dict(dict(self.params))


@dataclass(frozen=True)
class Material(Calibration):
    """A ``dispersion`` calibration: a material's refractive index n(λ) (:meth:`material`).

    ``params`` is :func:`labflow.optics.materials.material_to_dict` of the model (wavelengths in
    metres), with its ``valid_range``; ``calibration_type`` is ``dispersion``, given or not.
    """

    TYPE: ClassVar[str | None] = "dispersion"
    WHAT: ClassVar[str] = "a material dispersion"

    calibration_type: str = field(default="dispersion", kw_only=True)

    def material(self) -> Dispersion:
        """The Cauchy or Sellmeier model (:func:`labflow.optics.materials.material_from_dict`)."""
        from labflow.optics.materials import material_from_dict

        return material_from_dict(dict(self.params))
