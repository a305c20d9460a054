"""``report`` and ``cross_evaluation``: self-contained HTML pages and the numbers they show."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind, StoredArray


@dataclass(frozen=True)
class Report(RecordKind):
    """A report.

    Attributes
    ----------
    report_type
        ``psf_comparison`` or ``imaging_design``.
    title
        Its heading.
    inputs
        Role of each record it is about: record id.
    metrics
        The numbers it shows, SI units or units in the key names.
    warnings
        Findings it flags.
    extra
        Free-form notes.
    """

    KIND: ClassVar[str] = "report"

    report_type: str
    title: str
    inputs: Mapping[str, str]
    metrics: Mapping[str, Any]
    warnings: tuple[str, ...]
    extra: Mapping[str, Any] | None = None

    @property
    def html(self) -> StoredArray:
        """The page's UTF-8 bytes (uint8)."""
        return self.array("html")

    def html_text(self) -> str:
        """The page as text."""
        return self.html.read().tobytes().decode("utf-8")


@dataclass(frozen=True)
class CrossEvaluation(RecordKind):
    """A table of designs (columns) evaluated under litho models (rows), as Tables S2 and S3.

    Attributes
    ----------
    table
        ``table_s2`` or ``table_s3``.
    rows, columns
        Evaluation models and design models, in the order of :attr:`psnr_db`.
    psnr_db
        PSNR, dB, rows by columns.
    pitch_m
        Design (writer) pitch (dy, dx), metres; also the pitch of ``height`` (checked equal on read).
    simulation_pitch_m
        Simulation pitch of the models, metres.
    wavelengths_m
        Illumination wavelengths, metres.
    material
        Material of the replica.
    truth, models, settings, description, extra
        The true process, the model records used, the settings, a note, free-form notes.
    """

    KIND: ClassVar[str] = "cross_evaluation"
    GRIDS: ClassVar[Mapping[str, str]] = {"height": "pitch_m"}

    table: str
    rows: tuple[str, ...]
    columns: tuple[str, ...]
    psnr_db: tuple[tuple[float, ...], ...]
    pitch_m: tuple[float, float]
    simulation_pitch_m: float
    wavelengths_m: tuple[float, ...]
    material: str
    truth: Mapping[str, Any]
    description: str | None = None
    models: Mapping[str, str] | None = None
    settings: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] | None = None

    @property
    def height(self) -> StoredArray:
        """The designs' heights (design, H, W), metres."""
        return self.array("height")
