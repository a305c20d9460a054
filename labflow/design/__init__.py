"""Design core: the losses of supplement B.2 and B.3, the forward model of a design through a litho
model, and the hologram optimisers (Adam through the forward model; Gerchberg–Saxton baseline).

Pure torch code; nothing here opens the store or files. Import the submodule you need:

- :mod:`~labflow.design.losses` — B.2 hologram loss, B.3 broadband PSF loss, PSNR
- :mod:`~labflow.design.forward` — heights → levels → litho model → phase → propagation → intensity
- :mod:`~labflow.design.hologram` — Adam hologram design with checkpoints; Gerchberg–Saxton
- :mod:`~labflow.design.imaging` — broadband imaging lens (B.3): PSFs on the sensor, Fresnel baseline
- :mod:`~labflow.design.adam` — the Adam loop on heights: checkpoints, resume, NaN stop
"""
