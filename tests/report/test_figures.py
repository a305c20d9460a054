"""The report's field figures: a scale bar as long as it says, a colour bar over the data's range in its
unit, and :func:`panels` seeing a missing bar (the browser check of every report page relies on it)."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.report.figures import (
    HEIGHT_NM,
    Quantity,
    add_scale_bar,
    field_figure,
    fields_figure,
    panels,
    pyplot,
    scale_bar_length,
)

UNITS = {"nm": 1e-9, "µm": 1e-6, "mm": 1e-3, "m": 1.0}


def _longest_white_run(rgb: np.ndarray) -> int:
    """The longest horizontal run of pure white pixels in ``rgb``."""
    white = (rgb == 255).all(axis=-1)
    best = 0
    for row in white:
        edges = np.diff(np.concatenate([[0], row.astype(int), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        best = max(best, int((ends - starts).max(initial=0)))
    return best


def _drawn(fig) -> tuple[np.ndarray, list[dict]]:
    fig.set_dpi(100)
    shown = panels(fig)
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy(), shown


def test_scale_bar_lengths_are_one_two_or_five_times_a_power_of_ten():
    assert scale_bar_length(128e-6) == pytest.approx(20e-6)        # 0.3 × 128 µm = 38.4 µm
    assert scale_bar_length(1e-3) == pytest.approx(200e-6)
    assert scale_bar_length(13.75e-3) == pytest.approx(2e-3)
    assert scale_bar_length(1e-3, fraction=0.5) == pytest.approx(500e-6)


@pytest.mark.parametrize(("shape", "pitch"), [((120, 160), (1e-6, 1e-6)), ((80, 300), (2e-6, 0.5e-6)),
                                              ((64, 64), (0.43e-3, 0.43e-3))])
def test_a_scale_bar_is_as_many_pixels_long_as_its_length_over_the_pitch(shape, pitch):
    rng = np.random.default_rng(0)
    image = rng.uniform(0.2e-6, 0.3e-6, shape)  # dark in viridis: no pure white anywhere but the bar
    fig = field_figure(image, pitch, HEIGHT_NM)
    rgb, (panel,) = _drawn(fig)
    number, unit = panel["scale_bar"].split()
    stated = float(number) * UNITS[unit]
    screen_per_pixel = fig.axes[0].get_window_extent().width / shape[1]  # rendered px per image px
    bx0, by0, bx1, by1 = panel["bar_box"]
    bar = _longest_white_run(rgb[by0:by1, bx0:bx1])
    assert bar == pytest.approx(stated / pitch[1] * screen_per_pixel, abs=1.0)  # to one rendered pixel
    assert bar / screen_per_pixel == pytest.approx(stated / pitch[1], abs=max(1.0, 1 / screen_per_pixel))
    pyplot().close(fig)


def test_a_colour_bar_spans_the_data_range_in_its_stated_unit():
    image = np.linspace(120e-9, 1060e-9, 40 * 50).reshape(40, 50)
    fig = field_figure(image, (1e-6, 1e-6), HEIGHT_NM)
    (panel,) = panels(fig)
    (bar,) = [ax._colorbar for ax in fig.axes if getattr(ax, "_colorbar", None) is not None]
    assert panel["colour_key"] == "height (nm)" == bar.ax.get_ylabel()
    assert bar.ax.get_ylim() == pytest.approx((120.0, 1060.0))
    assert (bar.norm.vmin, bar.norm.vmax) == pytest.approx((120.0, 1060.0))
    pyplot().close(fig)


def test_compared_fields_share_one_colour_bar_over_their_joint_range():
    psfs = {"450 nm": np.full((16, 16), 0.1), "550 nm": np.eye(16) * 4.0, "650 nm": np.eye(16)[::-1]}
    quantity = Quantity("intensity", "of the brightest peak")
    fig = fields_figure(psfs, (1e-6, 1e-6), quantity, gamma=0.5, low=0.0)
    shown = panels(fig)
    bars = [ax._colorbar for ax in fig.axes if getattr(ax, "_colorbar", None) is not None]
    assert len(bars) == 1 and bars[0].ax.get_ylim() == pytest.approx((0.0, 4.0))
    assert [p["colour_key"] for p in shown] == ["intensity (of the brightest peak)"] * 3
    assert all(p["scale_bar"] == "2 µm" for p in shown)  # 0.3 × 16 µm
    pyplot().close(fig)


def test_panels_sees_a_field_without_its_colour_bar_or_scale_bar():
    plt = pyplot()
    fig, (a, b, c) = plt.subplots(1, 3)
    a.imshow(np.eye(8))                                          # neither bar
    b.imshow(np.eye(8), extent=(0, 8, 8, 0))
    add_scale_bar(b, 2e-6, 1e-6, (0, 8, 8, 0))                   # a scale bar, no colour bar
    im = c.imshow(np.eye(8))
    fig.colorbar(im, ax=c, label="height (nm)")                  # a colour bar, no scale bar
    shown = panels(fig)
    assert [(p["kind"], p["scale_bar"], p["colour_key"]) for p in shown] == [
        ("field", None, None), ("field", "2 µm", None), ("field", None, "height (nm)")]
    plt.close(fig)


def test_a_field_needs_its_quantity():
    plt = pyplot()
    fig, ax = plt.subplots()
    from labflow.report.figures import show_field

    with pytest.raises(ValueError, match="quantity"):
        show_field(ax, np.eye(4), (1e-6, 1e-6))
    plt.close(fig)
