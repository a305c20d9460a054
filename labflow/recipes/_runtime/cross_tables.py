"""Record plumbing shared by the Table S2 and S3 recipes: their parameters, target, trained models and
table record."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import CrossEvaluation, LithoModel, Target
from labflow.store import Array
from labflow.validate import FRACTION, POSITIVE

if TYPE_CHECKING:
    from labflow.design.tables import Setup, TableResult, Trained


@dataclass(frozen=True)
class TableParams:
    """Parameters both tables take (SI units, as the field names say): the target, the grids, the
    writer levels, the neural model and its training, and the designs (see each recipe's ``Params``)."""

    target: str = ""
    target_px: int = 16
    design_pitch_m: float = 2e-6
    simulation_pitch_m: float = 250e-9
    r: int = 8
    design_px: int = 0
    wavelength_m: float = 633e-9
    distance_m: float = 0.1
    material: str = "OrmoComp"
    levels: int = 16
    max_height_m: float = 0.0
    tile_px: int = 256
    train_layouts: int = 8
    layout_px: int = 24
    f0: int = 16
    fi: int = 16
    n_blocks: int = 2
    crop: int = 16
    batch: int = 8
    steps_per_epoch: int = 20
    max_epochs: int = 30
    patience: int = 10
    train_lr: Annotated[float, POSITIVE] = 1e-2
    val_fraction: Annotated[float, FRACTION] = 0.25
    steps: int = 80
    lr: Annotated[float, POSITIVE] = 0.03
    beta: Annotated[float, POSITIVE] = 0.1
    seed: int = 0

    def memory_bytes(self) -> int:
        """Peak memory estimate, bytes (:mod:`labflow.design.footprint`): the largest of a design
        (``design_px``, else ``target_px``, at the simulation pitch), the training layouts through the
        true process and one training step of the neural model at the finest ``r`` the table uses."""
        from labflow.design.footprint import hologram_bytes, layouts_bytes, training_bytes

        ratio = self.design_pitch_m / self.simulation_pitch_m
        r = max(self.r, *getattr(self, "ratios", ()), getattr(self, "standard_r", 0))
        return max(hologram_bytes(self.design_px or self.target_px, ratio),
                   layouts_bytes(2 * self.train_layouts, int(self.layout_px * ratio)),
                   training_bytes(self.batch, self.crop, r, self.f0, self.fi, self.n_blocks))


def put_model(ctx: RunContext, name: str, kind: str, m: Trained, truth: dict[str, Any]) -> str:
    """A new ``litho_model`` record of a model trained here (weights ``w.<name>``); its id."""
    import numpy as np

    if "record" in m.training:
        return m.training["record"]
    arrays = {f"w.{k}": Array(v.detach().cpu().numpy().astype(np.float32), "1")
              for k, v in m.model.state_dict().items()}
    record = LithoModel(
        model=kind, config={"model": m.model.config, "training": m.training},
        input_pitch_m=(m.input_pitch, m.input_pitch), output_pitch_m=(m.output_pitch, m.output_pitch),
        upsample_ratio=m.model.scale, metrics=m.metrics,
        extra={"trained_on": "synthetic true process", "truth": truth})
    return ctx.put("litho_model", name[:128], record.to_metadata(), arrays, parents=[])


def target_of(ctx: RunContext, ref: str, n: int) -> tuple[Any, str]:
    """The target intensity and its record id: the ``target`` record ``ref``, or a new built-in frame."""
    import numpy as np

    from labflow.design.tables import frame_target

    if ref:
        rec = ctx.input(ref, "target")
        image = rec.read("intensity")
        if image.ndim != 2:
            raise InputError(f"{rec.ref} has {image.ndim} axes; a hologram target is one 2-D image")
        return image.astype(np.float32), rec.id
    image = frame_target(n).numpy()
    target = Target(description=f"built-in frame target, {n}×{n} px")
    return image, ctx.put("target", f"frame-{n}", target.to_metadata(), {"intensity": Array(image, "1")},
                          parents=[])


def put_table(ctx: RunContext, name: str, table: str, result: TableResult, setup: Setup, target: Any,
              parents: list[str], models: dict[str, str], truth: dict[str, Any], settings: dict[str, Any],
              notes: list[str], title: str = "") -> None:
    """The ``cross_evaluation`` record: matrix, designs, reconstructions under the truth, HTML page.

    ``title`` defaults to "Table S<n>: PSNR (dB) of each design (column) under each model (row)".
    """
    import numpy as np

    from labflow.report.cross_table import cross_table_page

    t = result.table
    designs = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in result.designs.items()}
    seen = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in result.intensities.items()}
    title = title or f"Table {table[-2:].upper()}: PSNR (dB) of each design (column) under each model (row)"
    page = cross_table_page(title, t.rows, t.columns, t.psnr_db, notes, designs, seen, target=target,
                            design_pitch_m=setup.design_pitch, wavelength_m=setup.wavelength,
                            distance_m=setup.distance)
    pitch = (setup.design_pitch, setup.design_pitch)
    record = CrossEvaluation(
        description=title, table=table, rows=tuple(t.rows), columns=tuple(t.columns),
        psnr_db=tuple(tuple(row) for row in t.psnr_db), pitch_m=pitch,
        simulation_pitch_m=setup.simulation_pitch, wavelengths_m=(setup.wavelength,),
        material=setup.material.name, models=models, truth=truth, settings=settings)
    ctx.put("cross_evaluation", name[:128], record.to_metadata(), {
        "psnr_db": Array(np.asarray(t.psnr_db, np.float64), "dB"),
        "height": record.grid_array("height", np.stack([designs[c] for c in t.columns]), "m"),
        "intensity_true": Array(np.stack([seen[c] for c in t.columns]), "1"),
        "target": Array(np.asarray(target, np.float32), "1"),
        "html": Array(np.frombuffer(page.encode("utf-8"), np.uint8), "1")}, parents=parents)
