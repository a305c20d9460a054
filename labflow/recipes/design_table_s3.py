"""Recipe ``design.table-s3``: supplement Table S3 (neural models at several r) on a synthetic truth."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.recipes._runtime.cross_tables import TableParams, put_model, put_table, target_of
from labflow.recipes._runtime.runner import RunContext


@dataclass(frozen=True)
class Params(TableParams):
    """Parameters (SI units, as the field names say).

    ``target``: a ``target`` record, or "" for the built-in frame of ``target_px`` pixels. The
    litho models take the layout at ``r · simulation_pitch_m`` (which must divide
    ``design_pitch_m``); one neural model is trained for each ratio in ``ratios`` and the model at
    ``standard_r`` (the paper's 10×) and the true process at that ratio evaluate every design.
    ``levels``, ``max_height_m``, training and design settings as ``design.table-s2``.
    """

    name: str = "table-s3"
    ratios: tuple[int, ...] = (2, 4, 8, 10)
    standard_r: int = 10


def run(ctx: RunContext, p: Params) -> None:
    """Table S3: neural models at each r; designs scored at their own r, the standard r and by the truth."""
    import torch

    from labflow.design.tables import Designing, Setup, Training, table_s3
    from labflow.litho.train import TrainConfig
    from labflow.optics import get_material
    from labflow.recipes._runtime.params import as_config
    from labflow.synthetic import true_litho

    setup = Setup(p.design_pitch_m, p.simulation_pitch_m, p.r, get_material(p.material), p.wavelength_m,
                  p.distance_m, p.levels, p.max_height_m, p.tile_px)
    training = Training(p.train_layouts, p.layout_px, {"f0": p.f0, "fi": p.fi, "n_blocks": p.n_blocks},
                        TrainConfig(crop=p.crop, batch=p.batch, steps_per_epoch=p.steps_per_epoch,
                                    max_epochs=p.max_epochs, patience=p.patience, lr=p.train_lr,
                                    val_fraction=p.val_fraction, seed=p.seed), seed=p.seed)
    target, target_id = target_of(ctx, p.target, p.target_px)
    designing = Designing(p.design_px or target.shape[0], p.steps, p.lr, p.beta, p.seed)

    def truth(q: int):
        return true_litho(r=q, pitch_m=setup.input_pitch, max_depth_m=setup.height_range)

    result = table_s3(setup, truth, torch.as_tensor(target), p.ratios, p.standard_r, training, designing,
                      progress=ctx.progress)
    process = {"process": "labflow.synthetic.true_litho", **truth(p.standard_r).config}
    models = {name: put_model(ctx, f"{p.name}-{name}", "neural", m, process)
              for name, m in result.models.items()}
    title = "Table S3: PSNR (dB) of designs made at each r (column) at their own r, the standard r, the truth"
    put_table(ctx, p.name, "table_s3", result, setup, target, [target_id, *models.values()], models, process,
              as_config(p), notes(p, setup.input_pitch, designing.design_px), title)


def notes(p: Params, input_pitch_m: float, design_px: int) -> list[str]:
    """The paragraphs under the table: what its rows and columns are, its settings with their units, and
    the supplement's figures."""
    from labflow.design.tables import PAPER_S3
    from labflow.report.quantities import length_text

    return [f"Columns: the r of the neural model a design was made through. Rows: evaluated by that model "
            f"('same'), by the r = {p.standard_r} model ('{p.standard_r}x', the paper's standard), and by "
            f"the synthetic true process at r = {p.standard_r} ('true'). Litho input pitch "
            f"{length_text(input_pitch_m)}, design pitch {length_text(p.design_pitch_m)}, {design_px} px "
            f"designs, {p.steps} Adam steps.",
            f"The supplement's Table S3 (r = 2, 4, 8, 10), dB: same {PAPER_S3[0]}, 10× {PAPER_S3[1]}."]
