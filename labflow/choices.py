"""The lists of named choices a user picks from, each defined once.

The library checks its arguments against these, the recipes' ``Params`` type their fields with
them (so :mod:`labflow.validate` lists them when a value is wrong), and the CLI help names them
with :func:`labflow.validate.choices_text`. This module imports nothing, so ``labflow --help``
lists the choices without loading numpy or torch. ``tests/test_choices.py`` checks each list
against the registry or code that implements it.
"""

from __future__ import annotations

from typing import Literal

LithoModelName = Literal["neural", "physical", "nearest", "conventional"]
"""Litho models of ``labflow.litho.registry`` (Table S1 network, physical, two baselines)."""
TrainLoss = Literal["mse", "huber"]
"""Training loss of a litho model."""
Augment = Literal["none", "flips", "dihedral"]
"""Random symmetries of training crops (``labflow.litho.train.TrainConfig.augment``)."""
LevelStepName = Literal["plane", "polynomial", "masked_polynomial", "row_align", "scar_removal",
                        "zero_reference"]
"""Levelling steps of ``labflow.afm.level``."""
RowAlignMethod = Literal["median", "median_of_differences"]
"""How ``row_align`` finds each scan line's offset."""
ZeroReferenceMethod = Literal["median", "minimum"]
"""Which height ``zero_reference`` makes 0."""
Motion = Literal["affine", "homography"]
"""Motion model of the registration of a scan to its layout."""
MaterialModel = Literal["cauchy", "sellmeier"]
"""Dispersion formula fitted to a measured index table."""
HologramMethod = Literal["adam", "gs"]
"""Hologram optimiser: Adam through the litho model (B.2) or Gerchberg–Saxton."""
Polarity = Literal["depth", "height"]
"""Whether layout values are depth removed from the master or height of the part."""
ExportFormat = Literal["gds", "oasis", "tiff", "png", "bmp"]
"""Files of a fabrication handoff package."""
CaptureReference = Literal["dark", "white"]
"""Calibration frames a capture can be stored as instead of a PSF."""
CaptureRole = Literal["psf", CaptureReference]
"""What a captured frame is: a point source's PSF, or a reference."""
