"""Report figures: matplotlib on the Agg backend (imported only when a figure is made), physical fields
with axes in length units, a scale bar and a colour bar that names its quantity and unit, and what each
panel of a drawn figure shows (:func:`panels`), so a page can be checked for its bars.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from labflow.report.quantities import length_text, length_unit

SCALE_BAR = "scale-bar"
"""The ``gid`` of a scale bar's rectangle (its label is the length it states, e.g. ``"100 µm"``)."""
SCALE_BAR_BOX = "scale-bar-box"
"""The ``gid`` of the dark box behind a scale bar and its text."""


@dataclass(frozen=True)
class Quantity:
    """What a colour bar shows: a quantity, the unit it is shown in, and that unit's size in SI.

    ``Quantity("height", "nm", 1e-9)`` shows heights stored in metres as nanometres.
    """

    name: str
    unit: str
    si: float = 1.0

    @property
    def label(self) -> str:
        """The colour bar's label, e.g. ``"height (nm)"``."""
        return f"{self.name} ({self.unit})"


HEIGHT_NM = Quantity("height", "nm", 1e-9)
HEIGHT_UM = Quantity("height", "µm", 1e-6)


def gray_levels(levels: int) -> Quantity:
    """The writer's gray level of ``levels`` (0 to ``levels`` − 1) as a colour bar's quantity."""
    return Quantity("gray level", f"0 to {levels - 1}")


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_rgb(fig, dpi: float = 100) -> np.ndarray:
    """A figure rendered to an ``(height, width, 3)`` uint8 RGB image at ``dpi``; the figure is closed."""
    plt = pyplot()
    fig.set_dpi(dpi)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def scale_bar_length(width_m: float, fraction: float = 0.3) -> float:
    """The longest 1, 2 or 5 × 10^k metres that is at most ``fraction`` of ``width_m`` (metres)."""
    top = width_m * fraction
    k = math.floor(math.log10(top))
    return max(m * 10.0**k for m in (1, 2, 5) if m * 10.0**k <= top * (1 + 1e-12))


def shared_norm(images: Sequence[np.ndarray], quantity: Quantity, gamma: float = 1.0,
                low: float | None = None, high: float | None = None):
    """One colour scale for images that are compared, in ``quantity``'s unit.

    Parameters
    ----------
    images : sequence of numpy.ndarray
        The fields, in SI units (e.g. metres of height).
    quantity : Quantity
        The unit the scale is shown in.
    gamma : float
        Colour ∝ value ** gamma (0.5 lifts faint PSF wings); 1 is linear.
    low, high : float, optional
        The ends of the scale, SI; default the joint minimum and maximum of ``images``.

    Returns
    -------
    matplotlib.colors.Normalize
        Shared by every panel drawn with it, so that one colour bar serves them all.
    """
    from matplotlib.colors import Normalize, PowerNorm

    vmin = min(float(np.min(i)) for i in images) if low is None else low
    vmax = max(float(np.max(i)) for i in images) if high is None else high
    vmin, vmax = vmin / quantity.si, vmax / quantity.si
    if not vmax > vmin:  # a constant field: a scale one unit wide around it
        vmin, vmax = vmin - 0.5, vmax + 0.5
    return Normalize(vmin, vmax) if gamma == 1.0 else PowerNorm(gamma, vmin, vmax)


def show_field(ax, image: np.ndarray, pitch_m: tuple[float, float], quantity: Quantity | None = None,
               norm=None, cmap: str = "viridis", title: str | None = None, centred: bool = False):
    """Draw a field (or an RGB picture) on ``ax``: axes in a length unit, a scale bar in the corner.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Where to draw.
    image : numpy.ndarray
        ``(rows, columns)`` field in SI units, or ``(rows, columns, 3)`` uint8 RGB shown as it is.
    pitch_m : (float, float)
        Pixel pitch (dy, dx), metres.
    quantity : Quantity, optional
        The field's quantity and display unit (required for a field).
    norm : matplotlib.colors.Normalize, optional
        Its colour scale (:func:`shared_norm`); default its own range.
    cmap : str
        Colour map of a field.
    title : str, optional
        Panel title.
    centred : bool
        Axes from the centre (a PSF, a far field) rather than from the top-left corner.

    Returns
    -------
    matplotlib.image.AxesImage
    """
    rgb = image.ndim == 3
    if not rgb and quantity is None:
        raise ValueError("a field needs its quantity (name and unit) for its colour bar")
    rows, cols = image.shape[:2]
    dy, dx = pitch_m
    width, height = cols * dx, rows * dy
    per_unit, unit = length_unit(max(width, height))
    x0, y0 = (-width / 2, -height / 2) if centred else (0.0, 0.0)
    extent = (x0 / per_unit, (x0 + width) / per_unit, (y0 + height) / per_unit, y0 / per_unit)
    if rgb:
        im = ax.imshow(np.asarray(image, np.uint8), extent=extent, interpolation="nearest")
    else:
        assert quantity is not None
        data = np.asarray(image, np.float64) / quantity.si
        im = ax.imshow(data, extent=extent, cmap=cmap, interpolation="nearest",
                       norm=norm if norm is not None else shared_norm([image], quantity))
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    if title:
        ax.set_title(title, fontsize="small")
    add_scale_bar(ax, scale_bar_length(width), per_unit, extent)
    return im


def add_scale_bar(ax, length_m: float, per_unit: float, extent: Sequence[float]) -> None:
    """A white bar ``length_m`` long in the lower right of an image drawn with ``extent`` (left, right,
    bottom, top in axis units of ``per_unit`` metres), its length written above it, on a dark box."""
    import matplotlib.patheffects as effects
    from matplotlib.patches import Rectangle

    left, right, bottom, top = extent
    span_x, span_y = right - left, bottom - top  # y grows downwards (bottom > top)
    length = length_m / per_unit
    x_end = right - 0.05 * span_x
    base = bottom - 0.06 * span_y
    thick = 0.025 * span_y
    text = length_text(length_m)
    wide = max(length, 0.2 * span_x)  # room for the text over a short bar
    ax.add_patch(Rectangle((x_end - length / 2 - wide / 2 - 0.02 * span_x, base + 0.025 * span_y),
                           wide + 0.04 * span_x, -0.16 * span_y, facecolor="black", alpha=0.45,
                           edgecolor="none", gid=SCALE_BAR_BOX))
    ax.add_patch(Rectangle((x_end - length, base), length, -thick, facecolor="white", edgecolor="none",
                           antialiased=False, gid=SCALE_BAR, label=text))
    ax.text(x_end - length / 2, base - thick - 0.015 * span_y, text, color="white", ha="center",
            va="bottom", fontsize="small",
            path_effects=[effects.withStroke(linewidth=1.5, foreground="black")])


def add_colour_bar(fig, im, axes, quantity: Quantity, **kwargs):
    """A colour bar for ``im`` (and every panel sharing its norm) beside ``axes``, labelled with the
    quantity and its unit; returns the colour bar."""
    return fig.colorbar(im, ax=axes, label=quantity.label, **kwargs)


def field_figure(image: np.ndarray, pitch_m: tuple[float, float], quantity: Quantity,
                 title: str | None = None, gamma: float = 1.0, cmap: str = "viridis", centred: bool = False,
                 size_in: tuple[float, float] = (4.6, 3.6)):
    """One field with physical axes, a scale bar and its colour bar (see :func:`show_field`)."""
    return fields_figure({title or "": image}, pitch_m, quantity, gamma=gamma, cmap=cmap, centred=centred,
                         panel_in=size_in)


def fields_figure(images: dict[str, np.ndarray], pitch_m: tuple[float, float], quantity: Quantity,
                  gamma: float = 1.0, cmap: str = "viridis", centred: bool = False,
                  low: float | None = None, high: float | None = None,
                  panel_in: tuple[float, float] = (3.2, 3.0)):
    """Fields compared side by side on one colour scale (:func:`shared_norm`) with one colour bar.

    Parameters
    ----------
    images : dict of str to numpy.ndarray
        Panel title → field in SI units, all on one pitch.
    pitch_m : (float, float)
        Pixel pitch (dy, dx), metres.
    quantity : Quantity
        What the colour bar shows.
    gamma, low, high
        The shared scale (:func:`shared_norm`); values above ``high`` are clipped to its colour and
        the colour bar ends in an arrow.
    cmap : str
        Colour map.
    centred : bool
        Axes from the centre.
    panel_in : (float, float)
        Height of the figure, and about the width of one panel, inches (panels keep the fields'
        physical aspect).

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = pyplot()
    n = len(images)
    first = next(iter(images.values()))
    aspect = first.shape[1] * pitch_m[1] / (first.shape[0] * pitch_m[0])  # width / height, physical
    left, gap, bottom, top, bar = 0.7, 0.65, 0.5, 0.65, 1.1  # inches: a fixed layout draws in one pass
    high_in = max(panel_in[1] - bottom - top, 1.0)
    wide_in = high_in * min(max(aspect, 0.4), 3.0)
    size = (left + n * wide_in + (n - 1) * gap + bar, high_in + bottom + top)
    fig = plt.figure(figsize=size)
    axes = [fig.add_axes(((left + k * (wide_in + gap)) / size[0], bottom / size[1], wide_in / size[0],
                          high_in / size[1])) for k in range(n)]
    norm = shared_norm(list(images.values()), quantity, gamma, low, high)
    for ax, (title, image) in zip(axes, images.items()):
        im = show_field(ax, image, pitch_m, quantity, norm, cmap, title or None, centred)
    cax = fig.add_axes(((left + n * wide_in + (n - 1) * gap + 0.2) / size[0], bottom / size[1],
                        0.15 / size[0], high_in / size[1]))
    above = high is not None and any(float(np.max(i)) > high for i in images.values())
    fig.colorbar(im, cax=cax, label=quantity.label, extend="max" if above else "neither")
    return fig


def picture_figure(image: np.ndarray, pitch_m: tuple[float, float], key: dict[str, str] | None = None,
                   title: str | None = None, size_in: tuple[float, float] = (5.2, 4.4)):
    """An RGB picture with physical axes and a scale bar, its colours named in a legend.

    Parameters
    ----------
    image : numpy.ndarray
        ``(rows, columns, 3)`` uint8 RGB.
    pitch_m : (float, float)
        Pixel pitch (dy, dx), metres.
    key : dict of str to str, optional
        What each colour means: label → matplotlib colour (e.g. ``{"layout": "#ff00ff"}``).
    title : str, optional
        Panel title.
    size_in : (float, float)
        Figure (width, height), inches.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.patches import Patch

    fig, ax = pyplot().subplots(figsize=size_in, layout="constrained")
    show_field(ax, image, pitch_m, title=title)
    if key:
        ax.legend(handles=[Patch(color=c, label=label) for label, c in key.items()], loc="upper left",
                  fontsize="small", framealpha=0.8)
    return fig


def _box(artist, renderer, height: float) -> list[int]:
    """An artist's bounding box in image pixels of the rendered figure: [x0, y0, x1, y1], y from the top."""
    b = artist.get_window_extent(renderer)
    return [int(math.floor(b.x0)), int(math.floor(height - b.y1)), int(math.ceil(b.x1)),
            int(math.ceil(height - b.y0))]


def panels(fig) -> list[dict[str, Any]]:
    """What each image panel of ``fig`` shows, found in the drawn figure itself.

    Returns
    -------
    list of dict
        Per image: ``kind`` ("field" for a quantity shown through a colour map, "picture" for RGB
        pixels), ``scale_bar`` (the length its scale bar states, or None), ``colour_key`` (the label of
        the colour bar drawn for its norm, or of its legend; None without), ``box`` (the image's
        pixels in the rendered figure, [x0, y0, x1, y1] from the top left) and ``bar_box`` (those of
        its scale bar's box, or None).
    """
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    height = fig.bbox.height
    bars = [ax._colorbar for ax in fig.axes if getattr(ax, "_colorbar", None) is not None]
    out = []
    for ax in fig.axes:
        if getattr(ax, "_colorbar", None) is not None:
            continue
        legend = ax.get_legend()
        for im in ax.get_images():
            picture = np.ndim(im.get_array()) == 3
            if picture:
                key = "; ".join(t.get_text() for t in legend.get_texts()) if legend else None
            else:
                key = next((cb.ax.get_ylabel() or cb.ax.get_xlabel() for cb in bars
                            if cb.mappable.norm is im.norm), None)
            bar = next((p for p in ax.patches if p.get_gid() == SCALE_BAR), None)
            backing = next((p for p in ax.patches if p.get_gid() == SCALE_BAR_BOX), None)
            out.append({"kind": "picture" if picture else "field",
                        "scale_bar": bar.get_label() if bar is not None else None,
                        "colour_key": key or None, "box": _box(ax, renderer, height),
                        "bar_box": _box(backing, renderer, height) if backing is not None else None})
    return out
