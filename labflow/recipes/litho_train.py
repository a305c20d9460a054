"""Recipe ``litho.train``: a litho model fitted to (layout, AFM) pairs, validated on held-out scans."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Annotated, Any, ClassVar

from labflow.choices import LithoModelName
from labflow.errors import InputError
from labflow.litho.train_config import TrainConfig
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Dataset, LithoModel
from labflow.store import Array
from labflow.validate import Range

if TYPE_CHECKING:
    import numpy as np

FIXED = ("nearest", "conventional")
"""Models without weights: evaluated on the same held-out scans, not trained."""


RECIPE_TEST_FRACTION = 0.2
"""The one default this recipe changes from :class:`TrainConfig` (which holds out no test scans):
a recipe run records unbiased ``test_*`` metrics unless ``test_fraction = 0`` is asked for."""


@dataclass(frozen=True, kw_only=True)
class Params(TrainConfig):
    """Parameters: :class:`~labflow.litho.train_config.TrainConfig`'s, with its defaults except
    ``test_fraction`` (:data:`RECIPE_TEST_FRACTION`), and the dataset and model.

    ``f0``, ``fi``, ``n_blocks``: the neural model of Table S1 (paper defaults). ``sigma_m``:
    starting blur σ of the physical model, metres. ``val_fraction`` is the share of *scans* held
    out for early stopping and ``test_fraction`` the share held out from both training and early
    stopping: the ``test_*`` metrics are the ones to report, the ``val_*`` ones are biased by the
    epoch choice. ``nearest`` and ``conventional`` have no weights and are only evaluated.
    """

    owner: ClassVar[str] = "recipe 'litho.train'"
    dataset: str
    model: LithoModelName = "neural"
    name: str = ""
    f0: int = 100
    fi: int = 100
    n_blocks: int = 2
    sigma_m: float = 1e-6
    test_fraction: Annotated[float, Range(0, 1, hi_open=True)] = RECIPE_TEST_FRACTION

    def memory_bytes(self) -> int:
        """Peak memory estimate of one training step of the neural model, bytes
        (:func:`labflow.design.footprint.training_bytes`), at ratio 1: the dataset's ratio is known
        only from the inputs, so this is a lower bound that refuses only sizes far too large."""
        from labflow.design.footprint import training_bytes

        if self.model != "neural":
            return 0
        return training_bytes(self.batch, self.crop, 1, self.f0, self.fi, self.n_blocks)


def _require_memory(p: Params, r: int, output_pitch: list[float]) -> None:
    """Refuse a training whose step, at the dataset's ratio ``r``, needs more memory than is available."""
    from labflow.design.footprint import blur_pitch_bytes, training_bytes
    from labflow.recipes._runtime.params import require_memory

    if p.model == "neural":
        need = training_bytes(p.batch, p.crop, r, p.f0, p.fi, p.n_blocks)
    elif p.model == "physical":
        need = blur_pitch_bytes(p.crop, r, p.sigma_m, output_pitch, p.batch)
    else:
        return
    require_memory(f"litho.train of a {p.model} model (batch {p.batch}, crop {p.crop}, r = {r})", need,
                   "lower batch or crop" + (", or sigma_m" if p.model == "physical" else ""))


def _model_config(p: Params, r: int, pitch: list[float], inputs: np.ndarray,
                  targets: np.ndarray) -> dict[str, Any]:
    """The registry config of the model to train (inputs, targets: layout and AFM heights, m)."""
    if p.model == "neural":
        return {"name": "neural", "f0": p.f0, "fi": p.fi, "n_blocks": p.n_blocks, "r": r}
    if p.model == "physical":
        if pitch[0] != pitch[1]:
            raise InputError(f"the physical model needs a square input pitch; the dataset has {pitch} m")
        return {"name": "physical", "sigma": p.sigma_m, "pitch": pitch[0], "r": r,
                "x_max": float(inputs.max()) or 1e-6, "y_max": float(targets.max()) or 1e-6}
    if p.model == "conventional" and r != 1:
        raise InputError(f"model 'conventional' predicts on the input grid (r = 1); this dataset has "
                         f"r = {r}: use 'nearest'")
    return {"name": "nearest", "r": r} if p.model == "nearest" else {"name": "conventional"}


def run(ctx: RunContext, p: Params) -> None:
    """Train a litho model on a dataset's pairs, split by scan, and compare it with nearest upsampling.

    The split holds out whole scans (``pairs[i]["scan"]``), never crops of a training scan: a
    validation set that picks the epoch and a test set that reports the errors. Losses
    are stored in m² (residuals in metres); weights as arrays ``w.<state-dict name>``.
    """
    ds = Dataset.from_record(ctx.input(p.dataset, "dataset"))  # a missing dataset is refused before torch
    import numpy as np

    from labflow.litho.base import upsample_ratio
    from labflow.litho.registry import build_model
    from labflow.litho.train import (
        TrainResult,
        check_pair_stacks,
        epoch_fraction,
        epoch_line,
        held_out_metrics,
        split_by_scan,
        split_pairs,
        train,
    )

    pin, pout = list(ds.input_pitch_m), list(ds.output_pitch_m)
    r = upsample_ratio(pin, pout, ds.ref)
    _require_memory(p, r, pout)
    if ds.inputs.units != "m":
        raise InputError(f"{ds.ref} inputs are in '{ds.inputs.units}'; litho.train needs layout "
                         f"heights in m")
    inputs, targets = ds.inputs.read().astype(np.float32), ds.targets.read().astype(np.float32)
    meta = ds.pairs
    check_pair_stacks(inputs.shape, targets.shape, len(meta), r, ds.ref)
    if any("scan" not in m for m in meta):
        raise InputError(f"{ds.ref}: every entry of 'pairs' needs a 'scan' id (the split is by scan)")
    pairs = [(str(m["scan"]), x, y) for m, x, y in zip(meta, inputs, targets)]
    config = TrainConfig(**{f.name: getattr(p, f.name) for f in fields(TrainConfig)})
    model_config = _model_config(p, r, pin, inputs, targets)

    def progress(epoch: int, train_loss: float, val_loss: float) -> None:
        ctx.progress(epoch_line(epoch, train_loss, val_loss, config.unit),
                     epoch_fraction(epoch, p.max_epochs))

    if p.model in FIXED:
        net = build_model(**model_config)
        split = split_by_scan([s for s, _, _ in pairs], p.val_fraction, p.seed, p.test_fraction)
        result = TrainResult({}, net.config, asdict(config), *split)
    else:
        result = train(pairs, model_config, config, progress)
    trained, nearest = result.model(), build_model("nearest", r=r)
    parts = split_pairs(pairs, result)
    metrics: dict[str, Any] = {"best_epoch": result.best_epoch,
                               **held_out_metrics({"": trained, "nearest_": nearest}, parts.held_out)}
    arrays = {f"w.{k}": Array(v.detach().cpu().numpy().astype(np.float32), "1")
              for k, v in trained.state_dict().items()}
    if result.val_loss:
        arrays |= {"train_loss": Array(result.train_loss_m2(), "m^2"),
                   "val_loss": Array(result.val_loss_m2(), "m^2")}
    model = LithoModel(
        model=p.model, config={"model": trained.config, "training": result.config},
        input_pitch_m=ds.input_pitch_m, output_pitch_m=ds.output_pitch_m, upsample_ratio=r,
        metrics={k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()},
        training={"train_scans": result.train_scans, "val_scans": result.val_scans,
                  "test_scans": result.test_scans,
                  "train_pairs": len(parts.train), "val_pairs": len(parts.val), "test_pairs": len(parts.test),
                  "epochs": len(result.val_loss), "loss": p.loss, "loss_units": "m^2",
                  "train_loss_last_m2": result.last_train_loss_m2,
                  "val_loss_best_m2": result.best_val_loss_m2})
    ctx.put("litho_model", (p.name or f"{ds.name}-{p.model}")[:128], model.to_metadata(), arrays,
            parents=[ds.id])
