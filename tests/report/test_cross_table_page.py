"""The Table S2/S3 page: designs and reconstructions as physical figures, the target beside them, each
far field on the target's scale and a clipped zero-order spike said in words."""

from __future__ import annotations

import html
import json
import re

import numpy as np
import pytest

from labflow.report.cross_table import cross_table_page
from labflow.report.hologram_figures import far_field_pitch, on_target_scale


def _panels(page: str) -> list[list[dict]]:
    return [json.loads(html.unescape(p)) for p in re.findall(r"data-panels='([^']*)'", page)]


def _target() -> np.ndarray:
    target = np.zeros((16, 16), np.float32)
    target[3:13, 3:6] = target[3:6, 3:13] = 1.0
    return target


def _far_fields() -> dict[str, np.ndarray]:
    good = _target() * 0.8 + np.random.default_rng(1).uniform(0, 0.1, (16, 16))
    spike = good * 0.2
    spike[8, 8] = 2.0                       # light left in the zero order: 3.2x the target peak after α
    return {"nearest": spike, "neural": good}


def table_page() -> str:
    """A Table S2 page of two designs, one of them with a zero-order spike."""
    heights = {c: np.random.default_rng(2).uniform(0, 1.2e-6, (16, 16)) for c in ("nearest", "neural")}
    return cross_table_page("Table S2", ["nearest", "neural", "true"], ["nearest", "neural"],
                            [[15.0, 7.0], [4.0, 14.0], [3.9, 13.6]], ["Design pitch 2 µm."], heights,
                            _far_fields(), target=_target(), design_pitch_m=2e-6, wavelength_m=633e-9,
                            distance_m=0.1)


@pytest.fixture(scope="module")
def page() -> str:
    return table_page()


def test_the_page_shows_heights_and_far_fields_with_their_bars_and_the_target_first(page):
    heights, far = _panels(page)
    assert [p["colour_key"] for p in heights] == ["height (nm)"] * 2
    assert [p["scale_bar"] for p in heights] == ["5 µm"] * 2                   # 0.3 × 32 µm
    assert [p["colour_key"] for p in far] == ["intensity (target peak = 1)"] * 3
    assert all(p["kind"] == "field" and p["scale_bar"] for p in far)
    assert "the target, then each design" in page and "2 µm pixels" in page
    # λz/(N d) = 633 nm · 0.1 m / (16 · 2 µm) = 1.978 mm per far-field pixel
    assert far_field_pitch((16, 16), 2e-6, 633e-9, 0.1) == (633e-9 * 0.1 / 32e-6,) * 2
    assert "1.978 mm pixels" in page


def test_a_zero_order_spike_is_clipped_and_said_and_the_light_in_the_window_is_given(page):
    (warning,) = re.findall(r'<p class="warning">([^<]*)</p>', page)
    assert warning.startswith("&#9888; nearest: its far field peaks at 3.") and "the zero order" in warning
    share = re.search(r"window under the true process[^<]*</td><td>([\d.]+)%</td>", page)
    mean = float(np.mean(_far_fields()["nearest"]))  # the mean of an intensity relative to the incident power
    assert share and float(share.group(1)) == pytest.approx(100 * mean, abs=0.05)


def test_a_far_field_on_the_target_scale_is_the_one_the_psnr_compares():
    target = np.eye(4) * 2.0
    intensity = np.eye(4) * 0.25 + 0.01
    scaled = on_target_scale(intensity, target)
    alpha = (intensity * target / 2).sum() / (intensity**2).sum()   # B.2's α onto the peak-1 target
    np.testing.assert_allclose(scaled, alpha * intensity, rtol=1e-6)


def test_the_table_pages_notes_give_pitches_and_wavelength_in_the_units_a_person_writes():
    """They read ``Design pitch 2e-06 m`` before."""
    from labflow.recipes import design_table_s2, design_table_s3

    s2 = " ".join(design_table_s2.notes(design_table_s2.Params(design_pitch_m=2e-6, simulation_pitch_m=0.5e-6,
                                                                 wavelength_m=633e-9), 16))
    assert "Design pitch 2 µm, simulation pitch 500 nm" in s2 and "at 633 nm" in s2 and "e-0" not in s2
    s3 = " ".join(design_table_s3.notes(design_table_s3.Params(design_pitch_m=2e-6), 0.2e-6, 16))
    assert "Litho input pitch 200 nm, design pitch 2 µm" in s3 and "e-0" not in s3
