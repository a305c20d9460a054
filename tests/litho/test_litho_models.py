"""Every registered litho model: shapes, receptive field, gradients, configs; Table S1 details."""

from __future__ import annotations

import pytest
import torch

from labflow.errors import InputError
from labflow.litho.base import upsample_nearest
from labflow.litho.neural import Conventional, NeuralLitho
from labflow.litho.physical import GaussianBlur, MonotoneCurve
from labflow.litho.registry import build_model, model_names

# Small instances of every registered model; the test below fails when a new entry is missing here.
SMALL = {
    "conventional": {},
    "nearest": {"r": 2, "factor": 2},
    "physical": {"sigma": (1.5e-6, 0.8e-6), "pitch": 2e-6, "r": 2, "factor": 2, "n_knots": 5, "x_max": 2e-6},
    "neural": {"f0": 6, "fi": 6, "n_blocks": 2, "r": 2, "factor": 2},
}


def small(name: str, dtype=torch.float32):
    torch.manual_seed(0)
    return build_model(name, **SMALL[name]).to(dtype)


def test_every_registered_model_is_covered():
    assert sorted(SMALL) == model_names()


@pytest.mark.parametrize("name", model_names())
def test_output_shape_is_scale_times_input(name):
    model = small(name)
    out = model(torch.rand(2, 1, 9, 7) * 1e-6)
    assert out.shape == (2, 1, 9 * model.scale, 7 * model.scale)
    assert model.config["name"] == name


@pytest.mark.parametrize("name", model_names())
def test_receptive_field_bounds_the_influence_of_one_pixel(name):
    model = small(name, torch.float64)
    x = torch.rand(1, 1, 21, 21, dtype=torch.float64) * 1e-6
    bumped = x.clone()
    bumped[..., 10, 10] += 0.5e-6
    with torch.no_grad():
        changed = (model(bumped) - model(x)).abs()[0, 0] > 1e-15
    s, half = model.scale, model.receptive_field // 2
    window = torch.zeros_like(changed)
    window[s * (10 - half) : s * (11 + half), s * (10 - half) : s * (11 + half)] = True
    assert changed.any() and not (changed & ~window).any()


@pytest.mark.parametrize("name", model_names())
def test_gradients_match_finite_differences(name):
    model = small(name, torch.float64)
    x = (torch.rand(1, 1, 5, 4, dtype=torch.float64) * 1e-6).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: model(t) * 1e6, (x,), eps=1e-10, atol=1e-6)


@pytest.mark.parametrize("name", model_names())
def test_config_and_state_rebuild_the_same_model(name):
    model = small(name)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01)
    again = build_model(**model.config)
    again.load_state_dict(model.state_dict())
    x = torch.rand(1, 1, 8, 8) * 1e-6
    torch.testing.assert_close(again(x), model(x), rtol=0, atol=0)


def test_table_s1_defaults_and_parameter_count():
    model = NeuralLitho()
    assert (model.f0, model.fi, model.n_blocks, model.r) == (100, 100, 2, 8)
    head, block, project = 1 * 9 * 100 + 100, 100 * 9 * 100 + 100, 100 * 64 + 64
    assert sum(p.numel() for p in model.parameters()) == head + 2 * block + project
    assert model.receptive_field == 7


def test_global_skip_makes_a_zero_projection_the_nearest_upsample():
    model = NeuralLitho(f0=4, fi=4, r=4)
    with torch.no_grad():
        model.project.weight.zero_()
        model.project.bias.zero_()
    x = torch.rand(1, 1, 6, 5) * 1e-6
    torch.testing.assert_close(model(x), upsample_nearest(x, 4))


def test_a_coarse_design_is_nearest_upsampled_before_the_network():
    coarse = NeuralLitho(f0=4, fi=4, r=2, factor=2)
    fine = NeuralLitho(f0=4, fi=4, r=2)
    fine.load_state_dict(coarse.state_dict())
    x = torch.rand(1, 1, 5, 6) * 1e-6
    torch.testing.assert_close(coarse(x), fine(upsample_nearest(x, 2)))


def test_unequal_feature_widths_build_and_run():
    model = NeuralLitho(f0=3, fi=5, n_blocks=3, r=1)
    assert model(torch.zeros(1, 1, 4, 4)).shape == (1, 1, 4, 4)


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda: build_model("nueral"), "did you mean 'neural'"),
        (lambda: build_model("neural", features=8), "'neural' has no option 'features'; allowed: f0, fi,"),
        (lambda: build_model("neural", r=3), "option 'r' is 3; allowed: 1, 2, 4, 8, 10"),
        (lambda: build_model("nearest", factor=1.5), "option 'factor' must be int; got 1.5"),
        (lambda: build_model("nearest", factor=0), "option 'factor' is 0; it must be at least 1"),
        (lambda: build_model("neural", n_blocks=-1), r"option 'n_blocks' is -1; it must be >= 0"),
        (lambda: build_model("physical", sigma=-1e-6), "'sigma' is -1e-06 m; a length must be positive"),
        (lambda: build_model("physical", pitch=float("nan")), "option 'pitch' is nan; it must be finite"),
        (lambda: build_model("physical", pitch=2.0), "'pitch' is 2.0 m; a pitch must be positive, from 1 pm"),
        (lambda: build_model("conventional", r=2), "'conventional' has no option 'r'; allowed: none"),
        # built directly, a model checks its arguments the same way
        (lambda: Conventional(r=2), "'conventional' has no option 'r'; allowed: none"),
        (lambda: NeuralLitho(4, 0), "litho model 'neural' option 'fi' is 0; it must be at least 1"),
        (lambda: NeuralLitho(r=8.5), "litho model 'neural' option 'r' must be int; got 8.5"),
        (lambda: MonotoneCurve(1), "monotone curve option 'n_knots' is 1; it must be >= 2"),
        (lambda: GaussianBlur((1e-6, 0.0), 1e-6), r"Gaussian blur option 'sigma'\[1\] is 0.0 m; a length"),
        (lambda: build_model("physical", order="sideways"), "blur_then_curve"),
        (lambda: build_model("conventional")(torch.zeros(1, 3, 4, 4)), r"\(B, 1, H, W\)"),
    ],
)
def test_mistakes_are_refused_in_one_line(call, words):
    with pytest.raises(InputError, match=words) as info:
        call()
    assert "\n" not in str(info.value)
