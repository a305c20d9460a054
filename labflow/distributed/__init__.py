"""Sharded fields on ``torch.distributed``: row slabs of a 2-D field over the ranks of a process group.

Each rank holds the rows of its slab only (:class:`~labflow.distributed.layout.SlabLayout`); a 2-D
FFT is local row FFTs, one all-to-all transpose and local column FFTs (:mod:`.fft`); propagators
(:mod:`.propagation`) and the litho model with a halo of rows exchanged with the neighbours
(:mod:`.litho`) run on the slabs; :mod:`.plan` says how many ranks a grid needs; :mod:`.launch`
starts and supervises ranks (Gloo on CPUs, NCCL on CUDA devices).
"""
