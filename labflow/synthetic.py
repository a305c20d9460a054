"""Synthetic lab data with known ground truth: a "fabricated" master and its "AFM scan".

Used by ``labflow demo`` and by tests, where the truth must be known to check what labflow
recovers. The fabrication model is the textbook one: the dose of each gray level is blurred by a
Gaussian proximity kernel, then a contrast curve with a dead zone, a power law and saturation turns
dose into removed depth. The AFM samples the surface on its own, slightly rotated, scaled and
shifted grid, adds a tilt plane, line offsets and white noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ContrastTruth:
    """A known contrast curve: depth = max_depth · clip((dose − dead) / (sat − dead), 0, 1) ** gamma.

    ``dose`` is the gray level over L − 1 (0..1); depths in metres.
    """

    dead_zone: float = 0.08
    saturation: float = 0.92
    max_depth_m: float = 1.2e-6
    gamma: float = 1.4

    def depth(self, dose: np.ndarray) -> np.ndarray:
        """Removed depth (m) for relative dose(s) 0..1."""
        t = np.clip((np.asarray(dose, float) - self.dead_zone) / (self.saturation - self.dead_zone), 0, 1)
        return self.max_depth_m * t**self.gamma


def fabricate(gray: np.ndarray, levels: int, pitch_m: float, blur_sigma_m: float,
              curve: ContrastTruth) -> np.ndarray:
    """Depth (m) written into the resist master by a layout of gray levels.

    Parameters
    ----------
    gray
        Gray levels 0..levels−1 on the writer grid.
    levels
        Number of gray levels L.
    pitch_m
        Writer pixel pitch, metres.
    blur_sigma_m
        Standard deviation of the Gaussian dose blur (proximity effect), metres.
    curve
        The contrast curve dose → depth.
    """
    from scipy.ndimage import gaussian_filter

    dose = gaussian_filter(np.asarray(gray, float) / (levels - 1), blur_sigma_m / pitch_m, mode="constant")
    return curve.depth(dose)


def fabrication_litho(curve: ContrastTruth, blur_sigma_m: float, pitch_m: float, r: int):
    """:func:`fabricate` as a :class:`~labflow.litho.base.LithoModel`: the truth a design is judged by.

    Layout depths (metres) at ``pitch_m`` in, the depth written on the ``pitch_m / r`` grid out:
    the layout is nearest-upsampled, its relative dose ``depth / curve.max_depth_m`` (a layout of
    ``curve.max_depth_m / (L − 1)`` per gray level) blurred by the Gaussian of ``blur_sigma_m``
    with nothing written outside, and turned into depth by ``curve``; the same numbers as
    :func:`fabricate` on the upsampled gray levels (no gradients).
    """
    import torch
    import torch.nn.functional as F

    from labflow.litho.base import LithoModel, upsample_nearest

    sigma = blur_sigma_m / (pitch_m / r)  # fine pixels
    radius = int(4.0 * sigma + 0.5)  # scipy.ndimage.gaussian_filter's kernel (truncate = 4)

    class FabricationTruth(LithoModel):
        name = "synthetic-fabrication"
        scale = r

        def predict(self, x: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                k = torch.arange(-radius, radius + 1, dtype=x.dtype, device=x.device)
                k = torch.exp(-0.5 * (k / sigma) ** 2)
                k = k / k.sum()
                dose = upsample_nearest(x, r) / curve.max_depth_m
                dose = F.conv2d(F.conv2d(dose, k.view(1, 1, -1, 1), padding=(radius, 0)),
                                k.view(1, 1, 1, -1), padding=(0, radius))
                t = ((dose - curve.dead_zone) / (curve.saturation - curve.dead_zone)).clamp(0, 1)
                return curve.max_depth_m * t**curve.gamma

        @property
        def receptive_field(self) -> int:
            return 2 * -(-radius // r) + 1

        @property
        def config(self) -> dict:
            return {"name": self.name, "r": r, "pitch_m": pitch_m, "blur_sigma_m": blur_sigma_m}

    return FabricationTruth().eval()


def afm_scan(surface: np.ndarray, surface_pitch_m: float, shape: tuple[int, int], scan_pitch_m: float,
             *, centre_px: tuple[float, float], angle_deg: float = 0.0, tilt: tuple[float, float] = (0, 0),
             line_offset_m: float = 0.0, noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    """Heights (m) an AFM records on its own grid over ``surface`` (heights, m).

    Parameters
    ----------
    surface, surface_pitch_m
        The true surface and its pixel pitch, metres.
    shape, scan_pitch_m
        Scan size (rows, columns) and the scan's true pixel pitch, metres.
    centre_px
        Where the scan's centre falls on the surface, (x, y) in surface pixels.
    angle_deg
        Rotation of the scan axes against the surface axes, degrees.
    tilt
        Plane added, (dz/dx, dz/dy) in metres per scan pixel.
    line_offset_m, noise_m
        Standard deviation of a random offset per scan line and of white noise, metres.
    seed
        Seed of the random offsets and noise.
    """
    import cv2

    k = scan_pitch_m / surface_pitch_m
    a = np.deg2rad(angle_deg)
    rot = k * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    centre_scan = np.array([(shape[1] - 1) / 2, (shape[0] - 1) / 2])
    to_surface = np.c_[rot, np.asarray(centre_px) - rot @ centre_scan]  # scan px -> surface px
    z = cv2.warpAffine(np.asarray(surface, np.float64), to_surface, (shape[1], shape[0]),
                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT)
    rng = np.random.default_rng(seed)
    yy, xx = np.indices(shape)
    z = z + tilt[0] * xx + tilt[1] * yy
    z = z + rng.normal(0, line_offset_m, (shape[0], 1)) + rng.normal(0, noise_m, shape)
    return z


def true_litho(r: int = 4, pitch_m: float = 1e-6, max_depth_m: float = 1.2e-6):
    """A known "true" fabrication process the physical litho model cannot express (Table S2 tests).

    Layout depths (metres) at ``pitch_m`` in, depths on the ``pitch_m / r`` grid out, as a
    :class:`~labflow.litho.base.LithoModel` (no gradients). On the fine grid: the relative dose
    ``d = depth / max_depth`` is blurred by a 0.5 µm Gaussian and sharpened by development loading
    (plus the difference from a 0.8 µm blur: a negative proximity ring), a smoothstep contrast curve
    with a dead zone (0.08) and saturation (0.92) turns it into depth, and steep dose gradients erode
    an extra 15 % of ``max_depth`` (``0.15 tanh(|∇a| / (0.02 per 250 nm))``). A single Gaussian
    and a monotone curve (:class:`~labflow.litho.physical.PhysicalLitho`) fit it only roughly.

    Every length of the process is in metres (blur widths, the gradient per metre), so models of
    different ``r`` sample one continuous process, each on its own grid (Table S3).
    """
    import torch

    from labflow.litho.base import LithoModel, upsample_nearest
    from labflow.litho.physical import GaussianBlur

    class TrueLitho(LithoModel):
        name = "synthetic-truth"

        def __init__(self) -> None:
            super().__init__()
            self.scale, fine = r, pitch_m / r
            self.near, self.far = GaussianBlur(0.5e-6, fine), GaussianBlur(0.8e-6, fine, truncate=3.0)

        def predict(self, x: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                d = upsample_nearest(x, self.scale) / max_depth_m
                a = self.near(d)
                a = a + (a - self.far(d))
                t = ((a - 0.08) / 0.84).clamp(0, 1)
                gy = torch.nn.functional.pad(a.diff(dim=-2), (0, 0, 0, 1), mode="replicate")
                gx = torch.nn.functional.pad(a.diff(dim=-1), (0, 1, 0, 0), mode="replicate")
                erosion = 0.15 * torch.tanh((gy**2 + gx**2).sqrt() / (0.02 * pitch_m / r / 250e-9))
                return max_depth_m * (t * t * (3 - 2 * t) - erosion)

        @property
        def receptive_field(self) -> int:
            return 2 * -(-max(self.far.radii) // self.scale) + 1

        @property
        def config(self) -> dict:
            return {"name": self.name, "r": r, "pitch_m": pitch_m, "max_depth_m": max_depth_m}

    return TrueLitho().eval()
