"""Tables S2 and S3 of the supplement on a known fabrication process: train, design, cross-evaluate.

Both tables start from a "true" fabrication process (:func:`labflow.synthetic.true_litho`, or any
litho model given as the truth) and the layouts a hologram design writes: random writer levels per
design pixel, some smoothed and wrapped like an optimised phase (:func:`design_like_layouts`). The
litho models are trained on (layout, true surface) pairs through :func:`labflow.litho.train.train`
(neural, Table S1) and :func:`labflow.litho.physical.fit_physical` (the physical model of Xu et
al.), a hologram is designed through each model (:func:`labflow.design.hologram.design_hologram`),
and every design is scored under every model and the truth
(:func:`labflow.design.crosseval.cross_evaluate`).

- Table S2 (:func:`table_s2`): rows = evaluation model (conventional at the design pitch, nearest
  upsample, physical, neural, and ``true``), columns = design model (the first four).
- Table S3 (:func:`table_s3`): neural models at several r; columns = the r a design was made at,
  rows = evaluated by its own model (``same``), by the model of the standard r (``10x``) and by
  the truth at the standard r (``true``).

Lengths are metres. Pure torch/numpy: nothing here opens the store.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import torch

from labflow.design.crosseval import CrossTable, cross_evaluate
from labflow.design.forward import DesignForward, LithoStage, linear_levels, quantise
from labflow.design.hologram import check_target, design_hologram, random_heights
from labflow.errors import InputError
from labflow.litho.base import UPSAMPLE_RATIOS, LithoModel
from labflow.litho.neural import Conventional, NearestUpsample
from labflow.litho.physical import PhysicalLitho, fit_physical
from labflow.litho.train import Pair, TrainConfig, epoch_fraction, evaluate, train
from labflow.optics.materials import Material

S2_COLUMNS = ("conventional", "nearest", "physical", "neural")
"""Table S2's design models, in the paper's order (Conventional, Nearest Upsample, Xu et al., ours)."""
TRUE = "true"
"""Row name of the evaluation under the true fabrication process."""
PAPER_S2 = ((34.9, 14.9, 16.0, 12.0), (16.8, 39.2, 20.7, 14.1), (13.5, 15.0, 31.2, 17.9),
            (12.4, 12.9, 19.6, 21.9))
"""The supplement's Table S2, dB: rows and columns :data:`S2_COLUMNS` (measured, no true row)."""
PAPER_S3 = ((21.8, 21.8, 21.9, 20.9), (17.4, 20.1, 20.8, 20.9))
"""The supplement's Table S3, dB: rows same / 10×, columns r = 2, 4, 8, 10."""

Progress = Callable[[str, float], None]
M = TypeVar("M", bound=LithoModel)


@dataclass(frozen=True)
class Setup:
    """The hologram set-up both tables share.

    Parameters
    ----------
    design_pitch : float
        Writer (design) pitch, metres (the paper's conventional 2 µm grid).
    simulation_pitch : float
        Pitch of the fabricated surface and the field, metres (250 nm in the paper).
    r : int
        Upsample ratio of the litho models, litho-input pitch / simulation pitch; the litho-input
        pitch is ``r · simulation_pitch`` and must divide the design pitch.
    material : Material
        The replica's material.
    wavelength, distance : float
        Illumination wavelength and Fraunhofer distance to the hologram plane, metres.
    levels : int
        Linear writer levels from 0 to ``max_height``.
    max_height : float
        Height range, metres; 0 for one 2π height at the wavelength, ``λ / (n(λ) − 1)``.
    tile : int
        Litho inference tile side, litho-input pixels.
    """

    design_pitch: float
    simulation_pitch: float
    r: int
    material: Material
    wavelength: float
    distance: float
    levels: int = 16
    max_height: float = 0.0
    tile: int = 256
    factor: int = field(init=False)

    def __post_init__(self) -> None:
        if self.r not in UPSAMPLE_RATIOS:
            raise InputError(f"upsample ratio r = {self.r} is not one of {UPSAMPLE_RATIOS}")
        ratio = self.design_pitch / self.input_pitch
        factor = round(ratio)
        if factor < 1 or abs(factor - ratio) > 1e-6 * ratio:
            raise InputError(f"design pitch {self.design_pitch:.6g} m is not an integer multiple of the "
                             f"litho input pitch r · simulation pitch = {self.r} · "
                             f"{self.simulation_pitch:.6g} m = {self.input_pitch:.6g} m (ratio {ratio:.6g}); "
                             f"design/simulation pitch must be a multiple of r: e.g. 2 µm, 250 nm, r = 8")
        if self.levels < 2:
            raise InputError(f"a writer needs >= 2 levels; got levels = {self.levels}")
        object.__setattr__(self, "factor", factor)

    @property
    def input_pitch(self) -> float:
        """Litho-input pitch ``r · simulation_pitch``, metres."""
        return self.r * self.simulation_pitch

    def output_pitch(self, r: int | None = None) -> float:
        """Output pitch of a litho model that upsamples :attr:`input_pitch` ``r`` times, metres.

        Parameters
        ----------
        r : int, optional
            The upsample ratio; default the set-up's ``r``, whose output is the simulation grid.
        """
        return self.input_pitch / (self.r if r is None else r)

    def fits(self, input_pitch: Sequence[float], output_pitch: Sequence[float], r: int | None = None) -> bool:
        """Whether a litho model stored for ``input_pitch`` → ``output_pitch`` maps this set-up's litho
        input at ratio ``r``: both axes of each within 1e-9 (relative) of :attr:`input_pitch` and of
        :meth:`output_pitch`.

        Parameters
        ----------
        input_pitch, output_pitch : sequence of float
            The model's (dy, dx) input and output pitch, metres.
        r : int, optional
            The upsample ratio the set-up needs; default the set-up's ``r``.
        """
        if len(input_pitch) != 2 or len(output_pitch) != 2:
            return False
        want = [self.input_pitch] * 2 + [self.output_pitch(r)] * 2
        return all(math.isclose(got, w, rel_tol=1e-9) for got, w in zip([*input_pitch, *output_pitch], want))

    @property
    def height_range(self) -> float:
        """``max_height``, or one 2π height at the wavelength, metres."""
        return self.max_height or self.wavelength / (float(self.material.n(self.wavelength)) - 1)

    @property
    def level_table(self) -> torch.Tensor:
        """(levels,) linear writer depths from 0 to :attr:`height_range`, metres."""
        return linear_levels(self.levels, self.height_range / (self.levels - 1))

    def stage(self, model: LithoModel, name: str) -> LithoStage:
        """``model`` on this set-up's grids (litho input → its own output pitch)."""
        return LithoStage(model, self.input_pitch, self.output_pitch(model.scale), name)

    def forward(self, stage: LithoStage, r: int | None = None) -> DesignForward:
        """The forward model of a design through ``stage``; ``r`` (default the set-up's) is checked."""
        r = self.r if r is None else r
        if isinstance(stage.model, Conventional):  # the design grid is the simulation grid
            r, simulation = 1, self.design_pitch
        else:
            simulation = self.output_pitch(r)
        return DesignForward(stage, self.design_pitch, self.material, self.wavelength, self.distance,
                             levels=self.level_table, simulation_pitch=simulation, r=r, tile=self.tile)


@dataclass(frozen=True)
class Training:
    """How the litho models are made from the truth.

    Parameters
    ----------
    layouts : int
        Number of synthetic layouts (scans), at least 3 (training, validation).
    layout_px : int
        Side of each layout, design pixels.
    neural : dict
        Table S1 architecture: ``f0``, ``fi``, ``n_blocks`` (``r`` is added per model).
    config : TrainConfig
        Crops, optimiser, early stopping of the neural training.
    sigma : float
        Starting blur σ of the physical model, metres.
    physical_layouts : int
        Layouts the physical model is fitted to (full batch; it has a handful of parameters).
    physical_steps : int
        Adam steps of the physical fit.
    physical_lr : float
        Adam learning rate of the physical fit.
    seed : int
        Seed of the layouts.
    """

    layouts: int = 8
    layout_px: int = 24
    neural: dict[str, int] = field(default_factory=lambda: {"f0": 16, "fi": 16, "n_blocks": 2})
    config: TrainConfig = TrainConfig(crop=16, batch=8, steps_per_epoch=20, max_epochs=30, patience=10,
                                      lr=1e-2, val_fraction=0.25)
    sigma: float = 0.8e-6
    physical_layouts: int = 3
    physical_steps: int = 60
    physical_lr: float = 0.05
    seed: int = 0


@dataclass(frozen=True)
class Designing:
    """How each hologram is designed: Adam through the forward model from one random start.

    ``lr`` is in units of the height range per step; ``beta`` is B.2's energy weight.
    """

    design_px: int
    steps: int = 80
    lr: float = 0.03
    beta: float = 0.1
    seed: int = 0


@dataclass
class Trained:
    """A litho model made by :func:`train_models`, with its grids and held-out errors."""

    model: LithoModel
    input_pitch: float
    output_pitch: float
    metrics: dict[str, Any]
    training: dict[str, Any]


@dataclass
class TableResult:
    """A cross-evaluation table, the designs behind its columns and the models made for it."""

    table: CrossTable
    designs: dict[str, torch.Tensor]
    intensities: dict[str, torch.Tensor]
    models: dict[str, Trained]


# ----------------------------------------------------------------------------------------- layouts


def frame_target(n: int) -> torch.Tensor:
    """An (n, n) target: a frame with a bar across, two pixels wide at n = 16 (relative intensity 0/1).

    It fills the far field of an n-pixel design to its edges, so every spatial frequency the
    design grid can make is asked for.
    """
    if n < 8:
        raise InputError(f"the frame target needs at least 8 px a side; got target_px = {n}")
    w, lo, t = n // 8, n // 16, torch.zeros(n, n)
    hi, mid = n - lo, n // 2 - w // 2
    t[lo:hi, lo:lo + w] = t[lo:hi, hi - w:hi] = t[lo:lo + w, lo:hi] = t[hi - w:hi, lo:hi] = 1
    t[mid:mid + w, :] = 1
    return t


def design_like_layouts(n: int, design_px: int, factor: int, levels: torch.Tensor,
                        seed: int = 0) -> list[np.ndarray]:
    """Layouts like the ones a hologram design writes, on the litho-input grid.

    Even-numbered layouts are a uniformly random writer level per design pixel (the random start
    of a design, and the speckle-like phase of a hologram); odd-numbered ones are random heights
    smoothed over ~2 design pixels and wrapped into the height range (an optimised phase with its
    2π jumps). Every value is a writer level; each design pixel is ``factor`` input pixels wide.

    Parameters
    ----------
    n : int
        Number of layouts.
    design_px : int
        Side, design pixels.
    factor : int
        Litho-input pixels per design pixel.
    levels : torch.Tensor
        (L,) increasing writer depths, metres.
    seed : int
        Seed.

    Returns
    -------
    list of numpy.ndarray
        ``n`` float32 arrays of ``factor · design_px`` pixels a side, metres.
    """
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    table = levels.numpy()
    top = float(table[-1])  # the height range: one period of the wrapped phase
    out = []
    for i in range(n):
        if i % 2 == 0:
            heights = table[rng.integers(len(table), size=(design_px, design_px))]
        else:
            smooth = gaussian_filter(rng.normal(size=(design_px, design_px)), 2.0, mode="wrap")
            heights = np.mod(smooth / smooth.std() * top, top)
            heights = quantise(torch.as_tensor(heights), levels).numpy()
        out.append(np.kron(heights, np.ones((factor, factor))).astype(np.float32))
    return out


def true_pairs(truth: LithoModel, layouts: Sequence[np.ndarray]) -> list[Pair]:
    """(scan id, layout, true surface) of each layout: what an AFM of the fabricated layout shows."""
    with torch.no_grad():
        return [(f"layout{i}", x, truth(torch.as_tensor(x)[None, None])[0, 0].numpy().astype(np.float32))
                for i, x in enumerate(layouts)]


def _frozen(model: M) -> M:
    for p in model.parameters():
        p.requires_grad_(False)
    return model.eval()


def train_neural(pairs: Sequence[Pair], r: int, training: Training, input_pitch: float,
                 progress: Progress | None = None) -> Trained:
    """A Table S1 neural model at ratio ``r`` trained on ``pairs`` (early stopping on held-out layouts);
    ``progress(message, share of the epoch budget spent)`` after each epoch."""
    epochs = training.config.max_epochs

    def epoch_done(epoch: int, train_loss: float, val_loss: float) -> None:
        if progress:
            progress(f"epoch {epoch + 1} of at most {epochs}", epoch_fraction(epoch, epochs))

    result = train(pairs, {"name": "neural", **training.neural, "r": r}, training.config, epoch_done)
    model = _frozen(result.model())
    metrics = {"val_rmse_nm": result.val_rmse * 1e9, "val_psnr_db": result.val_psnr,
               "best_epoch": result.best_epoch}
    info = {"train_scans": result.train_scans, "val_scans": result.val_scans,
            "epochs": len(result.val_loss), "config": result.config}
    return Trained(model, input_pitch, input_pitch / r, metrics, info)


def fit_physical_model(pairs: Sequence[Pair], r: int, training: Training, input_pitch: float,
                       x_max: float) -> Trained:
    """The physical model (Gaussian blur, monotone curve) fitted to the first layouts of ``pairs``."""
    few = pairs[:max(1, training.physical_layouts)]
    model = PhysicalLitho(sigma=training.sigma, pitch=input_pitch, r=r, x_max=x_max)
    history = fit_physical(model, torch.as_tensor(np.stack([p[1] for p in few])[:, None]),
                           torch.as_tensor(np.stack([p[2] for p in few])[:, None]),
                           steps=training.physical_steps, lr=training.physical_lr)
    model = _frozen(model)
    rest = pairs[len(few):]
    rmse, psnr_db = evaluate(model, rest) if rest else (math.nan, math.nan)
    metrics = {"fit_rmse_nm": history.final_rmse * 1e9, "val_rmse_nm": rmse * 1e9, "val_psnr_db": psnr_db}
    return Trained(model, input_pitch, input_pitch / r, metrics,
                   {"train_scans": [p[0] for p in few], "val_scans": [p[0] for p in rest],
                    "steps": training.physical_steps})


def _within(progress: Progress | None, start: float, share: float, what: str = "") -> Progress | None:
    """``progress`` for one part of a run: the part's fraction 0..1 told as ``start .. start + share``
    of the whole, its message after ``what``."""
    if progress is None:
        return None
    say = progress
    return lambda message, fraction: say(f"{what}{message}", start + share * fraction)


# ----------------------------------------------------------------------------------------- designs


def design_each(forwards: dict[str, DesignForward], target: torch.Tensor, designing: Designing,
                max_height: float, progress: Progress | None = None) -> dict[str, torch.Tensor]:
    """One hologram (quantised heights, metres) designed through each forward model, same start."""
    start = random_heights((designing.design_px, designing.design_px), max_height, designing.seed)
    out = {}
    for i, (name, forward) in enumerate(forwards.items()):
        if progress:
            progress(f"designing through {name}", i / len(forwards))
        out[name] = design_hologram(forward, target, start, steps=designing.steps, lr=designing.lr,
                                    beta=designing.beta, max_height=max_height).heights
    return out


def _check(target: torch.Tensor, forward: DesignForward, design_px: int) -> torch.Tensor:
    target = check_target(target)
    out = forward.output_grid((design_px, design_px)).shape
    if target.shape[0] > out[0] or target.shape[1] > out[1]:
        raise InputError(f"target of {tuple(target.shape)} px is larger than the {out} px far field of a "
                         f"{design_px} px design; raise design_px or shrink the target")
    return target / target.max()


def _intensities(designs: dict[str, torch.Tensor], forward: DesignForward,
                 target: torch.Tensor) -> dict[str, torch.Tensor]:
    with torch.no_grad():
        return {k: forward.intensity(h, (target.shape[0], target.shape[1]))[0] for k, h in designs.items()}


def table_s2(setup: Setup, truth: LithoModel, target: torch.Tensor, training: Training, designing: Designing,
             *, neural: Trained | None = None, physical: Trained | None = None,
             progress: Progress | None = None) -> TableResult:
    """Table S2: four design settings, each design evaluated under each model and the truth.

    Parameters
    ----------
    setup : Setup
        Pitches, r, wavelength, material, levels.
    truth : LithoModel
        The true process at ratio ``setup.r`` from the litho-input pitch.
    target : torch.Tensor
        (h, w) target intensity, relative.
    training, designing : Training, Designing
        How the models are made and the holograms designed.
    neural, physical : Trained, optional
        Models made before (e.g. from the store) to use instead of training new ones; each must be
        for this set-up's pitches and r.
    progress : callable, optional
        ``progress(message, fraction)``.

    Returns
    -------
    TableResult
        Rows ``conventional, nearest, physical, neural, true``; columns the first four.
    """
    if truth.scale != setup.r:
        raise InputError(f"the true process has ratio {truth.scale}; this set-up has r = {setup.r}")
    conventional = setup.forward(LithoStage(Conventional(), setup.design_pitch, setup.design_pitch,
                                            "conventional"))
    target = _check(target, conventional, designing.design_px)
    designs_from = 0.0
    if neural is None or physical is None:
        if progress:
            progress("training litho models on the true process", 0.0)
        layouts = design_like_layouts(training.layouts, training.layout_px, setup.factor, setup.level_table,
                                      training.seed)
        pairs = true_pairs(truth, layouts)
        neural = neural or train_neural(pairs, setup.r, training, setup.input_pitch,
                                        _within(progress, 0.0, 0.5, "training the neural model: "))
        if physical is None and progress:
            progress("fitting the physical model", 0.5)
        physical = physical or fit_physical_model(pairs, setup.r, training, setup.input_pitch,
                                                  setup.height_range)
        designs_from = 0.6
    models = {"physical": physical, "neural": neural}
    stages = {"nearest": setup.stage(NearestUpsample(r=setup.r), "nearest")}
    stages |= {k: LithoStage(m.model, m.input_pitch, m.output_pitch, k) for k, m in models.items()}
    forwards = {"conventional": conventional} | {k: setup.forward(stages[k]) for k in S2_COLUMNS[1:]}
    designs = design_each(forwards, target, designing, setup.height_range,
                          _within(progress, designs_from, 1.0 - designs_from))
    true_forward = setup.forward(setup.stage(truth, TRUE))
    table = cross_evaluate(designs, forwards | {TRUE: true_forward}, target)
    return TableResult(table, designs, _intensities(designs, true_forward, target), models)


def table_s3(setup: Setup, truth: Callable[[int], LithoModel], target: torch.Tensor, ratios: Sequence[int],
             standard: int, training: Training, designing: Designing, *,
             neural: dict[int, Trained] | None = None, progress: Progress | None = None) -> TableResult:
    """Table S3: neural models at each r of ``ratios``; each design scored at its own r and the standard.

    Parameters
    ----------
    setup : Setup
        Pitches and optics; its ``simulation_pitch · r`` fixes the litho-input pitch of every model
        (the simulation pitch of the model at ratio q is ``input_pitch / q``).
    truth : callable
        ``truth(q)``: the true process sampled at ratio q (one process on every grid).
    target : torch.Tensor
        (h, w) target intensity.
    ratios : sequence of int
        The r of the models trained (the paper's 2, 4, 8, 10); ``standard`` among them.
    standard : int
        The r every design is also evaluated at (the paper's 10×), by its model and by the truth.
    training, designing : Training, Designing
        How the models are made and the holograms designed.
    neural : dict of int to Trained, optional
        Models made before, by r, used instead of training those.
    progress : callable, optional
        ``progress(message, fraction)``.

    Returns
    -------
    TableResult
        Columns ``"<q>x"`` for q in ``ratios``; rows ``same``, ``"<standard>x"`` and ``true``.
    """
    ratios = list(dict.fromkeys(ratios))
    if standard not in ratios or any(q not in UPSAMPLE_RATIOS for q in ratios):
        raise InputError(f"Table S3 needs ratios from {UPSAMPLE_RATIOS} that include the standard "
                         f"{standard}; got {ratios}")
    base = setup.forward(setup.stage(NearestUpsample(r=setup.r), "nearest"))
    target = _check(target, base, designing.design_px)
    models = dict(neural or {})
    layouts = None
    share = 0.5 / len(ratios)                 # of the run, each model's training; the designs the rest
    for i, q in enumerate(ratios):
        if q in models:
            continue
        if progress:
            progress(f"training the r = {q} neural model on the true process", i * share)
        if layouts is None:
            layouts = design_like_layouts(training.layouts, training.layout_px, setup.factor,
                                          setup.level_table, training.seed)
        models[q] = train_neural(true_pairs(truth(q), layouts), q, training, setup.input_pitch,
                                 _within(progress, i * share, share, f"training the r = {q} neural model: "))
    forwards = {q: setup.forward(LithoStage(models[q].model, models[q].input_pitch, models[q].output_pitch,
                                            f"neural-r{q}"), r=q) for q in ratios}
    designs = design_each({f"{q}x": forwards[q] for q in ratios}, target, designing, setup.height_range,
                          _within(progress, 0.5, 0.5))
    true_forward = setup.forward(setup.stage(truth(standard), TRUE), r=standard)
    rows: list[list[float]] = [[], [], []]
    for q in ratios:
        heights = {f"{q}x": designs[f"{q}x"]}
        for row, forward in zip(rows, (forwards[q], forwards[standard], true_forward)):
            row.append(cross_evaluate(heights, {"": forward}, target).psnr_db[0][0])
    table = CrossTable(["same", f"{standard}x", TRUE], [f"{q}x" for q in ratios], rows)
    return TableResult(table, designs, _intensities(designs, true_forward, target),
                       {f"neural-r{q}": models[q] for q in ratios})
