"""Training a litho model on (layout, AFM) pairs: random crops, a split by scan, early stopping."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from labflow.errors import InputError
from labflow.litho.base import LithoModel
from labflow.litho.registry import build_model
from labflow.litho.train_config import TrainConfig

Pair = tuple[str, np.ndarray, np.ndarray]
"""(scan id, layout heights (H, W) in metres, AFM heights (s·H, s·W) in metres)."""

Progress = Callable[[int, float, float], None]
"""Called after each epoch with (epoch, training loss, validation loss)."""


def epoch_fraction(epoch: int, max_epochs: int) -> float:
    """The share of the epoch budget ``max_epochs`` spent once epoch ``epoch`` (counted from 0) ends."""
    return (epoch + 1) / max_epochs


def epoch_line(epoch: int, train_loss: float, val_loss: float, unit: float) -> str:
    """The progress line of epoch ``epoch`` (counted from 0), its losses shown in µm².

    ``train_loss`` and ``val_loss`` are in ``unit``² (what :func:`train` reports), ``unit`` in m.
    """
    um2 = (unit / 1e-6) ** 2
    return f"epoch {epoch + 1}: loss {train_loss * um2:.4g}, validation {val_loss * um2:.4g} µm²"


def check_pair_stacks(inputs_shape: tuple[int, ...], targets_shape: tuple[int, ...], n_pairs: int, r: int,
                      where: str) -> None:
    """Check a dataset's stacks of pairs: inputs (N, H, W), targets (N, r·H, r·W), ``n_pairs`` = N.

    Parameters
    ----------
    inputs_shape, targets_shape
        Shapes of the layout-height and AFM-height stacks, samples.
    n_pairs
        Number of entries describing the pairs.
    r
        Output samples per input sample along each axis.
    where
        The dataset, as the message names it.

    Raises
    ------
    InputError
        When the three disagree.
    """
    agree = len(inputs_shape) == 3 and n_pairs == inputs_shape[0] and tuple(targets_shape) == (
        inputs_shape[0], r * inputs_shape[1], r * inputs_shape[2])
    if not agree:
        raise InputError(f"{where}: inputs {inputs_shape}, targets {targets_shape} and {n_pairs} pairs "
                         f"must be (N, H, W), (N, {r}·H, {r}·W) and N (r = {r} from the pitches)")


@dataclass
class TrainResult:
    """A trained model's weights, how it was trained, and how well it does on held-out scans.

    Attributes
    ----------
    state_dict : dict
        Weights at the epoch of lowest validation loss.
    model_config : dict
        ``build_model(**model_config)`` rebuilds the architecture.
    config : dict
        The :class:`TrainConfig` used, as a dict.
    train_scans, val_scans, test_scans : list of str
        The split: fitted, early stopping, reported (empty when ``test_fraction`` is 0).
    train_loss, val_loss : list of float
        Loss per epoch (in ``unit``²).
    best_epoch : int
        Epoch whose weights were kept.
    val_rmse : float
        Root-mean-square error over all validation pixels, metres.
    val_psnr : float
        10·log10(range² / MSE), dB, range = max − min of the validation AFM heights.
    test_rmse, test_psnr : float
        The same on the test scans (NaN without a test set): the unbiased figures.
    """

    state_dict: dict[str, torch.Tensor]
    model_config: dict[str, Any]
    config: dict[str, Any]
    train_scans: list[str]
    val_scans: list[str]
    test_scans: list[str] = field(default_factory=list)
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    best_epoch: int = 0
    val_rmse: float = math.nan
    val_psnr: float = math.nan
    test_rmse: float = math.nan
    test_psnr: float = math.nan

    @property
    def val_rmse_nm(self) -> float:
        """Validation RMSE, nanometres."""
        return self.val_rmse * 1e9

    def model(self) -> LithoModel:
        """The trained model, rebuilt and loaded."""
        model = build_model(**self.model_config)
        model.load_state_dict(self.state_dict)
        return model

    @property
    def loss_unit_m2(self) -> float:
        """What one unit of :attr:`train_loss` and :attr:`val_loss` is, m²: the config's ``unit`` squared
        (residuals are divided by ``unit`` before the loss)."""
        return self.config["unit"] ** 2

    def train_loss_m2(self) -> np.ndarray:
        """Training loss of each epoch, m² (float64)."""
        return np.array(self.train_loss) * self.loss_unit_m2

    def val_loss_m2(self) -> np.ndarray:
        """Validation loss of each epoch, m² (float64)."""
        return np.array(self.val_loss) * self.loss_unit_m2

    @property
    def last_train_loss_m2(self) -> float | None:
        """Training loss of the last epoch, m²; ``None`` when no epoch ran (a fixed model)."""
        return self.train_loss[-1] * self.loss_unit_m2 if self.train_loss else None

    @property
    def best_val_loss_m2(self) -> float | None:
        """Lowest validation loss over the epochs (the kept weights'), m²; ``None`` when no epoch ran."""
        return min(self.val_loss) * self.loss_unit_m2 if self.val_loss else None


@dataclass(frozen=True)
class SplitPairs:
    """The pairs of each part of a split by scan.

    Attributes
    ----------
    train, val, test : list of Pair
        The pairs of the training, validation and test scans, in the order given.
    """

    train: list[Pair]
    val: list[Pair]
    test: list[Pair]

    @property
    def held_out(self) -> dict[str, list[Pair]]:
        """``{"val": ..., "test": ...}``: the parts no training step saw."""
        return {"val": self.val, "test": self.test}


def split_pairs(pairs: Sequence[Pair], result: TrainResult) -> SplitPairs:
    """The pairs whose scan lies in each part of ``result``'s split (:func:`split_by_scan`)."""
    train, val, test = ([q for q in pairs if q[0] in scans]
                        for scans in (set(result.train_scans), set(result.val_scans), set(result.test_scans)))
    return SplitPairs(train, val, test)


def split_by_scan(
    scans: Sequence[str], val_fraction: float, seed: int, test_fraction: float = 0.0
) -> tuple[list[str], list[str], list[str]]:
    """Split distinct scan ids into training, validation and test sets.

    Parameters
    ----------
    scans : sequence of str
        Scan id of each pair (repeats allowed).
    val_fraction : float
        Fraction of distinct scans to validate on (at least one).
    seed : int
        Seed of the shuffle.
    test_fraction : float
        Fraction of distinct scans to test on (at least one when > 0); at least one scan is left
        to train on. With 0 the validation set is the same as a two-way split's of the same seed.

    Returns
    -------
    (list of str, list of str, list of str)
        Sorted training, validation and test scan ids.
    """
    unique = sorted(set(scans))
    n_test = max(1, round(test_fraction * len(unique))) if test_fraction > 0 else 0
    if len(unique) < 2 + n_test:
        hint = "; with fewer scans set test_fraction = 0 (no test set)" if n_test else ""
        raise InputError(f"a split by scan into training, validation{' and test' if n_test else ''} needs "
                         f"at least {2 + n_test} distinct scans; got {len(unique)} ({unique}){hint}")
    n_val = min(len(unique) - 1 - n_test, max(1, round(val_fraction * len(unique))))
    order = [unique[i] for i in np.random.default_rng(seed).permutation(len(unique))]
    val, test = sorted(order[:n_val]), sorted(order[n_val : n_val + n_test])
    return sorted(set(unique) - set(val) - set(test)), val, test


def _tensor(a: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, np.float32))[None, None]


def _check_pairs(pairs: Sequence[Pair], scale: int, crop: int) -> None:
    for scan, layout, afm in pairs:
        want = (scale * layout.shape[0], scale * layout.shape[1])
        if layout.ndim != 2 or afm.shape != want or min(layout.shape) < crop:
            raise InputError(
                f"pair of scan {scan!r}: layout {layout.shape} and AFM {afm.shape} must be 2-D with AFM = "
                f"{scale}× layout = {want} and layout sides >= crop {crop} px"
            )
        bad = int(np.count_nonzero(~np.isfinite(afm))) + int(np.count_nonzero(~np.isfinite(layout)))
        if bad:
            raise InputError(
                f"pair of scan {scan!r}: {bad} NaN or infinite heights in the layout or AFM; cut pairs only "
                f"where the scan is valid (dataset.build does) or fill the gaps first"
            )


def _symmetry(
    a: np.ndarray, b: np.ndarray, augment: str, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The same random mirror (and, for "dihedral", transpose) of a layout crop and its AFM crop."""
    if augment == "none":
        return a, b
    flip_y, flip_x, swap = rng.integers(2, size=3)
    if flip_y:
        a, b = a[::-1], b[::-1]
    if flip_x:
        a, b = a[:, ::-1], b[:, ::-1]
    return (a.T, b.T) if augment == "dihedral" and swap else (a, b)


def _loss(pred: torch.Tensor, target: torch.Tensor, cfg: TrainConfig) -> torch.Tensor:
    residual = (pred - target) / cfg.unit
    if cfg.piston_free:
        residual = residual - residual.mean(dim=(-2, -1), keepdim=True)
    if cfg.loss == "huber":
        return F.huber_loss(residual, torch.zeros_like(residual), delta=cfg.huber_delta / cfg.unit)
    return residual.square().mean()


def _residuals(model: LithoModel, pairs: Sequence[Pair]):
    """Prediction − AFM (float64 tensor, metres) of each whole pair, with the pair's AFM array."""
    with torch.no_grad():
        for _, layout, afm in pairs:
            yield model(_tensor(layout)).double() - _tensor(afm).double(), afm


def mean_residual(model: LithoModel, pairs: Sequence[Pair]) -> float:
    """Mean of prediction − AFM over all pixels of whole pairs, metres."""
    total, count = 0.0, 0
    for residual, _ in _residuals(model, pairs):
        total += float(residual.sum())
        count += residual.numel()
    return total / count


def evaluate(model: LithoModel, pairs: Sequence[Pair]) -> tuple[float, float]:
    """RMSE (metres) and PSNR (dB, peak = range of the AFM heights) of a model on whole pairs."""
    squared, count, lo, hi = 0.0, 0, math.inf, -math.inf
    for residual, afm in _residuals(model, pairs):
        squared += float(residual.square().sum())
        count += residual.numel()
        lo, hi = min(lo, float(afm.min())), max(hi, float(afm.max()))
    mse = squared / count
    return math.sqrt(mse), 10 * math.log10((hi - lo) ** 2 / mse)


def piston_free_rmse(model: LithoModel, pairs: Sequence[Pair]) -> float:
    """RMSE (metres) after removing each pair's mean residual: the shape error alone.

    An AFM height map has no absolute zero (each scan is levelled and offset on its own), so a
    constant offset per tile says nothing about the litho model; this metric ignores it.
    """
    squared, count = 0.0, 0
    for residual, _ in _residuals(model, pairs):
        squared += float((residual - residual.mean()).square().sum())
        count += residual.numel()
    return math.sqrt(squared / count)


def held_out_metrics(models: Mapping[str, LithoModel],
                     parts: Mapping[str, Sequence[Pair]]) -> dict[str, float]:
    """Each model's errors on the whole pairs of each part.

    Parameters
    ----------
    models
        ``{key prefix: model}`` (e.g. ``{"": trained, "nearest_": nearest}``).
    parts
        ``{part name: pairs}`` (e.g. :attr:`SplitPairs.held_out`).

    Returns
    -------
    dict
        ``<prefix><part>_rmse_nm`` (RMSE, nm), ``<prefix><part>_psnr_db`` (PSNR, dB, as
        :func:`evaluate`) and ``<prefix><part>_rmse_piston_free_nm`` (:func:`piston_free_rmse`, nm), by
        part then model; NaN for a part without pairs.
    """
    metrics: dict[str, float] = {}
    for part, part_pairs in parts.items():
        for prefix, net in models.items():
            rmse, psnr = evaluate(net, part_pairs) if part_pairs else (math.nan, math.nan)
            metrics |= {f"{prefix}{part}_rmse_nm": rmse * 1e9, f"{prefix}{part}_psnr_db": psnr,
                        f"{prefix}{part}_rmse_piston_free_nm":
                            piston_free_rmse(net, part_pairs) * 1e9 if part_pairs else math.nan}
    return metrics


def _mean_loss(model: LithoModel, pairs: Sequence[Pair], cfg: TrainConfig) -> float:
    with torch.no_grad():
        return float(np.mean([_loss(model(_tensor(x)), _tensor(y), cfg).item() for _, x, y in pairs]))


def train(
    pairs: Sequence[Pair],
    model: dict[str, Any] | LithoModel,
    config: TrainConfig | None = None,
    progress: Progress | None = None,
) -> TrainResult:
    """Train a litho model on (scan id, layout, AFM) pairs, early-stopping and testing on held-out scans.

    Parameters
    ----------
    pairs : sequence of (str, numpy.ndarray, numpy.ndarray)
        Scan id, layout heights (H, W) and registered AFM heights (s·H, s·W), metres.
    model : dict or LithoModel
        A registry config (built after seeding, so the initialisation is reproducible) or a model
        to train in place.
    config : TrainConfig, optional
        Crops, optimiser, loss, early stopping and seed; ``TrainConfig()`` if omitted.
    progress : callable, optional
        ``progress(epoch, train_loss, val_loss)`` after each epoch.

    Returns
    -------
    TrainResult
        Deterministic on CPU for a given seed.
    """
    config = config or TrainConfig()
    torch.manual_seed(config.seed)
    net = build_model(**model) if isinstance(model, dict) else model
    _check_pairs(pairs, net.scale, config.crop)
    split = split_by_scan([p[0] for p in pairs], config.val_fraction, config.seed, config.test_fraction)
    train_pairs, val_pairs, test_pairs = ([p for p in pairs if p[0] in part] for part in split)
    rng = np.random.default_rng(config.seed)
    optimiser = torch.optim.Adam(net.parameters(), lr=config.lr)
    result = TrainResult(copy.deepcopy(net.state_dict()), net.config, asdict(config), *split)
    best, c, s = math.inf, config.crop, net.scale
    for epoch in range(config.max_epochs):
        net.train()
        losses = []
        for _ in range(config.steps_per_epoch):
            xs, ys = [], []
            for i in rng.integers(len(train_pairs), size=config.batch):
                _, layout, afm = train_pairs[i]
                y0, x0 = (int(rng.integers(n - c + 1)) for n in layout.shape)
                x, y = _symmetry(layout[y0 : y0 + c, x0 : x0 + c],
                                 afm[s * y0 : s * (y0 + c), s * x0 : s * (x0 + c)], config.augment, rng)
                xs.append(x)
                ys.append(y)
            optimiser.zero_grad()
            loss = _loss(
                net(torch.as_tensor(np.stack(xs)[:, None], dtype=torch.float32)),
                torch.as_tensor(np.stack(ys)[:, None], dtype=torch.float32),
                config,
            )
            loss.backward()
            optimiser.step()
            losses.append(loss.item())
        net.eval()
        val = _mean_loss(net, val_pairs, config)
        result.train_loss.append(float(np.mean(losses)))
        result.val_loss.append(val)
        if progress:
            progress(epoch, result.train_loss[-1], val)
        if val < best:
            best, result.best_epoch, result.state_dict = val, epoch, copy.deepcopy(net.state_dict())
        elif epoch - result.best_epoch >= config.patience:
            break
    net.load_state_dict(result.state_dict)
    if config.piston_free:
        net.shift_heights(-mean_residual(net, train_pairs))
        result.state_dict = copy.deepcopy(net.state_dict())
    result.val_rmse, result.val_psnr = evaluate(net, val_pairs)
    if test_pairs:
        result.test_rmse, result.test_psnr = evaluate(net, test_pairs)
    return result
