"""Large designs evaluated tile by tile, here or on a dask cluster, equal the whole-array forward."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from labflow.design.forward import DesignForward, LithoStage, linear_levels
from labflow.litho.neural import NeuralLitho
from labflow.optics.materials import ORMOCOMP


def _forward() -> DesignForward:
    torch.manual_seed(0)
    stage = LithoStage(NeuralLitho(f0=4, fi=4, n_blocks=1, r=2), 1e-6, 0.5e-6, "neural")
    # design pitch 2 µm over a 1 µm litho input: each design pixel is 2 x 2 writer pixels
    return DesignForward(stage, 2e-6, ORMOCOMP, torch.tensor([633e-9]), 0.1, polarity="replica",
                         levels=linear_levels(16, 0.1e-6), tile=16)


HEIGHTS = np.random.default_rng(1).uniform(0, 1.5e-6, (40, 36))


def test_tiled_depth_equals_the_whole_array_forward():
    fwd = _forward()
    with torch.no_grad():
        whole = fwd.fabricate(torch.as_tensor(HEIGHTS, dtype=torch.float32)).numpy()
    tiled = fwd.fabricated_depth_array(HEIGHTS, tile=24)  # 80 x 72 writer pixels in 4 x 3 tiles
    assert tiled.shape == whole.shape == (160, 144)
    np.testing.assert_allclose(tiled, whole, rtol=0, atol=1e-6 * np.abs(whole).max())


def test_tiles_on_a_dask_cluster_give_the_same_depth():
    distributed = pytest.importorskip("dask.distributed", reason="dask.distributed is optional")
    fwd = _forward()
    here = fwd.fabricated_depth_array(HEIGHTS, tile=24)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            there = fwd.fabricated_depth_array(HEIGHTS, tile=24, executor=client)
    np.testing.assert_array_equal(there, here)
