"""Hologram pages' figures: the target beside the far fields its designs make, and the designs' heights.

A far field is shown as B.2 judges it: scaled by its optimal α onto the target (peak 1), so every panel
shares the target's colour scale; the fraction of the incident power each design puts in the target's
window is stated beside it, since the α-scaling hides a dim far field.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from labflow.report.figures import HEIGHT_NM, Quantity, fields_figure

TARGET_SCALE = Quantity("intensity", "target peak = 1")
CLIP = 2.0
"""The top of the far fields' shared colour scale, in target peaks: a far field brighter than that
somewhere (a zero-order spike) is clipped there, and its panel says by how much."""


def far_field_pitch(design_shape: tuple[int, int], design_pitch_m: float, wavelength_m: float,
                    distance_m: float) -> tuple[float, float]:
    """Pixel pitch (dy, dx) of a design's Fraunhofer far field, ``λ z / (N d)``, metres."""
    from labflow.optics.grid import Grid
    from labflow.optics.propagation import fresnel_output_grid

    grid = Grid.centered(design_shape, (design_pitch_m, design_pitch_m))
    pitch = fresnel_output_grid(grid, wavelength_m, distance_m).pitch
    return float(pitch[0]), float(pitch[1])


def on_target_scale(intensity: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``intensity`` times B.2's optimal α onto ``target`` scaled to peak 1 (what the PSNR compares)."""
    import torch

    from labflow.design.losses import optimal_scale

    t = torch.as_tensor(np.asarray(target, np.float64) / float(np.max(target)))
    i = torch.as_tensor(np.asarray(intensity, np.float64))
    return (optimal_scale(i, t)[..., None, None] * i).numpy()


def window_power(intensity: np.ndarray) -> float:
    """The fraction of the incident power that lands in the window: the mean of an intensity stored
    relative to the incident power (:meth:`labflow.design.forward.DesignForward.intensity`)."""
    return float(np.mean(intensity))


def clipped_peaks(target: np.ndarray, intensities: Mapping[str, np.ndarray]) -> dict[str, str]:
    """Each far field whose peak on the target's scale (:func:`on_target_scale`) passes :data:`CLIP`,
    with a sentence saying by how much, and where it is the centre pixel, that it is the zero order."""
    out = {}
    for name, image in intensities.items():
        scaled = on_target_scale(image, target)
        peak = float(scaled.max())
        if peak > CLIP:
            row, col = np.unravel_index(int(np.argmax(scaled)), scaled.shape)
            centre = (row, col) == (scaled.shape[0] // 2, scaled.shape[1] // 2)
            zero = ("; the peak is the centre pixel, the zero order: light the fabricated relief leaves "
                    "undiffracted, which the PSNR counts as error") if centre else ""
            out[name] = (f"{name}: its far field peaks at {peak:.3g}× the target's peak and is clipped at"
                         f" the top of the scale{zero}.")
    return out


def reconstructions_figure(target: np.ndarray, intensities: Mapping[str, np.ndarray],
                           pitch_m: tuple[float, float], gamma: float = 0.5):
    """The target (peak 1) and, beside it, each far field on the target's scale (α of B.2).

    Parameters
    ----------
    target : numpy.ndarray
        (h, w) target intensity, any scale.
    intensities : mapping of str to numpy.ndarray
        Panel title → (h, w) far-field intensity in the target's window, relative to the incident power.
    pitch_m : (float, float)
        Far-field pixel pitch (:func:`far_field_pitch`), metres.
    gamma : float
        Colour ∝ value ** gamma on the shared scale from 0 to the largest value shown, at most
        :data:`CLIP`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    shown = {"target": np.asarray(target, np.float64) / float(np.max(target))}
    for name, image in intensities.items():
        scaled = on_target_scale(image, target)
        peak = float(scaled.max())
        clipped = f"\npeak {peak:.3g}× the target's, clipped" if peak > CLIP else ""
        shown[f"{name}\n{window_power(image):.1%} of the light in the window{clipped}"] = scaled
    return fields_figure(shown, pitch_m, TARGET_SCALE, gamma=gamma, cmap="magma", centred=True, low=0.0,
                         high=max(min(float(np.max(v)), CLIP) for v in shown.values()), panel_in=(2.7, 2.7))


def heights_figure(heights: Mapping[str, np.ndarray], pitch_m: float):
    """Design heights (metres) side by side on one colour scale in nm, from 0."""
    return fields_figure(dict(heights), (pitch_m, pitch_m), HEIGHT_NM, low=0.0, panel_in=(2.7, 2.7))
