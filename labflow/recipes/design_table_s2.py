"""Recipe ``design.table-s2``: supplement Table S2 on a synthetic true process, as a record and a report."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated

from labflow.errors import InputError
from labflow.recipes._runtime.cross_tables import TableParams, put_model, put_table, target_of
from labflow.recipes._runtime.runner import RunContext
from labflow.records import LithoModel
from labflow.validate import POSITIVE

if TYPE_CHECKING:
    from labflow.design.tables import Setup, Trained


@dataclass(frozen=True)
class Params(TableParams):
    """Parameters (SI units, as the field names say).

    ``target``: a ``target`` record, or "" for the built-in frame of ``target_px`` pixels.
    Grids: ``design_pitch_m`` (writer), ``simulation_pitch_m`` and ``r``; the litho models take
    the layout at ``r · simulation_pitch_m``, which must divide the design pitch. ``design_px``:
    design side, 0 for the target's size. ``levels`` linear writer levels over ``max_height_m``
    (0: one 2π height). Training: ``train_layouts`` random design-like layouts of ``layout_px``
    design pixels through the true process; the neural model of Table S1 (``f0``, ``fi``,
    ``n_blocks``; ``crop``, ``batch``, ``steps_per_epoch``, ``max_epochs``, ``patience``,
    ``train_lr``, ``val_fraction`` of labflow's litho training); the physical model fitted from
    ``sigma_m`` to ``physical_layouts`` layouts by ``physical_steps`` Adam steps of
    ``physical_lr``. ``neural_model`` / ``physical_model``: ``litho_model`` records to use instead
    of training (they must be for these pitches and r). Designs: ``steps`` Adam steps of ``lr``
    (in height ranges), B.2's ``beta``, one random start from ``seed``.
    """

    name: str = "table-s2"
    sigma_m: float = 0.8e-6
    physical_layouts: int = 3
    physical_steps: int = 60
    physical_lr: Annotated[float, POSITIVE] = 0.05
    neural_model: str = ""
    physical_model: str = ""

    def memory_bytes(self) -> int:
        """Peak memory estimate, bytes: the tables' (:meth:`TableParams.memory_bytes`), or the
        physical model's blur of its layouts (:func:`labflow.design.footprint.physical_fit_bytes`) if
        larger."""
        from labflow.design.footprint import physical_fit_bytes

        return max(super().memory_bytes(), physical_fit_bytes(self.layout_px, self.design_pitch_m,
                                                              self.simulation_pitch_m, self.sigma_m,
                                                              self.physical_layouts))


def trained_model(ctx: RunContext, ref: str, setup: Setup, r: int, kind: str) -> Trained:
    """A ``litho_model`` record's model, refused unless it maps this set-up's input pitch at ratio ``r``."""
    import torch

    from labflow.design.tables import Trained
    from labflow.litho.registry import build_model

    rec = ctx.input(ref, "litho_model")
    stored = LithoModel.from_record(rec)
    pin, pout = stored.input_pitch_m, stored.output_pitch_m
    want = (setup.input_pitch, setup.output_pitch(r))
    if stored.model != kind or not setup.fits(pin, pout, r):
        raise InputError(f"{rec.ref} is a {stored.model} model for {pin[0]:.4g} m → {pout[0]:.4g} m "
                         f"(r = {stored.upsample_ratio}); this table needs a {kind} model for "
                         f"{want[0]:.4g} m → {want[1]:.4g} m (r = {r}): train one for these pitches or leave "
                         f"{kind}_model empty")
    model = build_model(**stored.architecture)
    model.load_state_dict({k: torch.from_numpy(v) for k, v in stored.weights().items()})
    return Trained(model.eval().requires_grad_(False), pin[0], pout[0], dict(stored.metrics or {}),
                   {"record": rec.id})


def run(ctx: RunContext, p: Params) -> None:
    """Table S2: a hologram designed through each of four litho models, scored under each and the truth."""
    import torch

    from labflow.design.tables import Designing, Setup, Training, table_s2
    from labflow.litho.train import TrainConfig
    from labflow.optics import get_material
    from labflow.recipes._runtime.params import as_config
    from labflow.synthetic import true_litho

    setup = Setup(p.design_pitch_m, p.simulation_pitch_m, p.r, get_material(p.material), p.wavelength_m,
                  p.distance_m, p.levels, p.max_height_m, p.tile_px)
    training = Training(p.train_layouts, p.layout_px, {"f0": p.f0, "fi": p.fi, "n_blocks": p.n_blocks},
                        TrainConfig(crop=p.crop, batch=p.batch, steps_per_epoch=p.steps_per_epoch,
                                    max_epochs=p.max_epochs, patience=p.patience, lr=p.train_lr,
                                    val_fraction=p.val_fraction, seed=p.seed),
                        p.sigma_m, p.physical_layouts, p.physical_steps, p.physical_lr, p.seed)
    neural = trained_model(ctx, p.neural_model, setup, p.r, "neural") if p.neural_model else None
    physical = trained_model(ctx, p.physical_model, setup, p.r, "physical") if p.physical_model else None
    target, target_id = target_of(ctx, p.target, p.target_px)
    designing = Designing(p.design_px or target.shape[0], p.steps, p.lr, p.beta, p.seed)
    truth_model = true_litho(r=p.r, pitch_m=setup.input_pitch, max_depth_m=setup.height_range)
    result = table_s2(setup, truth_model, torch.as_tensor(target), training, designing, neural=neural,
                      physical=physical, progress=ctx.progress)
    truth = {"process": "labflow.synthetic.true_litho", **truth_model.config}
    models = {k: put_model(ctx, f"{p.name}-{k}", k, m, truth) for k, m in result.models.items()}
    put_table(ctx, p.name, "table_s2", result, setup, target, [target_id, *models.values()], models, truth,
              as_config(p), notes(p, designing.design_px))


def notes(p: Params, design_px: int) -> list[str]:
    """The paragraphs under the table: what its rows and columns are, its settings with their units, and
    the supplement's figures."""
    from labflow.design.tables import PAPER_S2
    from labflow.report.quantities import length_text

    return [f"Rows: the model each design is evaluated under ('true': the synthetic true process); columns: "
            f"the model it was designed through. Design pitch {length_text(p.design_pitch_m)}, simulation "
            f"pitch {length_text(p.simulation_pitch_m)}, r = {p.r}, {p.levels} levels, {p.material} at "
            f"{length_text(p.wavelength_m)}, {design_px} px designs, {p.steps} Adam steps.",
            f"The supplement's Table S2 (real fabrication, no true row), dB, rows in this order: "
            f"{'; '.join(map(str, PAPER_S2))}."]
