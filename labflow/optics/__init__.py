"""Optics core: grids, dispersion, thin-element phase, propagation, sampling checks and tiling.

Pure numpy/torch: no file I/O, no store. SI units throughout (metres, radians).
"""

from labflow.io.index_csv import parse_index_csv
from labflow.optics.dispersion_fit import DispersionFit, fit_cauchy, fit_sellmeier
from labflow.optics.grid import Grid, integer_ratio, resample
from labflow.optics.materials import (
    AZ_4562,
    FUSED_SILICA,
    ORMOCOMP,
    SODA_LIME,
    Cauchy,
    Sellmeier,
    get_material,
    material_names,
    register_material,
)
from labflow.optics.propagation import (
    TRANSFER_CACHE,
    TransferCache,
    angular_spectrum,
    focal_plane,
    fraunhofer,
    fresnel_output_grid,
    fresnel_single_fft,
    fresnel_transfer,
)
from labflow.optics.sampling import (
    SamplingWarning,
    asm_band_limit,
    asm_critical_distance,
    check_band_limit_loss,
    check_output_window,
    check_padding,
    check_phase_gradient,
    check_single_fft_sampling,
    check_transfer_sampling,
    fresnel_critical_distance,
    padded_shape,
    single_fft_window,
)
from labflow.optics.thin_element import (
    Polarity,
    height_from_phase,
    lens_phase,
    master_depth,
    phase_from_height,
    relief_height,
    transmission,
    unit_phasor,
    wrap_phase,
)
from labflow.optics.tiling import Tile, tile_map, tiles

__all__ = [
    "AZ_4562", "FUSED_SILICA", "ORMOCOMP", "SODA_LIME", "TRANSFER_CACHE",
    "Cauchy", "DispersionFit", "Grid", "Polarity", "SamplingWarning", "Sellmeier", "Tile", "TransferCache",
    "angular_spectrum", "asm_band_limit", "asm_critical_distance", "check_band_limit_loss",
    "check_output_window", "check_padding", "check_phase_gradient", "check_single_fft_sampling",
    "check_transfer_sampling",
    "fit_cauchy", "fit_sellmeier", "focal_plane", "fraunhofer", "fresnel_critical_distance",
    "fresnel_output_grid", "fresnel_single_fft", "fresnel_transfer", "get_material", "height_from_phase",
    "integer_ratio", "lens_phase", "master_depth", "material_names", "padded_shape", "parse_index_csv",
    "phase_from_height", "register_material", "relief_height", "resample", "single_fft_window", "tile_map",
    "tiles", "transmission", "unit_phasor", "wrap_phase",
]
