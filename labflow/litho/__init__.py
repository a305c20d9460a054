"""Lithography core: step wedge, contrast curve, physical and neural litho models, training, tiling.

Pure numpy/torch code; nothing here opens the store or files. Import the submodule you need
(``labflow.litho.registry`` for the models of Table S2 by name); this package imports nothing
heavy by itself.

- :mod:`~labflow.litho.step_wedge` — the 7×7 calibration pattern of Fig. S1
- :mod:`~labflow.litho.contrast_curve` — gray level ↔ depth calibration (isotonic fit by SciPy)
- :mod:`~labflow.litho.base` — what every litho model shares, incl. tiled inference and
  checkpointed gradients (through :mod:`labflow.optics.tiling`)
- :mod:`~labflow.litho.neural` — Table S1 network, conventional and nearest-upsample baselines
- :mod:`~labflow.litho.physical` — Gaussian blur + monotone curve, fitted by Adam
- :mod:`~labflow.litho.registry` — models by name
- :mod:`~labflow.litho.train` — training on (layout, AFM) pairs
- :mod:`~labflow.litho.train_config` — its options (:class:`TrainConfig`), free of torch
"""
