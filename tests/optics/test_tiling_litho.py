"""The one tiler (``labflow.optics.tiling``) under litho models: tiled equals untiled, values and
gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from labflow.errors import InputError
from labflow.litho.registry import build_model, model_names
from labflow.optics.tiling import tile_map, tiles

SMALL = {
    "conventional": {},
    "nearest": {"r": 2},
    "physical": {"sigma": (2.5e-6, 1.2e-6), "pitch": 1e-6, "r": 2, "n_knots": 5, "x_max": 1e-6},
    "neural": {"f0": 5, "fi": 5, "n_blocks": 3, "r": 2, "factor": 2},
}


def _model(name: str) -> torch.nn.Module:
    torch.manual_seed(0)
    model = build_model(name, **SMALL[name])
    with torch.no_grad():  # move the physical curve off the identity so its shape matters
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def test_inside_windows_cover_the_axis_once_with_equal_windows_and_full_halos():
    spans = [(t.core[1], t.read[1], t.inner[1]) for t in tiles((1, 18), (1, 4), (0, 3), inside=True)]
    assert [(c.start, c.stop) for c, _, _ in spans] == [(0, 4), (4, 8), (8, 12), (12, 16), (16, 18)]
    assert [(r.start, r.stop) for _, r, _ in spans] == [(0, 10), (1, 11), (5, 15), (8, 18), (8, 18)]
    for core, read, crop in spans:
        assert np.array_equal(np.arange(18)[read][crop], np.arange(18)[core])
        assert core.start - read.start >= 3 or read.start == 0
        assert read.stop - core.stop >= 3 or read.stop == 18
    short = tiles((1, 5), (1, 4), 3, inside=True)
    assert [(t.read[1].start, t.read[1].stop) for t in short] == [(0, 5), (0, 5)]
    assert all(t.pad == ((0, 0), (0, 0)) for t in tiles((7, 5), 4, 3, inside=True))


@pytest.mark.parametrize("name", model_names())
def test_tiled_prediction_equals_untiled(name):
    model = _model(name)
    layout = np.random.default_rng(0).random((37, 29)).astype(np.float32) * 1e-6
    with torch.no_grad():
        whole = model(torch.from_numpy(layout)[None, None])[0, 0].numpy()
    tiled = model.predict_array(layout, tile=8)
    np.testing.assert_allclose(tiled, whole, rtol=1e-5, atol=1e-6 * 1e-6)


@pytest.mark.parametrize("use_checkpoint", [True, False])
@pytest.mark.parametrize("name", ["physical", "neural"])
def test_tiled_gradients_equal_untiled(name, use_checkpoint):
    model = _model(name).double()
    layout = (torch.rand(1, 1, 19, 23, dtype=torch.float64) * 1e-6).requires_grad_()
    weight = torch.rand(1, 1, 19 * model.scale, 23 * model.scale, dtype=torch.float64)

    def grads(forward):
        model.zero_grad()
        layout.grad = None
        (forward() * weight).sum().backward()
        return layout.grad.clone(), [p.grad.clone() for p in model.parameters()]

    g_whole, p_whole = grads(lambda: model(layout))
    g_tiled, p_tiled = grads(lambda: model.forward_tiled(layout, tile=7, use_checkpoint=use_checkpoint))
    torch.testing.assert_close(g_tiled, g_whole, rtol=1e-10, atol=0)
    for a, b in zip(p_tiled, p_whole):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-30)


def test_tiled_output_can_be_any_writable_array(tmp_path):
    model = _model("nearest")
    layout = np.arange(30, dtype=np.float32).reshape(5, 6) * 1e-8
    out = np.lib.format.open_memmap(tmp_path / "out.npy", mode="w+", dtype=np.float32, shape=(10, 12))
    model.predict_array(layout, out, tile=2)
    np.testing.assert_array_equal(out, np.repeat(np.repeat(layout, 2, 0), 2, 1))
    with pytest.raises(InputError, match=r"needs \(10, 12\)"):
        model.predict_array(layout, out=np.zeros((5, 6), np.float32))
    with pytest.raises(InputError, match="2-D"):
        model.predict_array(layout[None])


def test_inside_boundary_is_exact_for_a_function_with_its_own_edge_and_padding_is_not():
    """A model that zero-pads each of two layers is not the same model on a zero-padded input; "inside" is."""
    model = _model("neural")
    layout = np.random.default_rng(1).random((33, 26)).astype(np.float32) * 1e-6
    with torch.no_grad():
        whole = model(torch.from_numpy(layout)[None, None])[0, 0].numpy()
    halo = model.receptive_field // 2
    inside = tile_map(model._predict_block, layout, tile=9, halo=halo, scale=model.scale, boundary="inside")
    padded = tile_map(model._predict_block, layout, tile=9, halo=halo, scale=model.scale)
    np.testing.assert_allclose(inside, whole, rtol=1e-5, atol=1e-12)
    assert np.abs(padded - whole).max() > 1e-3 * np.abs(whole).max()
