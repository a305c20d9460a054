"""Checkpoint records of the Adam designs (``design.hologram``, ``design.imaging``): store and resume.

A checkpoint is a ``design`` record named ``<name>.checkpoint`` holding the heights, Adam's two
moments and the loss history so far (and PSNR where the design tracks it), with the step and the
settings it was made with as its :attr:`~labflow.records.Design.checkpoint`. It is stored at once,
outside the run's all-or-nothing outputs, so that a design stopped by a non-finite loss, a crash or
Ctrl-C resumes from its last checkpoint; a resume must use the same settings except those a design
lists as free.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import CheckpointState, Design
from labflow.store import Array, Record

if TYPE_CHECKING:
    from labflow.design.adam import Checkpoint


def resume_settings(ctx: RunContext, params: Any, free: tuple[str, ...], litho: str, **extra: Any
                    ) -> dict[str, Any]:
    """The settings a design's checkpoints are made and resumed under, as a checkpoint reads them back
    (through JSON): its parameters but ``free`` (those a resume may change), then ``extra``, then the
    litho model by record id (``"conventional"`` where ``litho`` is empty)."""
    import json

    from labflow.recipes._runtime.params import as_config

    settings = {k: v for k, v in as_config(params).items() if k not in free} | extra
    return json.loads(json.dumps(settings | {"litho": ctx.store.resolve(litho) if litho else "conventional"}))


def checkpoint_name(base: str) -> str:
    """The record name of a design's checkpoints (a design name is cut to fit the name limit)."""
    return f"{base[:117]}.checkpoint"


def save_checkpoint(ctx: RunContext, base: str, meta: dict[str, Any], steps: int, config: dict[str, Any],
                    ckpt: Checkpoint, pitch: tuple[float, float]) -> Record:
    """Store ``ckpt`` of the design ``base`` (``steps`` in all, made with ``config``) at once."""
    import numpy as np

    arrays = {"height": Array(ckpt.heights.numpy().astype(np.float32), "m", pitch=pitch),
              "adam_exp_avg": Array(ckpt.exp_avg.numpy().astype(np.float32), "1"),
              "adam_exp_avg_sq": Array(ckpt.exp_avg_sq.numpy().astype(np.float32), "1"),
              "loss": Array(np.asarray(ckpt.losses, np.float64), "1")}
    if ckpt.psnr_db:
        arrays["psnr_db"] = Array(np.asarray(ckpt.psnr_db, np.float64), "dB")
    state = CheckpointState(ckpt.step, steps, config)
    design = replace(Design.from_metadata(meta), checkpoint=state)
    return ctx.store.put("design", checkpoint_name(base), design.to_metadata(), arrays,
                         parents=list(ctx.inputs))


def load_checkpoint(ctx: RunContext, resume: str, base: str, steps: int,
                    config: dict[str, Any], rows: slice | None = None) -> Checkpoint:
    """The checkpoint ``resume`` names (``"latest"``: the newest of ``base``), checked against ``config``.

    ``rows``: only these rows of the heights and moments (a rank's shard of a sharded design, whose
    ``config`` holds its number of ranks); default all.

    Raises
    ------
    InputError
        If the record is a finished design, was made with other settings or another number of ranks,
        or is past ``steps``.
    """
    import torch

    from labflow.design.adam import Checkpoint

    rec = ctx.input(f"design:{checkpoint_name(base)}@latest" if resume == "latest" else resume, "design")
    saved = Design.from_record(rec).checkpoint
    if not saved:
        raise InputError(f"{rec.ref} is a finished design, not a checkpoint; resume from a '.checkpoint' "
                         f"record")
    made, now = saved.config.get("ranks", 1), config.get("ranks", 1)
    if made != now:
        raise InputError(f"{rec.ref} holds the shards of {made} rank(s); this run has {now}: resume it with "
                         f"--ranks {made} (the same number of ranks); nothing was changed")
    differ = sorted(k for k in set(saved.config) | set(config) if saved.config.get(k) != config.get(k))
    if differ:
        raise InputError(f"{rec.ref} was made with other settings ({', '.join(differ)}: "
                         + "; ".join(f"{k} {saved.config.get(k)!r} vs now {config.get(k)!r}"
                                     for k in differ)
                         + "); resume with the same parameters")
    if saved.step > steps:
        raise InputError(f"{rec.ref} is at step {saved.step}, beyond steps = {steps}")

    def read(name: str) -> torch.Tensor:
        if rows is None or name in ("loss", "psnr_db"):
            return torch.as_tensor(rec.read(name))
        return torch.as_tensor(rec.region(name, (rows, slice(None))))

    psnr = read("psnr_db").tolist() if "psnr_db" in rec.arrays else []
    return Checkpoint(saved.step, read("height").float(), read("adam_exp_avg"), read("adam_exp_avg_sq"),
                      read("loss").tolist(), psnr)
