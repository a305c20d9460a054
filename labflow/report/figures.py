"""matplotlib for report figures: the Agg backend, imported only when a figure is made, and rendering."""

from __future__ import annotations

import numpy as np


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
