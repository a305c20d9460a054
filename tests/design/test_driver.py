"""The design driver: device choice, start or resume, one line for a diverged loss, progress, warnings."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from labflow.design.adam import Checkpoint, LossNotFinite, adam_heights
from labflow.design.driver import caught_warnings, choose_device, optimise, progress_reporter
from labflow.design.imaging import Lens, Spectrum, airy_radius
from labflow.errors import InputError
from labflow.recipes._runtime.runner import run_recipe

CPU = torch.device("cpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_device_choice_without_cuda():
    assert choose_device("auto", "design.x") == choose_device("cpu", "design.x") == torch.device("cpu")
    with pytest.raises(InputError, match=r"^design.x: device = 'cuda' but torch sees no CUDA device; use "
                                         r"'auto' or 'cpu'$"):
        choose_device("cuda", "design.x")


def test_warnings_are_kept_once_each_and_shown_again():
    def make():
        for text in ("outside the valid range", "outside the valid range", "coarse grid"):
            warnings.warn(text, UserWarning, stacklevel=1)
        return 42

    with pytest.warns(UserWarning) as shown:
        result, notes = caught_warnings(make)
    assert result == 42 and notes == ["outside the valid range", "coarse grid"]
    assert {str(w.message) for w in shown} == {"outside the valid range", "coarse grid"}


def test_progress_fractions_share_the_run():
    said = []
    first = progress_reporter(lambda m, f: said.append((m, f)), 4, lambda s, loss, _: f"a {s} {loss:g}", 0.5)
    second = progress_reporter(lambda m, f: said.append((m, f)), 4, lambda s, loss, q: f"b {s} {q}", 0.5, 0.5)
    first(2, 1.5)
    second(4, 0.5, 30.0)
    assert said == [("a 2 1.5", 0.25), ("b 4 30.0", 1.0)]


def _quadratic(goal: torch.Tensor):
    def design(start, *, checkpoint_every, on_checkpoint, progress):
        heights, losses, _ = adam_heights(lambda h: ((h - goal) ** 2).sum() * 1e12, start, steps=6, lr=0.1,
                                          max_height=1e-6, checkpoint_every=checkpoint_every,
                                          on_checkpoint=on_checkpoint, progress=progress)
        return heights, losses
    return design


def test_a_resumed_design_continues_exactly_and_start_is_not_made():
    goal = torch.full((3, 4), 0.4e-6)
    design = _quadratic(goal)
    saved: list[Checkpoint] = []
    whole, losses = optimise(design, lambda: torch.zeros(3, 4), None, who="design.x", device=CPU,
                             checkpoint_every=3, save=saved.append)
    assert [c.step for c in saved] == [3, 6]

    def never() -> torch.Tensor:
        raise AssertionError("a resumed design makes no fresh start")

    resumed, again = optimise(design, never, saved[0], who="design.x", device=CPU)
    torch.testing.assert_close(resumed, whole, rtol=0, atol=0)
    assert again == losses and len(losses) == 6


def test_a_non_finite_loss_is_one_line_naming_the_checkpoint_kept():
    def diverging(start, *, checkpoint_every, on_checkpoint, progress):
        checkpoint = Checkpoint(4, start, start, start)
        raise LossNotFinite("the design loss is nan at step 5", 5, checkpoint)

    with pytest.raises(InputError) as e:
        optimise(diverging, lambda: torch.zeros(2, 2), None, who="design.x", device=CPU,
                 kept_as="design:lens.checkpoint")
    assert str(e.value) == ("design.x stopped: the loss is not finite at step 5; "
                            "design:lens.checkpoint@latest (step 4) is kept; resume with --set resume=latest "
                            "and a smaller lr")
    assert not isinstance(e.value, LossNotFinite)

    def early(start, *, checkpoint_every, on_checkpoint, progress):
        raise LossNotFinite("the design loss is inf at step 1", 1, None)

    with pytest.raises(InputError, match=r"^design.x stopped: the conventional design's loss is not "
                                         r"finite at step 1; lower lr$"):
        optimise(early, lambda: torch.zeros(2, 2), None, who="design.x", device=CPU,
                 what="the conventional design's loss", advice="lower lr")
    with pytest.raises(InputError, match="at step 1; no checkpoint was stored; resume"):
        optimise(early, lambda: torch.zeros(2, 2), None, who="design.x", device=CPU)


def test_airy_radius_is_the_first_zero_at_the_mid_band_wavelength():
    spectrum = Spectrum.even(450e-9, 650e-9, 5)  # 450, 500, 550, 600, 650 nm: the middle is 550 nm
    assert math.isclose(airy_radius(spectrum, Lens(50e-3, 2e-3)), 1.22 * 550e-9 * 50e-3 / 2e-3, rel_tol=1e-12)
    assert math.isclose(airy_radius(Spectrum.band([633e-9]), Lens(0.1, 1e-3)), 77.226e-6, rel_tol=1e-12)


def test_a_few_step_imaging_design_matches_the_numbers_before_the_driver(store):
    """A 3-step design.imaging from random heights, as the recipe made it before its loop moved into the
    driver (torch 2.13, CPU): the same loss history and final B.3 loss."""
    tiny = {"aperture_m": 128e-6, "focal_length_m": 2e-3, "channels": 3, "material": "fused silica",
            "sensor_pitch_m": 4e-6, "sensor_px": 9, "levels": 64, "steps": 3, "checkpoint_every": 2,
            "name": "plain", "init": "random"}
    design = run_recipe(store, "design.imaging", tiny).outputs[0]
    before = [28.082355499267578, 22.372724533081055, 19.317710876464844]
    np.testing.assert_allclose(design.read("loss"), before, rtol=1e-6)
    assert math.isclose(design.metadata["metrics"]["loss"]["total"], 17.373004913330078, rel_tol=1e-6)
