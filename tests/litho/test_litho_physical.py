"""The physical litho model: blur and curve against analytic facts, and recovery of known parameters."""

from __future__ import annotations

import pytest
import torch
from torch.func import functional_call

from labflow.errors import InputError
from labflow.litho.base import upsample_nearest
from labflow.litho.physical import GaussianBlur, MonotoneCurve, PhysicalLitho, fit_physical


def test_blur_keeps_flat_regions_and_has_the_stated_second_moments():
    pitch = 0.25e-6
    blur = GaussianBlur((0.75e-6, 1.25e-6), pitch).double()
    flat = torch.full((1, 1, 9, 9), 3.0, dtype=torch.float64)
    torch.testing.assert_close(blur(flat), flat, rtol=1e-12, atol=0)
    impulse = torch.zeros(1, 1, 81, 81, dtype=torch.float64)
    impulse[..., 40, 40] = 1
    with torch.no_grad():
        psf = blur(impulse)[0, 0]
    assert float(psf.sum()) == pytest.approx(1, abs=1e-12)
    offsets = (torch.arange(81, dtype=torch.float64) - 40) * pitch
    var_y = float((psf.sum(1) * offsets**2).sum())
    var_x = float((psf.sum(0) * offsets**2).sum())
    assert (var_y**0.5, var_x**0.5) == pytest.approx((0.75e-6, 1.25e-6), rel=1e-3)


def test_curve_values_refuse_a_decrease():
    with pytest.raises(InputError, match="non-decreasing"):
        MonotoneCurve(3, values=[0.0, 2e-7, 1e-7])


def test_curve_is_monotone_for_any_parameters_and_starts_as_the_identity():
    curve = MonotoneCurve(7, x_max=2e-6).double()
    x = torch.linspace(-1e-6, 3e-6, 401, dtype=torch.float64)
    torch.testing.assert_close(curve(x), x.clamp(0, 2e-6))
    torch.manual_seed(1)
    with torch.no_grad():
        curve.raw_steps.normal_(0, 5)
        curve.offset.normal_()
    assert bool((curve(x).diff() >= 0).all())


def test_gradients_reach_sigma_and_curve_parameters():
    model = PhysicalLitho(sigma=(0.9e-6, 0.6e-6), pitch=1e-6, r=2, n_knots=4, x_max=1.0, y_max=1e-6).double()
    x = torch.rand(1, 1, 6, 5, dtype=torch.float64)
    names = [n for n, _ in model.named_parameters()]
    params = tuple(p.detach().clone().requires_grad_() for p in model.parameters())

    def out(*p):
        return functional_call(model, dict(zip(names, p)), (x,)) * 1e6

    assert torch.autograd.gradcheck(out, params, eps=1e-7, atol=1e-6)


def _true_model(order: str) -> PhysicalLitho:
    model = PhysicalLitho(
        sigma=(0.8e-6, 1.3e-6), pitch=1e-6, r=4, n_knots=6, x_max=1.0, y_max=1e-6, order=order
    )
    model.curve.set_values([0.0, 0.0, 0.2e-6, 0.6e-6, 0.95e-6, 1.0e-6])  # dead zone, rise, saturation
    return model


@pytest.mark.parametrize("order", ["blur_then_curve", "curve_then_blur"])
def test_fit_recovers_known_blur_and_curve(order):
    torch.manual_seed(0)
    truth = _true_model(order)
    layouts = upsample_nearest(torch.rand(4, 1, 6, 6) * 1.2 - 0.1, 4)  # blocky doses, some outside 0..1
    with torch.no_grad():
        heights = truth(layouts)
    model = PhysicalLitho(sigma=0.5e-6, pitch=1e-6, r=4, n_knots=6, x_max=1.0, y_max=1e-6, order=order)
    history = fit_physical(model, layouts, heights, steps=250, lr=0.1)
    assert history.losses[-1] < 1e-2 * history.losses[0]
    # Tolerances: σ to 2 %, knot heights to 3 % of full scale (the lowest knot sits in a dead
    # zone where only blurred edges constrain it).
    assert model.blur.sigma == pytest.approx((0.8e-6, 1.3e-6), rel=0.02)
    torch.testing.assert_close(model.curve.knot_values(), truth.curve.knot_values(), rtol=0, atol=0.03e-6)
