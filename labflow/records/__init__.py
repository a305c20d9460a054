"""Typed record kinds: one frozen dataclass per kind of the store's records, fields in SI units.

Recipes, the CLI, the demo and the reports read records through these classes and write their
metadata with :meth:`~labflow.records.base.RecordKind.to_metadata`; no code outside this package
indexes a record's metadata by string (``tests/test_records_access.py`` checks it)::

    from labflow.records import Layout
    layout = Layout.from_record(store.get("layout:lens@latest"))
    for index, block in layout.gray.tiles((1024, 1024)):
        ...

=================  ==================  ==================================================
kind               class               arrays
=================  ==================  ==================================================
layout             Layout              gray (pitch = ``pitch_m``)
design             Design              height (pitch = ``pitch_m``), intensity, loss, ...
afm_scan           AfmScan             the channel by quantity, valid (pitch = ``pitch_m``)
afm_source         AfmSource           file
calibration        Calibration         (by type) image for dark/white references
 - contrast_curve  ContrastCurve       -
 - dispersion      Material            -
psf_capture        PsfCapture          image (pitch = ``pixel_pitch_m``)
simulation         Simulation          intensity (pitch = ``pitch_m``)
dataset            Dataset             inputs, targets
litho_model        LithoModel          w.<parameter>
report             Report              html, psf_measured, psf_simulated
cross_evaluation   CrossEvaluation     psnr_db, height (pitch = ``pitch_m``), target, html
handoff            Handoff             -
run                Run                 -
target             Target              intensity
=================  ==================  ==================================================
"""

from labflow.errors import SchemaError
from labflow.records.afm import AfmScan, AfmSource
from labflow.records.base import RecordKind, StoredArray
from labflow.records.calibration import Calibration, ContrastCurve, Material
from labflow.records.capture import Exposure, PsfCapture
from labflow.records.common import Source
from labflow.records.dataset import Dataset
from labflow.records.design import CheckpointState, Design, HologramSettings, ImagingSettings
from labflow.records.handoff import Handoff, PackageFile, Verification
from labflow.records.layout import Layout
from labflow.records.litho_model import LithoModel
from labflow.records.report import CrossEvaluation, Report
from labflow.records.run import Run
from labflow.records.simulation import Simulation
from labflow.records.target import Target
from labflow.store.record import Record

KINDS: dict[str, type[RecordKind]] = {cls.KIND: cls for cls in (
    AfmScan, AfmSource, Calibration, CrossEvaluation, Dataset, Design, Handoff, Layout, LithoModel,
    PsfCapture, Report, Run, Simulation, Target)}
"""The class of each record kind."""


def from_record(rec: Record) -> RecordKind:
    """The typed object of any stored record (the class of its kind, :data:`KINDS`).

    Raises
    ------
    SchemaError
        For a kind no class reads.
    """
    if rec.kind not in KINDS:
        raise SchemaError(f"{rec.ref}: no typed class reads {rec.kind} records")
    return KINDS[rec.kind].from_record(rec)


__all__ = ["KINDS", "AfmScan", "AfmSource", "Calibration", "CheckpointState", "ContrastCurve",
           "CrossEvaluation", "Dataset", "Design", "Exposure", "Handoff", "HologramSettings",
           "ImagingSettings", "Layout", "LithoModel", "Material", "PackageFile", "PsfCapture",
           "RecordKind", "Report", "Run", "Simulation", "Source", "StoredArray", "Target",
           "Verification", "from_record"]
